"""Continuous batching: a pool of lanes, each planning one goal, refilled as goals finish.

Under `vmap` a chunk of whole plans runs in lock-step until its slowest row is done, and
rows need from 2 to 20 iterations. Here the unit of lock-step is one initial-value
problem instead: every lane holds the state of one plan (guess round, Broyden's first
evaluation, or root-finder iteration), and one compiled call advances every lane by
exactly one simulation, then the host hands finished lanes new goals. The arithmetic is
`plan`'s own, piece by piece (`closed_form`, `rescale`, the solver's `given_start`, its
`step` as `propose` / `trial` / `absorb`, `optx.root_find`'s loop as the solver's `running`,
`outcome`), so a lane lands where `plan` lands from the same start. Lanes drive any
`AbstractShootingSolver` through its declared interface only.

Phases of a lane: 0 .. ROUNDS - 1 the guess rounds; START Broyden's first evaluation (the
"given" initial Jacobian: model or warm); ITERATE root-finder steps; DONE (or empty).

A cycle is of one kind: it evaluates either the residual only or the residual and its
Jacobian. For Broyden both are the same; Newton's lanes say which they want next
(`wants_value`), and a cycle holds the lanes that want the other kind, unchanged, for the
host (`_lane_host.py`) to move to a pool whose cycle serves them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._frames import to_start_frame, velocity_to_world
from .._plan._config import PlanConfig
from .._plan._guess import ROUNDS, closed_form, model_jacobian, rescale
from .._plan._planner import FORMULATIONS, outcome
from .._solver._base import ShootingState

TRACES = {"lanes": 0}  # traces of `cycle_lanes` (one per compilation), read by the tests

START, ITERATE, DONE = ROUNDS, ROUNDS + 1, ROUNDS + 2


class Lane(eqx.Module):
    row: Int[Array, ""]  # input row, -1 for an empty lane
    phase: Int[Array, ""]
    goal: Float[Array, 3]  # world frame
    start: Float[Array, 3]
    goal_local: Float[Array, 3]
    guess: Float[Array, 3]  # the guess velocity (start frame) during the rounds
    jac0: Float[Array, "3 3"]  # Broyden's initial Jacobian (pose units), model or warm
    tried: Float[Array, "r 3"]
    reached: Float[Array, "r 3"]
    guess_steps: Int[Array, " r"]
    guess_solves: Int[Array, ""]
    y: Float[Array, 3]
    state: ShootingState
    num_steps: Int[Array, ""]
    running: Bool[Array, ""]  # optimistix's loop condition: not terminated, result successful


def serves(method) -> bool:
    """Whether lanes can run `method`: a start that is one plain evaluation."""
    return bool(method.evaluates_start_in_first_step or method.starts_from_given_jacobian)


def two_kinds(method) -> bool:
    """Whether `method`'s evaluations come in two costs: value only (guess rounds, Newton's
    value trials) and value with a Jacobian (1 + n problems). Such lanes move between a
    Jacobian pool and a value pool, so that a value evaluation costs one problem."""
    return bool(method.evaluation_gives_jacobian)


def wants_value(method, lane: Lane, step=None) -> Bool[Array, ""]:
    """Whether the lane's next evaluation is value only (always False for one-kind methods);
    `step`: the solver's proposed step from the lane, if already computed."""
    if not two_kinds(method):
        return jnp.asarray(False)
    if step is None:
        _, step, _ = method.propose(lane.y, lane.state)
    return (lane.phase < START) | ((lane.phase == ITERATE) & method.value_trial(lane.state, step))


def _residual(config: PlanConfig):
    """The shooting residual that `config` plans with."""
    return FORMULATIONS[config.formulation](config.settings)


def fresh(body, goal, start, warm_v, warm_jac, use_warm, row, config: PlanConfig) -> Lane:
    """A lane for one goal: at its first guess round, or warm at its first evaluation."""
    method, tol, max_iterations = config.method, config.tol, config.max_iterations
    residual = _residual(config)
    goal_local = to_start_frame(goal, start)
    v0, _ = closed_form(body, goal_local)
    guess = jnp.where(use_warm, warm_v, v0)
    args = (body, goal_local, tol)
    f_struct, aux_struct = jax.eval_shape(lambda s: residual(s, args), guess)
    state = method.unevaluated_state(guess, f_struct, aux_struct, max_iterations + 1)
    first = START if method.starts_from_given_jacobian else ITERATE
    r = jnp.zeros((ROUNDS, 3))
    return Lane(
        row=jnp.asarray(row, jnp.int32),
        phase=jnp.where(row < 0, DONE, jnp.where(use_warm | (ROUNDS == 0), first, 0)).astype(jnp.int32),
        goal=goal,
        start=start,
        goal_local=goal_local,
        guess=guess,
        jac0=jnp.where(use_warm, warm_jac, 0.0),
        tried=r,
        reached=r,
        guess_steps=jnp.zeros((ROUNDS,), jnp.int32),
        guess_solves=jnp.asarray(0, jnp.int32),
        y=guess,
        state=state,
        num_steps=jnp.asarray(0, jnp.int32),
        running=jnp.asarray(True),
    )


def advance(body, lane: Lane, config, value_only: bool = False) -> tuple[Lane, Int[Array, ""]]:
    """One simulation for one lane, then its phase's update; returns (lane, ODE steps).
    A value-only cycle (`value_only`) advances the lanes that want a value evaluation and
    holds the rest; a Jacobian cycle the other way round (see `two_kinds`)."""
    method, tol, max_iterations = config.method, config.tol, config.max_iterations
    residual = _residual(config)
    scale = tol.pose_scale()
    args = (body, lane.goal_local, tol)
    phase = lane.phase
    in_rounds, starting, iterating = phase < START, phase == START, phase == ITERATE
    s_new, step, singular = method.propose(lane.y, lane.state)
    hold = wants_value(method, lane, step) != value_only
    point = jnp.where(in_rounds, lane.guess, jnp.where(starting, lane.y, s_new))
    idle = (phase == DONE) | hold
    point = jnp.where(idle, 0.0, point)  # an idle lane: at rest, no steps
    # this cycle's kind of evaluation, at the point of the lane's phase: a trial of the
    # solver's `step` when iterating (its Jacobian update is used only then)
    trial = method.trial(residual, point, args, lane.state, step, by_value=value_only)
    f, aux = trial.f, trial.aux
    steps = jnp.where(idle, 0, aux.steps)

    # guess round: initial_guess's rescaling; the last round hands over to the solver
    k = jnp.clip(phase, 0, max(ROUNDS - 1, 0))
    guess, _ = rescale(lane.goal_local, lane.guess, aux.pose, aux.stop_time)
    tried = lane.tried.at[k].set(point) if ROUNDS else lane.tried
    reached = lane.reached.at[k].set(aux.pose) if ROUNDS else lane.reached
    last_round = phase == ROUNDS - 1
    guess = jnp.where(last_round & ~jnp.all(jnp.isfinite(guess)), 0.0, guess)
    after_rounds = jnp.where(last_round, START if method.starts_from_given_jacobian else ITERATE, phase + 1)
    model = model_jacobian(body, guess)

    # Broyden's first evaluation, at lane.y: `init` with options {"jacobian", "secant"}
    if method.starts_from_given_jacobian:
        options = {"jacobian": lane.jac0 / scale[:, None]}
        warm = lane.guess_solves == 0  # a warm lane has no secant pairs
        options["secant"] = (
            jnp.where(warm, point, lane.tried),
            jnp.where(
                warm, f, (jnp.where(jnp.isfinite(lane.reached), lane.reached, 0.0) - lane.goal_local) / scale
            ),
        )
        started = method.given_start(point, f, aux, options, max_iterations + 1)
    else:
        started = lane.state

    # an iteration: the solver's `step`, propose / trial / absorb
    y_it, state_it = method.absorb(lane.y, lane.state, s_new, singular, trial)

    def pick(a, b, c):
        return jnp.where(in_rounds, a, jnp.where(starting, b, jnp.where(iterating, c, a)))

    state = jax.tree_util.tree_map(lambda b, c, a: pick(a, b, c), started, state_it, lane.state)
    y = pick(jnp.where(last_round, guess, lane.y), point, y_it)
    num_steps = lane.num_steps + iterating.astype(jnp.int32)
    # optimistix's loop condition, on the iterate before the step (the start after `init`)
    before = jnp.where(iterating, lane.y, y)
    running = method.running(residual, before, args, state, num_steps, method.max_steps_for(max_iterations))
    solver_phase = starting | iterating
    new_phase = jnp.where(
        in_rounds, after_rounds, jnp.where(solver_phase & ~running, DONE, jnp.where(starting, ITERATE, phase))
    )
    moved = Lane(
        row=lane.row,
        phase=new_phase.astype(jnp.int32),
        goal=lane.goal,
        start=lane.start,
        goal_local=lane.goal_local,
        guess=jnp.where(in_rounds, guess, lane.guess),
        jac0=jnp.where(last_round, model, lane.jac0),
        tried=jnp.where(in_rounds, tried, lane.tried),
        reached=jnp.where(in_rounds, reached, lane.reached),
        guess_steps=jnp.where(
            in_rounds, lane.guess_steps.at[k].set(aux.steps.astype(jnp.int32)), lane.guess_steps
        ),
        guess_solves=lane.guess_solves + in_rounds.astype(jnp.int32),
        y=jnp.where(in_rounds & ~last_round, lane.y, y),
        state=state,
        num_steps=num_steps,
        running=jnp.where(solver_phase, running, lane.running),
    )
    lane = jax.tree_util.tree_map(lambda a, b: jnp.where(hold, a, b), lane, moved)
    return lane, steps.astype(jnp.int32)


def finish(lane: Lane, config: PlanConfig):
    """The `Plan` of a finished lane (meaningless for lanes not DONE)."""
    method, tol = config.method, config.tol
    velocity = velocity_to_world(lane.y, lane.start)
    steps = jnp.where(lane.guess_solves > 0, lane.guess_steps, -1)
    return outcome(method, tol, lane.goal, lane.start, lane.y, velocity, lane.state, lane.guess_solves, steps)


def cycle_lanes(body, lanes, new, refill, config: PlanConfig, value_only: bool = False):
    """Refill the lanes marked `refill` with `new` goals, advance every lane by one
    simulation (value-only ones if `value_only`), and report every lane's Plan. Returns
    (plans, lanes, ODE steps (L,), wants value (L,)). Compiled by `_lane_calls.LaneCalls`
    (once per body shape, configuration and kind of cycle)."""
    TRACES["lanes"] += 1
    made = make_lanes(body, new, config)
    lanes = jax.tree_util.tree_map(
        lambda a, b: jnp.where(jnp.reshape(refill, (-1,) + (1,) * (a.ndim - 1)), a, b), made, lanes
    )

    def one(lanes, _):
        return jax.vmap(lambda ln: advance(body, ln, config, value_only))(lanes)

    # A scan of one step, not a plain call: XLA then compiles the simulation as a loop body,
    # as it did when a cycle could run several, and the numbers stay bit for bit the same
    # (inlined, Broyden's Jacobians move in their last bits, ~1e-15 relative).
    lanes, steps = jax.lax.scan(one, lanes, None, 1)
    steps = steps[0]
    plans = jax.vmap(lambda ln: finish(ln, config))(lanes)
    return plans, lanes, steps, jax.vmap(lambda ln: wants_value(config.method, ln))(lanes)


def make_lanes(body, new, config: PlanConfig):
    """Fresh lanes for the refill inputs `new` = (goal, start, warm v, warm J, use warm, row)."""
    return jax.vmap(lambda g, s, v, j, u, r: fresh(body, g, s, v, j, u, r, config))(*new)
