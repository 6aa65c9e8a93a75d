"""What a shooting formulation is to the solvers and the planner: `AbstractResidual`, and
`Shot`, the simulation behind one of its evaluations."""

import abc
from typing import TYPE_CHECKING

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int

from .._dynamics._simulate import SolverSettings

# equinox's documented spelling for pyright (microsoft/pyright#4965): ClassVar to the checker
if TYPE_CHECKING:
    from typing import ClassVar as AbstractClassVar
else:
    from equinox import AbstractClassVar


class Shot(eqx.Module):
    """What a residual evaluation simulated, from the origin (start frame).

    **Fields:** `ok` (the simulation ended cleanly), `pose` at its end, `stop_time`, `steps`
    (accepted ODE steps).
    """

    ok: Bool[Array, ""]
    pose: Float[Array, "3"]
    stop_time: Float[Array, ""]
    steps: Int[Array, ""]


class AbstractResidual(eqx.Module):
    """A shooting formulation: the residual the root finders drive to zero, divided by its
    tolerance, and how its unknowns s hold the planned velocity. Built from its ODE settings
    (`AbstractResidual(settings)`)."""

    settings: eqx.AbstractVar[SolverSettings]
    n_unknowns: AbstractClassVar[int]
    """The length of s: the velocity (Xd0, Yd0, w0), then any other unknown (T_f)."""

    @abc.abstractmethod
    def __call__(self, s, args) -> tuple[Float[Array, " n"], Shot]:
        """`args` = (body, goal in the start frame, Tolerance); returns (scaled residual, Shot)."""

    @abc.abstractmethod
    def unknowns(self, velocity, stop_time) -> Float[Array, " n"]:
        """The unknowns s for a start-frame velocity and its stop time (which only a form
        with T_f among its unknowns uses)."""

    def velocity(self, s) -> Float[Array, "3"]:
        """The start-frame velocity among the unknowns s."""
        return s[:3]
