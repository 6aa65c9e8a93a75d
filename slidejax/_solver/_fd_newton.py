"""Paper Alg. 1: Newton's method with a forward-difference Jacobian."""

from typing import ClassVar

from ._base import AbstractShootingSolver
from ._jacobians import value_and_fd_jacobian


class FDNewton(AbstractShootingSolver):
    """Paper Alg. 1: a forward-difference Jacobian at every iteration (eqs. 22-28), 1 + n
    initial-value problems. Like `Newton`, its first step evaluates the starting point."""

    keeps_rejected_jacobian: ClassVar[bool] = False
    evaluates_start_in_first_step: ClassVar[bool] = True
    evaluation_gives_jacobian: ClassVar[bool] = True

    def evaluate(self, fn, s, args):
        f, aux, jac = value_and_fd_jacobian(fn, s, args, self.fd_step)
        return f, aux, jac, 1 + s.shape[0]
