"""Sliding dynamics, eqs. (8)-(9), and forward simulation to the stop event.

The state is (X, Y, theta, Xd, Yd, w), world frame. The body stops when the speed
sqrt(Xd^2 + Yd^2 + (w L)^2), L = sqrt(I/m), falls below `stop_speed`; a diffrax `Event`
with a root finder locates that instant on the dense output. The distance still to go at
that moment is about stop_speed^2 / (2 mu g) (5e-10 m for the default 1e-4 m/s).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Float, Int

from .._frames import unrotate
from .._friction import friction
from .._friction._load_transfer import lift_bound, lift_margin, tilt
from .._status import SimulationStatus
from ._stop_step import StopApproach

STOP_SPEED = 1e-4
# `lift_bound` above which the lift event skips the tilt: the bound is exact to the
# friction's rounding (1e-12), so any positive floor would do; 0.01 leaves room.
LIFT_BOUND_FLOOR = 0.01


def accelerations(body, state: Float[Array, 6]) -> Float[Array, 3]:
    """(Xdd, Ydd, wd) = (F_X / m, F_Y / m, T / I), eq. (8)."""
    f = friction(body, state[3:], state[2])
    return f / jnp.stack([body.mass, body.mass, body.inertia])


def _vector_field(t, y, args):
    """Eq. (9); `scale` = T_f turns it into eq. (13) when time is rescaled, t = tau T_f."""
    body, scale, _ = args
    return scale * jnp.concatenate([y[3:], accelerations(body, y)])


def _stop_condition(t, y, args, **kwargs):
    """Positive while moving; its root is the stop. Module-level, so that diffrax's jit
    cache sees the same function on every call."""
    body, _, stop_speed = args
    return speed(body, y) - stop_speed


def _lift_condition(t, y, args, **kwargs):
    """Positive while the tilted pressure is positive everywhere; its root is an edge lifting
    (load transfer only): the model ends there, it does not extrapolate."""
    return lift_margin_at(args[0], y)


def lift_margin_at(body, state) -> Float[Array, ""]:
    """The least pressure factor 1 + k . r over the support at `state` (`_load_transfer`);
    or, when `lift_bound` shows that no motion lifts an edge, that bound (positive, so the
    event never fires) without evaluating the friction: the tilt would cost the event a
    full friction pass at every step."""
    bound = lift_bound(body)

    def exact():
        k, _, _ = tilt(body, unrotate(state[3:5], state[2]), state[5])
        return lift_margin(body, k)

    # The bound depends on the body alone: under `plan_batch`'s vmap over goals the branch
    # stays a branch (a body batched too evaluates both, as before).
    return jax.lax.cond(bound > LIFT_BOUND_FLOOR, lambda: bound, exact)


def _speed_of(y, args):
    """The speed for `StopApproach`; module-level for diffrax's jit cache, as `_stop_condition`."""
    return speed(args[0], y)


def _time_scale_of(args):
    """Real seconds per unit of solver time (T_f when eq. (13) rescales time)."""
    return args[1]


# A landing-error estimate summed from local error estimates misses some of the global
# error (up to ~4x on spin-heavy slides, where the friction's derivatives change fast):
# `Trajectory.error` is the sum times this margin.
ERROR_MARGIN = 5.0


def speed(body, state) -> Float[Array, ""]:
    """sqrt(Xd^2 + Yd^2 + (w L)^2): the spin counted as the speed of the radius of gyration."""
    l2 = body.inertia / body.mass
    s2 = state[3] ** 2 + state[4] ** 2 + l2 * state[5] ** 2
    # 0 with finite derivatives at rest (a start at zero velocity), not inf; NaN stays NaN.
    pos = s2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), s2)


def time_bound(body, velocity) -> Float[Array, ""]:
    """An upper bound on the stopping time.

    Power balance: d/dt (m S^2 / 2) = -mu g int rho |v_i| dA, and that integral is at
    least m (L / r_max) S / sqrt(2), so S falls at least at mu g L / (sqrt(2) r_max).
    """
    l = body.radius_of_gyration
    # sqrt kept off 0: at zero velocity its derivative would be inf, and 0 * inf = NaN.
    s2 = velocity[0] ** 2 + velocity[1] ** 2 + (l * velocity[2]) ** 2
    s0 = jnp.sqrt(jnp.maximum(s2, 1e-300))
    return 1.5 * jnp.sqrt(2.0) * body.radius / l * s0 / (body.mu * body.g) + 1e-3


class Trajectory(eqx.Module):
    """Result of `simulate`.

    **Fields:** `final_pose` (X, Y, theta) at the stop, `final_velocity`, `stop_time`,
    `status` (a `SimulationStatus` code; `.message` reads it), `steps` (accepted solver
    steps), `error`, an estimate of the integration error of `final_pose` (m, m, rad: the
    landing errors of the steps, summed, times `ERROR_MARGIN`; inf without the default
    `stop_approach` controller), and when `ts` were requested, `ts` and `states`
    (len(ts), 6), the states after the stop held at the final one.
    """

    final_pose: Float[Array, 3]
    final_velocity: Float[Array, 3]
    stop_time: Float[Array, ""]
    status: Int[Array, ""]
    steps: Int[Array, ""]
    ts: Float[Array, " k"] | None = None
    states: Float[Array, "k 6"] | None = None
    error: Float[Array, 3] | None = None

    @property
    def stopped(self):
        return self.status == SimulationStatus.STOPPED

    @property
    def message(self):
        return SimulationStatus.describe(self.status)


class SolverSettings(eqx.Module):
    """How the ODE is integrated: the diffrax solver, tolerances, step cap, stop speed.

    - `stop_approach`: the share of the predicted time to the stop that one step may take,
      with the error controller's proposals scaled to the shrinking time left
      (`_stop_step.StopApproach`: half the steps of plain control at the same accuracy);
      None: diffrax's plain `PIDController`.
    - `landing_errors`: weight velocity errors by the share of the initial speed left, so
      that the tolerance is spent on the final pose (a further ~25 % fewer steps). The
      velocities near the stop are then only good to ~1e-4: for planning, which needs the
      landing, not for `simulate` users who read the final velocities (`plan_batch` sets it).
    - `landing_control`: choose the steps on their estimated landing error, each step
      moving the final pose by about `atol` (m, rad); the planners' certifying
      re-simulation uses it (`_certify.CERTIFY`). Needs `stop_approach`.
    """

    solver: diffrax.AbstractSolver = diffrax.Tsit5()
    rtol: float = 1e-9
    atol: float = 1e-9
    max_steps: int = 2048
    stop_speed: float = STOP_SPEED
    stop_approach: float | None = 0.8
    landing_errors: bool = eqx.field(default=False, static=True)
    landing_control: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        if self.landing_control and self.stop_approach is None:
            raise ValueError("landing_control needs the stop_approach controller (stop_approach=0.8)")

    def controller(self) -> diffrax.AbstractAdaptiveStepSizeController:
        pid = diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        if self.stop_approach is None:
            return pid
        # pyright counts diffrax's AbstractVars rtol/atol/norm as init fields; equinox does not
        return StopApproach(  # pyright: ignore[reportCallIssue]
            pid,
            _speed_of,
            self.stop_approach,
            weighted=self.landing_errors,
            time_scale=_time_scale_of,
            landing_control=self.landing_control,
        )


def integrate(
    body,
    state0: Float[Array, 6],
    t1,
    *,
    time_scale: float | Array = 1.0,
    settings: SolverSettings = SolverSettings(),
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
    ts=None,
) -> diffrax.Solution:
    """Integrate from t = 0 to `t1` (in units of `time_scale`), ending at the stop event (or,
    with load transfer, where an edge lifts)."""
    cond = (_stop_condition, _lift_condition) if body.load_transfer else _stop_condition
    event = diffrax.Event(cond, root_finder=optx.Newton(rtol=1e-10, atol=1e-12))
    estimates = settings.stop_approach is not None  # `StopApproach` carries the landing error
    saveat = diffrax.SaveAt(t1=True, ts=ts, controller_state=estimates)
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        settings.solver,
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=state0,
        args=(body, time_scale, settings.stop_speed),
        saveat=saveat,
        stepsize_controller=settings.controller(),
        adjoint=adjoint,
        event=event,
        max_steps=settings.max_steps,
        throw=False,
    )


def landing_error(sol: diffrax.Solution) -> Float[Array, 3]:
    """The estimated integration error of the final pose of `integrate`'s solution (see
    `Trajectory.error`); inf when the controller makes no estimate."""
    if sol.controller_state is None:
        return jnp.full(3, jnp.inf)
    return ERROR_MARGIN * sol.controller_state[2]


def status_of(sol: diffrax.Solution, final_state) -> Int[Array, ""]:
    """Map diffrax's result (an event is `event_occurred`, not 0) to a SimulationStatus."""
    res = sol.result
    code = jnp.where(
        res == diffrax.RESULTS.event_occurred,
        SimulationStatus.STOPPED,
        jnp.where(
            res == diffrax.RESULTS.successful,
            SimulationStatus.NOT_STOPPED,
            jnp.where(
                res == diffrax.RESULTS.max_steps_reached,
                SimulationStatus.MAX_STEPS,
                SimulationStatus.NONFINITE,
            ),
        ),
    )
    if isinstance(sol.event_mask, tuple):  # (stopped, lifted): load transfer
        code = jnp.where(sol.event_mask[1], SimulationStatus.LIFTS, code)
    finite = jnp.all(jnp.isfinite(final_state))
    return jnp.where(finite, code, SimulationStatus.NONFINITE).astype(jnp.int32)


def simulate(
    body,
    velocity,
    start=(0.0, 0.0, 0.0),
    *,
    ts=None,
    t_max=None,
    settings: SolverSettings = SolverSettings(),
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
) -> Trajectory:
    """Slide `body` from pose `start` with initial world-frame `velocity` until it stops.

    **Arguments:**
    - `velocity`: (Xd, Yd, w) in m/s and rad/s.
    - `start`: initial pose (X, Y, theta) of the COM and body frame.
    - `ts`: optional times at which to record the state (for plots).
    - `t_max`: end time if the body has not stopped (default: a proven upper bound).
    - `settings`: `SolverSettings` (solver, tolerances, `max_steps`, `stop_speed`).
    - `adjoint`: `diffrax.RecursiveCheckpointAdjoint()` for `jax.grad` (default) or
      `diffrax.ForwardMode()` for `jax.jacfwd`.

    **Returns:** a `Trajectory`. Differentiable in `velocity`, `start` and the body's
    parameters, the stop time's own contribution included.
    """
    # Arrays, not Python floats: under `filter_jit` those would be static and recompile.
    velocity = jnp.asarray(velocity, dtype=float)
    start = jnp.asarray(start, dtype=float)
    tsa = None if ts is None else jnp.asarray(ts, dtype=float)
    t_max = None if t_max is None else jnp.asarray(t_max, dtype=float)
    return _simulate(body, velocity, start, tsa, t_max, settings, adjoint)


@eqx.filter_jit
def _simulate(body, velocity, start, tsa, t_max, settings, adjoint) -> Trajectory:
    state0 = jnp.concatenate([start, velocity])
    t1 = time_bound(body, velocity) if t_max is None else t_max
    if tsa is not None:
        tsa = jnp.minimum(tsa, t1)
    sol = integrate(body, state0, t1, settings=settings, adjoint=adjoint, ts=tsa)
    assert sol.ts is not None and sol.ys is not None  # SaveAt(t1=True)
    # diffrax writes the t1 (stop event) value right after the last saved `ts` entry and
    # leaves the later slots at inf: take the last finite one.
    k = -1 if tsa is None else jnp.sum(jnp.isfinite(sol.ts)) - 1
    # A start at or below the stop speed is a stop at t = 0: the event looks for the speed
    # crossing the threshold, which never happens from below, so it is decided here.
    at_rest = speed(body, state0) <= settings.stop_speed
    final = jnp.where(at_rest, state0, sol.ys[k])
    stop_time = jnp.where(at_rest, 0.0, sol.ts[k])
    status = jnp.where(at_rest, SimulationStatus.STOPPED, status_of(sol, final))
    if body.load_transfer:  # lifting from the start: no sign change for the event to find
        status = jnp.where(lift_margin_at(body, state0) < 0, SimulationStatus.LIFTS, status)
    status = status.astype(jnp.int32)
    states = None
    if tsa is not None:
        # diffrax fills the times after the event with inf: the body is at rest there.
        states = jnp.where((tsa <= stop_time)[:, None], sol.ys[:-1], final[None, :])
    return Trajectory(
        final_pose=final[:3],
        final_velocity=final[3:],
        stop_time=stop_time,
        status=status,
        steps=jnp.where(at_rest, 0, sol.stats["num_accepted_steps"]),
        error=jnp.where(at_rest, 0.0, landing_error(sol)),
        ts=tsa,
        states=states,
    )
