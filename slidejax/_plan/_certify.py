"""Certified landings: a plan counts as converged only if it lands within the tolerance with
the integration error of its check included.

The root finders iterate on fast, loose simulations (the batch's at rtol 2e-8), whose final
pose can be off by more than the pose tolerance on long turning slides. So the answer is
re-simulated once more by a more accurate integrator (`CERTIFY`: Dopri8, steps chosen on
their landing error, `SolverSettings.landing_control`) that also estimates its own error
(`Trajectory.error`). The landing is certified when, in each pose component,

    |final pose - goal| + error estimate <= tolerance.

Where the accurate simulation misses, the velocity is corrected by a Newton step with the
solver's Jacobian and simulated again, up to `CORRECTIONS` times. Each step starts from the
best check so far, with the Jacobian updated by the secant between it and the latest other
check (eq. (34)): a step that made things worse still teaches the Jacobian, and is not
taken from. A plan that still cannot be
certified gets `PlanStatus.UNCERTIFIED`. `plan` runs the loop inside its traced function
(`certify`); `plan_batch`'s lanes run one vmapped pass per correction over the rows that
need it (`step`), so that a chunk is not held to its slowest row.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._dynamics._simulate import SolverSettings, simulate
from .._frames import array_namespace
from .._linalg import solve as small_solve
from .._solver._jacobians import secant_update
from .._status import SimulationStatus
from ._guess import model_jacobian

# Dopri8 reaches the accuracy in fewer steps than Tsit5 (27 against ~80 on spin-heavy slides,
# with a landing error 10x smaller); `atol` is set per tolerance by `settings_for`.
CERTIFY = SolverSettings(solver=diffrax.Dopri8(), rtol=3e-9, atol=3e-9, max_steps=4096, landing_control=True)
STEP_SHARE = 3e-3  # each step may move the landing by this share of the pose tolerance
CORRECTIONS = 4


def settings_for(tol, settings: SolverSettings = CERTIFY) -> SolverSettings:
    """`settings` with the per-step landing budget set from the pose tolerance `tol`."""
    budget = STEP_SHARE * jnp.minimum(tol.position, tol.angle)
    if not isinstance(budget, jax.core.Tracer):
        budget = float(budget)  # a constant of the compiled code, as the tolerance is
    return dataclasses.replace(settings, rtol=budget, atol=budget)


class Check(eqx.Module):
    """The certifying simulation of a plan, start frame.

    **Fields:** `velocity` (corrected, if it had to be), `pose` where it stops, `stop_time`,
    `error` (the integration error estimate of `pose`), `stopped`, `certified`, `shots`
    (simulations run), `steps` (ODE steps of the last), `jacobian` (of the pose in the
    velocity, as the last correction used it), `miss` (the larger of the two `bound`s, in
    units of their tolerances: certified at <= 1). The batch engine keeps checks of many rows
    (numpy, a leading axis).
    """

    velocity: Float[Array | np.ndarray, "*rows 3"]
    pose: Float[Array | np.ndarray, "*rows 3"]
    stop_time: Float[Array | np.ndarray, "*rows"]
    error: Float[Array | np.ndarray, "*rows 3"]
    stopped: Bool[Array | np.ndarray, "*rows"]
    certified: Bool[Array | np.ndarray, "*rows"]
    shots: Int[Array | np.ndarray, "*rows"]
    steps: Int[Array | np.ndarray, "*rows"]
    jacobian: Float[Array | np.ndarray, "*rows 3 3"]
    miss: Float[Array | np.ndarray, "*rows"]

    def bound(self, goal_local):
        """(distance, angle) bounds on the true landing error: |pose - goal| + error, the
        distance in the plane so that it holds in any frame (world components included)."""
        return bound(self.pose, self.error, goal_local)


def bound(pose, error, goal_local) -> Float[Array, "... 2"]:
    """See `Check.bound`; on the last axis, so that the batch engine bounds its numpy rows too."""
    xp = array_namespace(pose, error, goal_local)
    miss = pose - goal_local

    def planar(d):
        return xp.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)

    return xp.stack([planar(miss) + planar(error), xp.abs(miss[..., 2]) + error[..., 2]], axis=-1)


def step(body, goal_local, velocity, jac, pose, before, correct, tol, settings) -> Check:
    """One certifying simulation; first, where `correct`, a Newton step from `pose` (where
    the last check's `velocity` stopped), with `jac` updated by the secant from `before` =
    (velocity, pose) of the check before it (equal to the last one: no update). No
    gradients: the check chooses and verifies, it is not differentiated."""
    inputs = (body, goal_local, velocity, jac, pose, before)
    body, goal_local, velocity, jac, pose, before = jax.lax.stop_gradient(inputs)
    # the closed-form model where no Jacobian is given (the tpbv form's is not the pose's)
    jac = jnp.where(jnp.all(jnp.isfinite(jac)), jac, model_jacobian(body, velocity))
    jac = secant_update(jac, velocity - before[0], pose - before[1])
    newton = small_solve(jac, pose - goal_local)
    v = jnp.where(correct & jnp.all(jnp.isfinite(newton)), velocity - newton, velocity)
    traj = simulate(body, v, settings=settings, adjoint=diffrax.ForwardMode())
    assert traj.error is not None  # `simulate` always estimates it
    stopped = traj.status == SimulationStatus.STOPPED
    miss = jnp.max(bound(traj.final_pose, traj.error, goal_local) / jnp.stack([tol.position, tol.angle]))
    miss = jnp.where(stopped & jnp.isfinite(miss), miss, jnp.inf)
    certified = miss <= 1.0
    one = jnp.asarray(1, jnp.int32)
    steps = traj.steps.astype(jnp.int32)
    return Check(v, traj.final_pose, traj.stop_time, traj.error, stopped, certified, one, steps, jac, miss)


def certify(body, goal_local, velocity, jac, tol, settings=None, corrections: int = CORRECTIONS) -> Check:
    """Certify `velocity` (start frame) for `goal_local`, correcting it up to `corrections`
    times with the pose Jacobian `jac`: the loop of `plan`. The first pass is the loop's
    first iteration (no correction, no secant step), so the graph holds one simulation."""
    settings = settings_for(tol) if settings is None else settings
    dtype = jnp.result_type(velocity)
    nothing = jnp.zeros((3,), dtype)
    # no check yet: `shots` 0 marks it, so that the first check is kept whatever its miss
    start = Check(
        velocity,
        goal_local,
        nothing[0],
        nothing,
        jnp.asarray(True, bool),
        jnp.asarray(False, bool),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(jac, dtype),
        jnp.asarray(jnp.inf, dtype),
    )

    def more(carry):
        best, _ = carry
        return ~best.certified & best.stopped & (best.shots <= corrections)

    def again(carry):
        best, other = carry
        first = best.shots == 0
        new = step(body, goal_local, best.velocity, best.jacobian, best.pose, other, ~first, tol, settings)
        kept = keep_best(best, new)
        return jax.tree_util.tree_map(
            lambda a, b: jnp.where(first, a, b), (new, (new.velocity, new.pose)), kept
        )

    return jax.lax.while_loop(more, again, (start, (velocity, goal_local)))[0]


def keep_best(best: Check, new: Check):
    """(the better of two checks, with the new Jacobian and both shots counted; the other
    one's (velocity, pose), the secant's far end for the next step). Row by row for checks
    with a leading axis of rows (the batch engine's, numpy)."""
    xp = array_namespace(best.miss, new.miss)
    better = new.miss < best.miss

    def pick(a, b):
        return xp.where(xp.reshape(better, better.shape + (1,) * (a.ndim - better.ndim)), a, b)

    chosen = jax.tree_util.tree_map(pick, new, best)
    chosen = eqx.tree_at(lambda c: (c.jacobian, c.shots), chosen, (new.jacobian, best.shots + new.shots))
    return chosen, (pick(best.velocity, new.velocity), pick(best.pose, new.pose))
