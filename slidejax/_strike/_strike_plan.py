"""`plan_strike`: plan the velocity, then the strike that gives it, or the nearest one.

Exact mode realises the planned velocity with one impulse (`strike_for_velocity`). With
`nearest=True` the strike is searched for directly: its parameters (contact along the
boundary, angle in the cone, magnitude) map onto feasible strikes only (`strike_map`), and
Levenberg-Marquardt (`_solver._marquardt`) through the differentiable simulator, from
several contacts at once, minimises the distance from the landing pose to the goal.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._body._boundary import Boundary
from .._dynamics._simulate import SolverSettings, simulate
from .._plan._planner import Plan, plan
from .._solver._jacobians import value_and_jacobian
from .._solver._marquardt import Marquardt
from .._solver._residuals import Tolerance
from .._status import SimulationStatus
from ._strike import (
    EDGE,
    NO_FEATURE,
    VERTEX,
    Strike,
    StrikeStatus,
    _strike_jit,
    describe_strike,
    strike_boundary,
    strike_map,
    strike_velocity,
)

# A trust region in parameter space: a quarter of the loop, 2 in beta (tanh saturates), a
# factor e in magnitude; beyond these a linear model of the landing pose means nothing.
SEARCH = Marquardt(max_step=np.array([0.25, 2.0, 1.0]), xtol=0.0, ftol=0.0, min_cost=1e-24, max_damping=1e10)


def _search(body, boundary, goal, start, y0, loop, alpha_max, p_scale, settings, iterations):
    """Levenberg-Marquardt (`Marquardt`) from one start on |(final pose - goal) * (1, 1, L)|^2.

    One exact forward-mode Jacobian per trial (`value_and_jacobian`), so each iteration
    costs the same (good under `vmap`, where all starts run in lock-step); a trial whose
    slide does not stop cleanly is rejected.
    """
    weight = jnp.stack([1.0, 1.0, jnp.sqrt(body.inertia / body.mass)])

    def fn(y, args):
        velocity = strike_velocity(
            body, strike_map(body, boundary, loop, y, alpha_max, p_scale, start), start
        )
        traj = simulate(body, velocity, start, settings=settings, adjoint=diffrax.ForwardMode())
        return (traj.final_pose - goal) * weight, traj.status == SimulationStatus.STOPPED

    def step(carry):
        k, state = carry
        r, ok, jac = value_and_jacobian(fn, state.trial, None)
        return k + 1, SEARCH.update(state, r, ok, jac)

    def keep_going(carry):
        k, state = carry
        return (k < iterations) & ~SEARCH.stop(state)

    init = (jnp.zeros((), iterations.dtype), SEARCH.init(y0, 3))
    _, state = jax.lax.while_loop(keep_going, step, init)
    return state.y, state.r / weight, state.cost


@eqx.filter_jit
def _nearest(body, boundary, goal, start, y0s, loops, alpha_max, p_scale, settings, iterations):
    """All starts at once; returns the best parameters, its loop, pose error and all costs."""
    y, r, cost = jax.vmap(
        lambda y0, loop: _search(
            body, boundary, goal, start, y0, loop, alpha_max, p_scale, settings, iterations
        )
    )(y0s, loops)
    best = jnp.argmin(jnp.where(jnp.isfinite(cost), cost, jnp.inf))
    return y[best], loops[best], r[best], cost


_strike_map_jit = eqx.filter_jit(strike_map)
_strike_velocity_jit = eqx.filter_jit(strike_velocity)


class StrikePlan(eqx.Module):
    """Result of `plan_strike`.

    **Fields:** `plan`, the velocity `Plan` for the goal; `strike`, the `Strike` to make;
    `velocity`, what the strike gives the body (equal to `plan.velocity` for an exact
    strike); `final_pose` where it comes to rest; `pose_error`, max |final_pose - goal| (m,
    rad), inf for an infeasible exact strike; `search_costs`, with `nearest=True` the
    final least-squares cost of every start (NaN otherwise).
    """

    plan: Plan
    strike: Strike
    velocity: Float[Array, 3]
    final_pose: Float[Array, 3]
    pose_error: Float[Array, ""]
    search_costs: Float[Array, " k"]

    @property
    def feasible(self):
        return self.strike.feasible

    @property
    def reason(self) -> str:
        return self.strike.reason


def _starts(boundary: Boundary, count: int) -> tuple[np.ndarray, np.ndarray]:
    """`count` contact parameters spread evenly over the loops, by their length."""
    lengths = np.asarray(boundary.loop_length)
    per = np.maximum(1, np.round(count * lengths / lengths.sum()).astype(int))
    while per.sum() > count:
        per[np.argmax(per)] -= 1
    while per.sum() < count:
        per[np.argmax(lengths / per)] += 1
    s = np.concatenate([(np.arange(n) + 0.5) / n for n in per])
    loops = np.concatenate([np.full(n, k) for k, n in enumerate(per)])
    return s, loops


def _seed(boundary: Boundary, strike: Strike, alpha_max: float):
    """Parameters (loop, s, beta) of an exact strike's contact, to start the search there."""
    feature = strike.feature_name
    assert feature is not None  # seeded only from a strike with a contact (`plan_strike`)
    kind, index = feature
    kind = EDGE if kind == "edge" else VERTEX
    feat = np.asarray(boundary.seg_feature)
    match = np.flatnonzero((feat[:, 0] == kind) & (feat[:, 1] == index))
    if len(match) == 0:  # a vertex the normal does not turn at has no arc: use its edge
        kind, match = EDGE, np.flatnonzero((feat[:, 0] == EDGE) & (feat[:, 1] == index))
    j = int(match[0])
    loop = int(np.asarray(boundary.seg_loop)[j])
    ang = float(strike.angle)
    if kind == EDGE:
        a = np.asarray(boundary.seg_a)[j]
        along = np.linalg.norm(np.asarray(strike.point) - a)
    else:  # angle is measured from the bisector; find where on the vertex's arc it points
        turn = float(np.asarray(boundary.seg_dphi)[j])
        frac = np.clip((ang + 0.5 * turn) / turn, 0.0, 1.0)
        ang = ang + 0.5 * turn - frac * turn
        along = frac * float(np.asarray(boundary.seg_len)[j])
    s = (float(np.asarray(boundary.seg_s)[j]) + along) / float(np.asarray(boundary.loop_length)[loop])
    beta = np.arctanh(np.clip(ang / alpha_max, -0.99, 0.99)) if alpha_max > 0 else 0.0
    return loop, s, beta


def plan_strike(
    body,
    goal,
    start=(0.0, 0.0, 0.0),
    striker_friction: float = 0.0,
    nearest: bool = False,
    *,
    contact_tol: float = 1e-6,
    angle_tol: float = 1e-6,
    starts: int = 8,
    search_iterations: int = 40,
    **plan_kwargs,
) -> StrikePlan:
    """Plan the strike (contact point and impulse) that slides `body` from rest at `start`
    to rest at `goal`.

    **Arguments:**
    - `striker_friction`: mu_s of the point striker; 0 (frictionless) pushes only along
      the inward normal (at a vertex within its normal cone).
    - `nearest`: False: realise the planned velocity exactly, or report (`strike.reason`)
      why no strike can. True: search for the feasible strike that lands closest to the
      goal (least squares through the simulator from `starts` contact points spread over
      the boundary, plus the exact strike's contact when there is one).
    - `contact_tol` (m): a contact this close to a vertex uses the vertex's cone.
    - `angle_tol` (rad): how far outside the cone an exact strike may be and still count.
    - `plan_kwargs`: passed to `plan` (method, formulation, guess, tol, max_iterations,
      settings).

    **Returns:** a `StrikePlan`.

    Example:
    >>> sp = slidejax.plan_strike(body, goal=(0.4, 0.1, 0.5), striker_friction=0.3)
    >>> sp.strike.point_world, sp.strike.impulse, sp.feasible, sp.reason
    """
    mu_s = float(striker_friction)
    if not (np.isfinite(mu_s) and mu_s >= 0):
        raise ValueError(f"striker_friction must be a finite number >= 0, got {striker_friction!r}")
    for name, value in (("contact_tol", contact_tol), ("angle_tol", angle_tol)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if int(starts) < 1 or int(search_iterations) < 1:
        raise ValueError(f"starts and search_iterations must be >= 1, got {starts}, {search_iterations}")
    boundary = strike_boundary(body)
    if plan_kwargs.get("guess") is not None:  # an array, so that each new guess is not a recompile
        plan_kwargs["guess"] = jnp.asarray(plan_kwargs["guess"], dtype=float)
    p = plan(body, goal, start, **plan_kwargs)
    goal, start = jnp.asarray(goal, dtype=float), jnp.asarray(start, dtype=float)
    tol = plan_kwargs.get("tol", Tolerance())
    still = np.sqrt(2.0 * float(body.mu * body.g) * tol.position)  # slides less than the tolerance
    numbers = (jnp.asarray(float(x)) for x in (mu_s, contact_tol, angle_tol, still))
    exact = _strike_jit(body, boundary, p.velocity, start, *numbers)
    if not bool(p.converged):
        flags = (jnp.asarray(False), jnp.asarray(StrikeStatus.PLAN_FAILED, dtype=jnp.int32))
        exact = eqx.tree_at(lambda s: (s.feasible, s.status), exact, flags)
    if not nearest:
        reason = describe_strike(body, boundary, exact, mu_s)
        if not bool(p.converged):
            reason = f"the velocity plan did not converge ({p.message}); no strike planned"
        good = bool(exact.feasible)
        return StrikePlan(
            plan=p,
            strike=dataclasses.replace(exact, reason=reason),
            velocity=p.velocity,
            final_pose=jnp.where(good, p.final_pose, jnp.nan),
            pose_error=jnp.where(good, p.residual, jnp.inf),
            search_costs=jnp.full((starts + 1,), jnp.nan),
        )
    return _plan_nearest(
        body, boundary, goal, start, p, exact, mu_s, int(starts), int(search_iterations), plan_kwargs
    )


def _plan_nearest(body, boundary, goal, start, p, exact, mu_s, starts, iterations, plan_kwargs):
    alpha_max = float(np.arctan(mu_s))
    s0, loops = _starts(boundary, starts + 1)  # the last is replaced by the exact contact if any
    beta0 = np.zeros_like(s0)
    lgyr = float(np.sqrt(body.inertia / body.mass))
    dist = max(
        float(jnp.linalg.norm(goal[:2] - start[:2])), lgyr * abs(float(goal[2] - start[2])), 1e-3 * lgyr
    )
    p_scale = float(body.mass) * np.sqrt(2.0 * float(body.mu * body.g) * dist)  # v^2 = 2 mu g d
    gamma0 = np.zeros_like(s0)
    if bool(p.converged) and int(exact.feature[0]) != NO_FEATURE:
        loops[-1], s0[-1], beta0[-1] = _seed(boundary, exact, alpha_max)
        gamma0[-1] = np.log(float(exact.magnitude) / p_scale)
    y0s = jnp.asarray(np.stack([s0, beta0, gamma0], axis=1))
    settings = plan_kwargs.get("settings", SolverSettings())
    alpha_max, p_scale = jnp.asarray(alpha_max), jnp.asarray(p_scale)
    y, loop, r, costs = _nearest(
        body,
        boundary,
        goal,
        start,
        y0s,
        jnp.asarray(loops),
        alpha_max,
        p_scale,
        settings,
        jnp.asarray(iterations),
    )
    strike = _strike_map_jit(body, boundary, loop, y, alpha_max, p_scale, start)
    velocity = _strike_velocity_jit(body, strike, start)
    err = float(jnp.max(jnp.abs(r)))
    reason = f"nearest feasible strike: it lands {err:.3g} (m, rad) from the goal; exact strike: " + (
        describe_strike(body, boundary, exact, mu_s) if bool(p.converged) else f"no plan ({p.message})"
    )
    strike = dataclasses.replace(strike, reason=reason)
    return StrikePlan(
        plan=p,
        strike=strike,
        velocity=velocity,
        final_pose=goal + r,
        pose_error=jnp.max(jnp.abs(r)),
        search_costs=costs,
    )
