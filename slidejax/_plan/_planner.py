"""The planner: initial guess, `plan`, and implicit gradients of the planned velocity.

`plan` poses the problem in the start frame (rigid-motion invariance), solves the shooting
residual with a root finder, re-simulates the answer from the real start pose to check that
it lands, and returns a `Plan`. Gradients of `Plan.velocity` with respect to the goal, the
start, mu and the body's parameters come from the implicit function theorem,
dv/dp = -J^-1 dF/dp at the solution, never from differentiating through the iterations.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._dynamics._simulate import SolverSettings, simulate
from .._frames import rotation, to_start_frame, to_world, velocity_to_start_frame, velocity_to_world
from .._linalg import solve as small_solve
from .._solver import AbstractResidual, AbstractShootingSolver, Broyden, FDNewton, Newton
from .._solver._residuals import BoundaryValueResidual, EventResidual, Tolerance
from .._status import PlanStatus
from ._certify import certify
from ._config import PlanConfig
from ._guess import ROUNDS, initial_guess, model_jacobian
from ._schema import PLAN_FIELDS, Plan, plan_fields

METHODS: dict[str, Callable[[], AbstractShootingSolver]] = {
    "newton": Newton,
    "broyden": Broyden,
    "broyden_exact": lambda: Broyden(initial_jacobian="exact"),
    # the closed-form model Jacobian, the guess's last round as a secant pair: no FD problems
    "broyden_model": lambda: Broyden(initial_jacobian="given"),
    "fd_newton": FDNewton,
}
FORMULATIONS: dict[str, type[AbstractResidual]] = {"event": EventResidual, "tpbv": BoundaryValueResidual}


def _resolve_method(method) -> AbstractShootingSolver:
    if isinstance(method, AbstractShootingSolver):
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
        lam = small_solve(jac.T, g)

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
def _plan(
    body, goal, start, guess, method, formulation, tol, max_iterations, settings, warm=None, check=None
):
    """One plan, traced. `warm` = (velocity, Jacobian of the final pose in it, use): a start
    frame warm start (from a solved neighbouring goal) that replaces the automatic guess
    where `use` is true (one flag for a whole vmapped chunk, so `lax.cond` stays a branch).
    `check`: the settings of the certifying simulation (None: `_certify.settings_for(tol)`)."""
    residual = FORMULATIONS[formulation](settings)
    goal_local = to_start_frame(goal, start)
    sg_body, sg_goal = jax.lax.stop_gradient((body, goal_local))
    scale = tol.pose_scale()
    options = {"history": max_iterations + 1}
    given = method.starts_from_given_jacobian
    if guess is None:
        v0, t0, jac0, secant, guess_solves, guess_steps = _automatic_start(sg_body, sg_goal, settings, warm)
        if given:
            options["jacobian"] = jac0 / scale[:, None]
            # the guess rounds' simulations are secant pairs for free
            options["secant"] = (secant[0], (secant[1] - sg_goal) / scale)
    else:
        guess_steps = jnp.zeros((0,), jnp.int32)
        guess = jax.lax.stop_gradient(jnp.asarray(guess, dtype=float))
        v0 = velocity_to_start_frame(guess[:3], jax.lax.stop_gradient(start))
        if guess.shape[0] == 4:
            t0, guess_solves = guess[3], 0
        elif formulation == "tpbv":
            t0, guess_solves = simulate(sg_body, v0, settings=settings).stop_time, 1
        else:
            t0, guess_solves = jnp.zeros(()), 0
    if given and "jacobian" not in options:
        options["jacobian"] = model_jacobian(sg_body, v0) / scale[:, None]
    guess_solves = jnp.asarray(guess_solves, jnp.int32)
    if given and formulation != "event":
        raise ValueError('Broyden(initial_jacobian="given") plans the event formulation only')
    s0 = residual.unknowns(v0, t0)
    sol = optx.root_find(
        residual,
        method,
        s0,
        args=(sg_body, sg_goal, tol),
        options=options,
        has_aux=True,
        max_steps=method.max_steps_for(max_iterations),
        throw=False,
    )
    state = sol.state
    v_star = residual.velocity(sol.value)
    # the landing check, certified by an accurate simulation (and corrected where it misses)
    pose_jacobian = state.jac * scale[:, None] if residual.n_unknowns == 3 else jnp.full((3, 3), jnp.nan)
    check = certify(sg_body, sg_goal, v_star, pose_jacobian, tol, check)
    v_star = jnp.where(method.converged(state), check.velocity, v_star)
    dyn, static = eqx.partition(body, eqx.is_inexact_array)
    v_local = _implicit(settings)(goal_local, dyn, static, v_star)
    velocity = velocity_to_world(v_local, start)
    return outcome(method, tol, goal, start, sol.value, velocity, state, guess_solves, guess_steps, check)


def outcome(method, tol, goal, start, y, velocity, state, guess_solves, guess_steps, check=None) -> Plan:
    """The `Plan` of a finished root find: iterate y, world `velocity`, solver `state`, and
    the certifying `check` (`_certify.Check`) of the velocity.

    The landing check is `check`'s simulation; the problem is invariant under rigid motions,
    so the slide from `start` is its pose moved onto the start frame. Without `check` (the
    lanes, whose engine certifies afterwards) it is the solver's last simulation, of exactly
    y, and the status is provisional.
    """
    scale = tol.pose_scale()
    shot = state.aux
    if check is None:
        pose_local, stop_time, ok, shots = shot.pose, shot.stop_time, shot.ok, 0
    else:
        pose_local, stop_time, ok, shots = check.pose, check.stop_time, check.stopped, check.shots
    pose = to_world(pose_local, start)
    error = jax.lax.stop_gradient(pose) - goal
    # d(final pose)/d(goal) = I at a landed plan: the pose follows the goal it lands on.
    final_pose = goal + jax.lax.stop_gradient(error)
    if check is None:
        landed, residual = jnp.all(jnp.abs(error) <= scale), jnp.max(jnp.abs(error))
    else:  # the residual bounds the true landing error: the check's own error included
        landed, residual = check.certified, jnp.max(check.bound(to_start_frame(goal, start)))
    landed = ok & (state.count >= 0) & landed
    missed = PlanStatus.NOT_LANDED if check is None else PlanStatus.UNCERTIFIED
    is_solved = method.converged(state)
    code = jnp.where(
        is_solved,
        jnp.where(landed, PlanStatus.CONVERGED, missed),
        jnp.where(
            state.done,
            state.code,
            jnp.where(jnp.all(jnp.isfinite(y)), PlanStatus.MAX_ITERATIONS, PlanStatus.NONFINITE),
        ),
    )
    code = jnp.where(~is_solved & (code == PlanStatus.CONVERGED), PlanStatus.MAX_ITERATIONS, code)
    n = state.jac.shape[0]
    return Plan(
        velocity=velocity,
        stop_time=jax.lax.stop_gradient(stop_time),
        converged=code == PlanStatus.CONVERGED,
        iterations=state.count,
        ode_solves=state.ode_solves + guess_solves + shots,
        residual=residual,
        status=code.astype(jnp.int32),
        final_pose=final_pose,
        history=state.history,
        iterates=state.iterates,
        jacobian=jax.lax.stop_gradient(state.jac * jnp.append(scale, tol.velocity)[:n, None]),
        steps=jnp.concatenate([guess_steps, state.steps]),
    )


def _automatic_start(body, goal_local, settings, warm):
    """(velocity, stop time, model Jacobian, secant pair, solves, steps) of the automatic
    guess, or of the warm start `warm` = (velocity, Jacobian, use) where `use` is true."""

    def automatic(_):
        r = initial_guess(body, goal_local, settings)
        pose = jnp.where(jnp.isfinite(r.reached), r.reached, 0.0)
        jac = model_jacobian(body, r.velocity)
        return r.velocity, r.stop_time, jac, (r.tried, pose), jnp.asarray(r.rounds), r.steps

    if warm is None:
        return automatic(None)
    v, jac, use = jax.lax.stop_gradient(warm[:3])

    def warm_start(_):
        # zero secant steps (s_prev = s0) leave the neighbour's Jacobian as it is
        steps = jnp.full((ROUNDS,), -1, jnp.int32)
        same = jnp.broadcast_to(v, (ROUNDS, 3)), jnp.broadcast_to(goal_local, (ROUNDS, 3))
        return v, jnp.zeros(()), jac, same, jnp.asarray(0), steps

    return jax.lax.cond(use, warm_start, automatic, None)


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
    method: str | AbstractShootingSolver = "newton",
    formulation: str = "event",
    guess=None,
    *,
    tol: Tolerance = Tolerance(),
    max_iterations: int = 40,
    settings: SolverSettings = SolverSettings(),
    guess_jacobian=None,
    check_settings: SolverSettings | None = None,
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
    - `check_settings`: ODE settings of the certifying re-simulation (default: Dopri8 with
      steps chosen on their landing error, 3e-3 of the pose tolerance each; `_certify`).
    - `guess_jacobian`: with `guess` (3 numbers), d(final pose)/d(velocity) at the guess,
      world frame (e.g. `Plan.jacobian` of a solved neighbour, rotated): the initial
      Jacobian of `Broyden(initial_jacobian="given")` ("broyden_model"); a warm start.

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
    warm = None
    start = jnp.asarray(start, dtype=float)
    if guess_jacobian is not None:
        jac = jnp.asarray(guess_jacobian, dtype=float)
        if guess is None or jnp.shape(guess) != (3,) or jac.shape != (3, 3) or formulation != "event":
            raise ValueError("guess_jacobian (3 x 3) needs a guess of 3 numbers and the event formulation")
        # into the start frame: J_local = B^T J B, B = blockdiag(R(start theta), 1)
        rot = jnp.eye(3).at[:2, :2].set(rotation(start[2]))
        warm = (
            velocity_to_start_frame(jnp.asarray(guess, dtype=float), start),
            rot.T @ jac @ rot,
            jnp.asarray(True),
        )
        guess = None
    inputs = (body, jnp.asarray(goal, dtype=float), start, guess, warm)
    config = PlanConfig(solver, formulation, tol, int(max_iterations), settings, check_settings)
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(inputs)):
        return _plan_compiled(*inputs, config)
    body, goal, start, guess, warm = inputs
    return _plan_configured(body, goal, start, guess, config, warm)


def _plan_configured(body, goal, start, guess, config: PlanConfig, warm=None) -> Plan:
    """`_plan` with the options of `config`."""
    solve = (config.method, config.formulation, config.tol, config.max_iterations, config.settings)
    return _plan(body, goal, start, guess, *solve, warm, config.check_settings)


def _plan_compiled(body, goal, start, guess, warm, config: PlanConfig) -> Plan:
    """`_plan` on concrete inputs, through a whole compiled executable (`_aot`): kept on
    disk, so that another process plans without tracing or compiling."""
    from .._compiled import _aot

    leaves, rebuild, identity = _aot.split(body)
    arrays = jax.tree_util.tree_map(np.asarray, (goal, start, guess, warm))
    args = (leaves, *arrays)

    def make():
        def fn(leaves, goal, start, guess, warm):
            return plan_fields(_plan_configured(rebuild(leaves), goal, start, guess, config, warm))

        return fn

    run = _aot.compiled("plan_one", make, args, PLAN_FIELDS, (config.key(), identity))
    return Plan(**run(*args))
