"""The planner: initial guess, `plan`, and implicit gradients of the planned velocity.

`plan` poses the problem in the start frame (rigid-motion invariance), solves the shooting
residual with a root finder, re-simulates the answer from the real start pose to check that
it lands, and returns a `Plan`. Gradients of `Plan.velocity` with respect to the goal, the
start, mu and the body's parameters come from the implicit function theorem,
dv/dp = -J^-1 dF/dp at the solution, never from differentiating through the iterations.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ._dynamics import SolverSettings, simulate
from ._residuals import (
    BoundaryValueResidual,
    EventResidual,
    Tolerance,
    rotation,
    to_start_frame,
    velocity_to_start_frame,
    velocity_to_world,
)
from ._solvers import Broyden, FDNewton, Newton, _Shooting
from ._status import PlanStatus, SimulationStatus

METHODS = {
    "newton": Newton,
    "broyden": Broyden,
    "broyden_exact": lambda: Broyden(initial_jacobian="exact"),
    "fd_newton": FDNewton,
}
FORMULATIONS = {"event": EventResidual, "tpbv": BoundaryValueResidual}


class Plan(eqx.Module):
    """A planned initial velocity.

    **Fields:** `velocity` (Xd0, Yd0, w0) world frame; `stop_time`; `converged` (it lands on
    the goal within tolerance when re-simulated from the start); `iterations`; `ode_solves`
    (initial-value problems: each residual, each Jacobian column or finite difference, the
    automatic guess's and the final check's); `residual`, max |final pose - goal| (m, rad)
    of the check; `status` (a `PlanStatus` code, `.message` reads it); `final_pose` of the
    check; `history` (max |scaled residual| per iteration) and `iterates` (the unknowns per
    iteration, start frame), NaN past the last iteration.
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

    @property
    def message(self):
        return PlanStatus.describe(self.status)


def _spin_deceleration(body):
    """alpha = mu g (int rho |r| dA) / I: angular deceleration of a pure spin about the COM."""
    moment = jnp.sum(body.node_mass * jnp.sqrt(jnp.sum(body.nodes**2, axis=-1)))
    return body.mu * body.g * moment / body.inertia


def initial_guess(body, goal_local, settings: SolverSettings = SolverSettings(), rounds: int = 2):
    """Physics-based guess in the start frame: (velocity, stop time, ode solves).

    Start from the decoupled closed forms: pure translation stops after v^2 / (2 mu g), so
    v = sqrt(2 mu g d) toward the goal; a pure spin stops after w^2 / (2 alpha). Spinning
    and sliding share the friction, so each travels further than alone and the path bends:
    `rounds` times, simulate, then turn the velocity by the angle between the reached and
    the wanted displacement and rescale speed and spin by the square root of the wanted
    over the reached distance and angle. Coulomb friction has no velocity scale, so scaling
    every velocity by k scales the path by k^2 (and time by k): the square root is that
    law, not a tuned step, and needs no clipping.

    Newton (event form) converged from this guess on every one of 10 000 random goals
    (0.05-3 m, -3..3 rad, mu 0.2-1, the paper's four bodies), and from the closed forms
    alone (`rounds=0`) on all of 900, with one iteration more on average.
    """
    d = goal_local[:2]
    dist = jnp.sqrt(jnp.sum(d**2))
    direction = jnp.where(dist > 0, d / jnp.where(dist > 0, dist, 1.0), jnp.array([1.0, 0.0]))
    v = jnp.sqrt(2 * body.mu * body.g * dist) * direction
    dth = goal_local[2]
    alpha = _spin_deceleration(body)
    w = jnp.sign(dth) * jnp.sqrt(2 * alpha * jnp.abs(dth))
    stop_time = jnp.maximum(jnp.sqrt(jnp.sum(v**2)) / (body.mu * body.g), jnp.abs(w) / alpha)

    def ratio(want, got):
        ok = (jnp.abs(got) > 0) & (jnp.sign(got) == jnp.sign(want)) & (jnp.abs(want) > 0)
        r = jnp.where(ok, want / jnp.where(ok, got, 1.0), 1.0)
        return jnp.sqrt(r)

    def refine(_, carry):
        velocity, _ = carry
        v, w = velocity[:2], velocity[2]
        traj = simulate(body, velocity, settings=settings)
        reached = traj.final_pose
        got = jnp.sqrt(jnp.sum(reached[:2] ** 2))
        turn = jnp.arctan2(reached[0] * d[1] - reached[1] * d[0], jnp.dot(reached[:2], d))
        turn = jnp.where((got > 0) & (dist > 0), turn, 0.0)
        scale, spin = ratio(dist, got), ratio(dth, reached[2])
        v = scale * (rotation(turn) @ v)
        return jnp.concatenate([v, (w * spin)[None]]), traj.stop_time * jnp.maximum(scale, spin)

    # One compiled copy of the simulation serves every round.
    velocity, stop_time = jax.lax.fori_loop(0, rounds, refine, (jnp.concatenate([v, w[None]]), stop_time))
    velocity = jnp.where(jnp.all(jnp.isfinite(velocity)), velocity, 0.0)
    return velocity, stop_time, rounds


def _resolve_method(method) -> _Shooting:
    if isinstance(method, _Shooting):
        return method
    if isinstance(method, str) and method in METHODS:
        return METHODS[method]()
    raise ValueError(
        f"method must be one of {sorted(METHODS)} or a solver object "
        f"(slidejax.Newton(), Broyden(), FDNewton()), got {method!r}"
    )


def _pose_error(body, settings, v_local, goal_local, adjoint):
    return simulate(body, v_local, settings=settings, adjoint=adjoint).final_pose - goal_local


def _implicit(settings):
    """v*(goal, body) with the implicit-function-theorem VJP (reverse mode)."""

    @jax.custom_vjp
    def velocity(goal_local, dyn_body, static_body, v_star):
        return v_star

    def fwd(goal_local, dyn_body, static_body, v_star):
        return v_star, (goal_local, dyn_body, static_body, v_star)

    def bwd(res, g):
        goal_local, dyn_body, static_body, v_star = res
        body = eqx.combine(dyn_body, static_body)
        jac = jax.jacfwd(lambda v: _pose_error(body, settings, v, goal_local, diffrax.ForwardMode()))(v_star)
        lam = jnp.linalg.solve(jac.T, g)

        def err(goal_l, dyn):
            return _pose_error(
                eqx.combine(dyn, static_body),
                settings,
                v_star,
                goal_l,
                diffrax.RecursiveCheckpointAdjoint(),
            )

        _, vjp = jax.vjp(err, goal_local, dyn_body)
        cot_goal, cot_body = vjp(-lam)
        zeros_static = jax.tree_util.tree_map(lambda x: np.zeros(np.shape(x), jax.dtypes.float0), static_body)
        return cot_goal, cot_body, zeros_static, jnp.zeros_like(v_star)

    velocity.defvjp(fwd, bwd)
    return velocity


@eqx.filter_jit
def _plan(body, goal, start, guess, method, formulation, tol, max_iterations, settings):
    residual = FORMULATIONS[formulation](settings)
    goal_local = to_start_frame(goal, start)
    sg_body, sg_goal = jax.lax.stop_gradient((body, goal_local))
    if guess is None:
        v0, t0, guess_solves = initial_guess(sg_body, sg_goal, settings)
    else:
        guess = jax.lax.stop_gradient(jnp.asarray(guess, dtype=float))
        v0 = velocity_to_start_frame(guess[:3], jax.lax.stop_gradient(start))
        if guess.shape[0] == 4:
            t0, guess_solves = guess[3], 0
        elif formulation == "tpbv":
            t0, guess_solves = simulate(sg_body, v0, settings=settings).stop_time, 1
        else:
            t0, guess_solves = jnp.zeros(()), 0
    s0 = residual.unknowns(v0, t0)
    sol = optx.root_find(
        residual,
        method,
        s0,
        args=(sg_body, sg_goal, tol),
        options={"history": max_iterations + 1},
        has_aux=True,
        max_steps=max_iterations + int(method._lazy_start),  # a lazy start spends one evaluating s0
        throw=False,
    )
    state = sol.state
    v_star = residual.velocity(sol.value)
    dyn, static = eqx.partition(body, eqx.is_inexact_array)
    v_local = _implicit(settings)(goal_local, dyn, static, v_star)
    velocity = velocity_to_world(v_local, start)
    check = simulate(body, velocity, start, settings=settings)
    error = check.final_pose - goal
    landed = (check.status == SimulationStatus.STOPPED) & jnp.all(jnp.abs(error) <= tol.pose_scale())
    solved = state.ok & (method.norm(state.f) <= method.atol)
    code = jnp.where(
        solved,
        jnp.where(landed, PlanStatus.CONVERGED, PlanStatus.NOT_LANDED),
        jnp.where(
            state.done,
            state.code,
            jnp.where(jnp.all(jnp.isfinite(sol.value)), PlanStatus.MAX_ITERATIONS, PlanStatus.NONFINITE),
        ),
    )
    code = jnp.where(~solved & (code == PlanStatus.CONVERGED), PlanStatus.MAX_ITERATIONS, code)
    return Plan(
        velocity=velocity,
        stop_time=check.stop_time,
        converged=code == PlanStatus.CONVERGED,
        iterations=state.count,
        ode_solves=state.ode_solves + guess_solves + 1,
        residual=jnp.max(jnp.abs(error)),
        status=code.astype(jnp.int32),
        final_pose=check.final_pose,
        history=state.history,
        iterates=state.iterates,
    )


def _check_pose(name, value):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,):
        raise ValueError(f"{name} must be a pose (X, Y, theta) of 3 numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}; give X, Y in m and theta in rad")


def plan(
    body,
    goal,
    start=(0.0, 0.0, 0.0),
    method="newton",
    formulation: str = "event",
    guess=None,
    *,
    tol: Tolerance = Tolerance(),
    max_iterations: int = 40,
    settings: SolverSettings = SolverSettings(),
) -> Plan:
    """Plan the initial velocity that slides `body` from `start` to rest at `goal`.

    **Arguments:**
    - `body`: a `Body`.
    - `goal`, `start`: poses (X, Y, theta); theta unwrapped (7 rad is more than a turn).
    - `method`: "newton" (exact autodiff Jacobian), "broyden" (paper Alg. 2),
      "broyden_exact" (Broyden seeded with the exact Jacobian), "fd_newton" (Alg. 1), or a
      solver object such as `Newton(line_search=False)`.
    - `formulation`: "event" (stop event, 3 unknowns) or "tpbv" (paper eqs. 13-18).
    - `guess`: initial (Xd0, Yd0, w0[, T_f]) in the world frame; None for the automatic,
      physics-based guess.
    - `tol`: `Tolerance(position=1e-6, angle=1e-6, velocity=1e-6)`.
    - `max_iterations`: cap on root-finder iterations.

    **Returns:** a `Plan`. Inside `jit`/`vmap` pass arrays; errors for bad input are raised
    here, at the Python boundary, only for concrete values.

    Example:
    >>> p = slidejax.plan(body, goal=(1.5, 2.0, 1.0))
    >>> p.velocity, p.converged, p.message
    """
    concrete = not any(isinstance(x, jax.core.Tracer) for x in (goal, start))
    if concrete:
        _check_pose("goal", goal)
        _check_pose("start", start)
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be 'event' or 'tpbv', got {formulation!r}")
    if int(max_iterations) < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    solver = _resolve_method(method)
    if guess is not None and not isinstance(guess, jax.core.Tracer):
        g = np.asarray(guess, dtype=np.float64)
        if g.shape not in ((3,), (4,)) or not np.all(np.isfinite(g)):
            raise ValueError(f"guess must be 3 (or 4 for tpbv) finite numbers, got {guess!r}")
    return _plan(
        body,
        jnp.asarray(goal, dtype=float),
        jnp.asarray(start, dtype=float),
        guess,
        solver,
        formulation,
        tol,
        int(max_iterations),
        settings,
    )
