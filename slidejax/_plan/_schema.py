"""The `Plan`, written once: the class, its field names, and the fields of rows never solved.

Everything that moves plans as plain arrays (the compiled executables' outputs, the batch's
numpy buffers, the command line) takes its field names from `PLAN_FIELDS`. This module
imports no model code (equinox and jaxtyping only), so that a warm `slidejax plan` reads a
`Plan` without importing diffrax or optimistix.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._status import PlanStatus


class Plan(eqx.Module):
    """A planned initial velocity.

    **Fields:** `velocity` (Xd0, Yd0, w0) world frame; `stop_time`; `converged` (it lands on
    the goal within tolerance, certified by an accurate re-simulation with its own error
    estimate included, `_certify`); `iterations`; `ode_solves` (initial-value problems: each
    residual, each Jacobian column or finite difference, the automatic guess's, and the
    certifying check's); `residual`, a bound on the landing error (m, rad): the larger of the
    distance to the goal plus its error estimate and the angle miss plus its error estimate;
    `status` (a `PlanStatus` code, `.message` reads it); `final_pose` of the check; `history`
    (max |scaled residual| per iteration) and `iterates` (the unknowns per iteration, start
    frame), NaN past the last iteration; `jacobian`, the root finder's last Jacobian of the
    final pose (and for tpbv the speed) in the unknowns, start frame (exact for Newton, at its
    last full evaluation: one converged step before the answer when the last trial was a value
    trial; the secant estimate for Broyden); `steps`, the ODE steps of each guess round and
    then of each iteration's evaluation (-1 past the last).

    The root finder iterates on fast simulations; the certifying check re-simulates its answer
    (Dopri8, steps chosen on their landing error) from the origin and moves it onto the start
    pose, the motion being invariant under rigid motions. Where it misses, the velocity is
    corrected (Newton steps) and checked again; a plan it cannot certify is UNCERTIFIED.
    """

    velocity: Float[Array, 3]
    stop_time: Float[Array, ""]
    converged: Bool[Array, ""]
    iterations: Int[Array, ""]
    ode_solves: Int[Array, ""]
    residual: Float[Array, ""]
    status: Int[Array, ""]
    final_pose: Float[Array, 3]
    history: Float[Array, " k"]
    iterates: Float[Array, "k n"]
    jacobian: Float[Array, "n n"] | None = None
    steps: Int[Array, " m"] | None = None

    @property
    def message(self):
        return PlanStatus.describe(self.status)


PLAN_FIELDS = tuple(f.name for f in dataclasses.fields(Plan))


def plan_fields(plan: Plan) -> dict:
    """The fields of `plan` as a dict, in `PLAN_FIELDS` order; `Plan(**fields)` undoes it."""
    return {name: getattr(plan, name) for name in PLAN_FIELDS}


def unsolved_fields(rows: int, history: int, unknowns: int, steps: int) -> dict:
    """The fields (numpy, leading axis `rows`) of rows that were never solved: NaN numbers,
    status NONFINITE, no iterations; `history` entries per row (max_iterations + 1),
    `unknowns` per iterate and `steps` per row (guess rounds + history)."""
    nan = np.nan
    fields = dict(
        velocity=np.full((rows, 3), nan),
        stop_time=np.full(rows, nan),
        converged=np.zeros(rows, bool),
        iterations=np.zeros(rows, np.int32),
        ode_solves=np.zeros(rows, np.int32),
        residual=np.full(rows, nan),
        status=np.full(rows, int(PlanStatus.NONFINITE), np.int32),
        final_pose=np.full((rows, 3), nan),
        history=np.full((rows, history), nan),
        iterates=np.full((rows, history, unknowns), nan),
        jacobian=np.full((rows, unknowns, unknowns), nan),
        steps=np.full((rows, steps), -1, np.int32),
    )
    return {name: fields[name] for name in PLAN_FIELDS}
