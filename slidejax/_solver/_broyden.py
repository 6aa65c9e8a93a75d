"""Paper Alg. 2: Broyden's method, one initial-value problem per iteration."""

from typing import ClassVar

import equinox as eqx

from ._base import AbstractShootingSolver, ShootingState
from ._jacobians import secant_update, value_and_fd_jacobian, value_and_jacobian


class Broyden(AbstractShootingSolver):
    """Paper Alg. 2: the Jacobian by forward differences once (eqs. 29-30), then Broyden's
    rank-one update (eq. 34), one initial-value problem per iteration.

    `initial_jacobian`: "fd" (eqs. 29-30, n more problems), "exact" (autodiff), or "given":
    `options["jacobian"]`, supplied by the caller (the planner's closed-form model or a
    solved neighbour's Jacobian), which costs no problem at all. With `options["secant"]` =
    (points (k, n), residuals (k, n)), earlier evaluations oldest first (the planner's guess
    rounds), the start also takes the secant pairs of consecutive points, ending at s0.
    """

    initial_jacobian: str = eqx.field(static=True, default="fd")
    keeps_rejected_jacobian: ClassVar[bool] = True
    evaluates_start_in_first_step: ClassVar[bool] = False
    evaluation_gives_jacobian: ClassVar[bool] = False

    def __check_init__(self):
        if self.initial_jacobian not in ("fd", "exact", "given"):
            raise ValueError(
                f"Broyden initial_jacobian must be 'fd', 'exact' or 'given', got {self.initial_jacobian!r}"
            )

    @property
    def starts_from_given_jacobian(self) -> bool:
        return self.initial_jacobian == "given"

    def start(self, fn, y, args, options, k: int) -> ShootingState:
        if self.starts_from_given_jacobian:
            f, aux = fn(y, args)
            return self.given_start(y, f, aux, options, k)
        if self.initial_jacobian == "exact":
            f, aux, jac = value_and_jacobian(fn, y, args)
        else:
            f, aux, jac = value_and_fd_jacobian(fn, y, args, self.fd_step)
        return self.started(y, f, aux, jac, 1 + y.shape[0], k)

    def evaluate(self, fn, s, args):
        f, aux = fn(s, args)
        return f, aux, None, 1

    def update(self, state, step, f_new, jac_new):
        return secant_update(state.jac, step, f_new - state.f)  # eqs. (33)-(34)
