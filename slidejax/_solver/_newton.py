"""Newton's method with the exact Jacobian, and its value trials."""

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ._base import AbstractShootingSolver
from ._jacobians import value_and_jacobian


class Newton(AbstractShootingSolver):
    """Newton's method with the exact Jacobian of the residual by forward-mode autodiff
    through the diffrax solve (1 + n initial-value problems per evaluation: the Jacobian by
    n JVP columns), globalised by backtracking on the residual norm.

    Its first step evaluates the starting point, so `optx.root_find(..., max_steps=k)` takes
    k - 1 Newton steps (`plan` counts only those as iterations).

    **Value trials.** The Jacobian where Newton converges is never used, yet it costs n of
    the 1 + n problems. A full step from an exact Jacobian leaves f(y + s) ~ M |s|^2, which
    estimates M; a next trial predicted (M |s|^2 <= `value_margin` x `atol`) to land
    evaluates the residual only (1 problem), keeping the last exact Jacobian. If it misses,
    a chord step from that Jacobian follows, then full evaluations again. Under `jax.vmap`
    the per-row `lax.cond` runs both branches, so vmapped code runs `method.for_vmap()`;
    `plan_batch`'s lanes give value trials a pool of their own (`_lane_host.py`).
    """

    value_trials: bool = eqx.field(static=True, default=True)
    value_margin: float = 1.0
    keeps_rejected_jacobian: ClassVar[bool] = False
    evaluates_start_in_first_step: ClassVar[bool] = True
    evaluation_gives_jacobian: ClassVar[bool] = True

    def evaluate(self, fn, s, args):
        f, aux, jac = value_and_jacobian(fn, s, args)
        return f, aux, jac, 1 + s.shape[0]

    @property
    def takes_value_trials(self) -> bool:
        return self.value_trials

    def value_trial(self, state, step):
        if not self.value_trials:
            return jnp.asarray(False)
        predicted = state.curvature * jnp.sum(step**2)
        return state.fresh & (state.step_length == 1.0) & (predicted <= self.value_margin * self.atol)

    def for_vmap(self) -> "Newton":
        return dataclasses.replace(self, value_trials=False) if self.value_trials else self
