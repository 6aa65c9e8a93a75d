"""Sliding dynamics (paper eqs. 8-9) and the stop event, against closed forms and known physics.

Every simulation runs through a few module-level jitted, vmapped functions, each called on
a whole batch of velocities, so that each test compiles once.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import L_SHAPE, MU, RECTANGLE, RHO, G
from helpers import central_difference

import slidejax as sj

STOP = sj.SolverSettings().stop_speed  # 1e-4 m/s


@eqx.filter_jit
def run_batch(body, velocities, settings=sj.SolverSettings()):
    return jax.vmap(lambda v: sj.simulate(body, v, settings=settings))(velocities)


@eqx.filter_jit
def run_batch_from(body, velocities, starts):
    return jax.vmap(lambda v, s: sj.simulate(body, v, s))(velocities, starts)


@eqx.filter_jit
def run_batch_ts(body, velocities, ts):
    return jax.vmap(lambda v: sj.simulate(body, v, ts=ts))(velocities)


def unit(a):
    a = np.asarray(a, dtype=float)
    return a / np.linalg.norm(a)


# ------------------------------------------------------------------ shared triangle batch
TRANSLATIONS = np.array([[1.0, 0.0, 0.0], [-0.6, 2.2, 0.0], [3.0, -4.0, 0.0], [0.05, 0.02, 0.0]])
N_RANDOM = 1000


def random_velocities(n, seed=1):
    """Speeds uniform in 0.1-5 m/s, random direction, spin uniform in -30..30 rad/s."""
    rng = np.random.default_rng(seed)
    speed, direction = rng.uniform(0.1, 5.0, n), rng.uniform(0.0, 2 * np.pi, n)
    return np.stack([speed * np.cos(direction), speed * np.sin(direction), rng.uniform(-30, 30, n)], 1)


START_IDX = np.array([0, 5, 17, 400, 999])  # a translation and random launches, moved


def moved_starts():
    """Random start poses, and the launch velocities of START_IDX rotated by their angle."""
    rng = np.random.default_rng(3)
    n = len(START_IDX)
    return np.stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-4, 4, n)], 1)


@pytest.fixture(scope="module")
def triangle_runs(triangle):
    """One compiled, vmapped call: the pure translations, 1000 random velocities (all from the
    origin), then the START_IDX launches from moved start poses."""
    vs = np.concatenate([TRANSLATIONS, random_velocities(N_RANDOM)])
    starts = moved_starts()
    c, s = np.cos(starts[:, 2]), np.sin(starts[:, 2])
    v = vs[START_IDX]
    vrot = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], 1)
    all_v = np.concatenate([vs, vrot])
    all_starts = np.concatenate([np.zeros_like(vs), starts])
    tr = jax.tree_util.tree_map(
        np.asarray, run_batch_from(triangle, jnp.asarray(all_v), jnp.asarray(all_starts))
    )
    n = len(vs)
    return vs, jax.tree_util.tree_map(lambda a: a[:n], tr), jax.tree_util.tree_map(lambda a: a[n:], tr)


def check_translation(v0, tr, body):
    """Constant deceleration mu g along -v until the speed is STOP: closed-form stop and pose."""
    speed = np.linalg.norm(v0[:2])
    a = float(body.mu * body.g)
    np.testing.assert_allclose(tr.stop_time, (speed - STOP) / a, rtol=1e-8)
    dist = (speed**2 - STOP**2) / (2 * a)
    np.testing.assert_allclose(tr.final_pose[:2], dist * unit(v0[:2]), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(tr.final_velocity[:2], STOP * unit(v0[:2]), rtol=1e-6, atol=1e-15)
    assert abs(tr.final_pose[2]) < 1e-9 and abs(tr.final_velocity[2]) < 1e-9
    # and, with the stop threshold -> 0, the textbook v^2/(2 mu g) and v/(mu g):
    np.testing.assert_allclose(
        np.linalg.norm(tr.final_pose[:2]), speed**2 / (2 * a), rtol=max(1e-6, 1.01 * STOP**2 / speed**2)
    )
    np.testing.assert_allclose(tr.stop_time, speed / a, rtol=max(1e-6, 1.01 * STOP / speed))


def test_translation_triangle(triangle_runs, triangle):
    """Pure translation of the triangle: distance v^2/(2 mu g), stop time v/(mu g), no rotation
    (the torque about the COM vanishes for w = 0 whatever the shape); each batch element stops
    at its own time with status STOPPED."""
    vs, tr, _ = triangle_runs
    for i in range(len(TRANSLATIONS)):
        check_translation(vs[i], jax.tree_util.tree_map(lambda a: a[i], tr), triangle)
    assert np.all(tr.status[: len(TRANSLATIONS)] == sj.SimulationStatus.STOPPED)
    assert len(np.unique(tr.stop_time[: len(TRANSLATIONS)])) == len(TRANSLATIONS)


TS = np.linspace(0.0, 1.2, 25)


L_VELOCITIES = np.array([[1.5, 0.5, 0.0], [-0.2, -3.0, 0.0], [2.0, 1.0, 12.0], [0.5, -1.0, -25.0]])


@pytest.fixture(scope="module")
def l_shape():
    return sj.Body.polygon(L_SHAPE, RHO, MU, G)


def test_translation_non_convex(l_shape):
    """Pure translation of the non-convex L: the same closed forms, no rotation."""
    tr = jax.tree_util.tree_map(np.asarray, run_batch(l_shape, jnp.asarray(L_VELOCITIES[:2])))
    assert np.all(tr.status == sj.SimulationStatus.STOPPED)
    for i in (0, 1):
        check_translation(L_VELOCITIES[i], jax.tree_util.tree_map(lambda a: a[i], tr), l_shape)


@pytest.fixture(scope="module")
def l_shape_runs(l_shape):
    """The L launched with `ts` recorded past the stop (0 to 1.2 s; the runs stop by 0.7 s)."""
    tr = run_batch_ts(l_shape, jnp.asarray(L_VELOCITIES), jnp.asarray(TS))
    return l_shape, L_VELOCITIES, jax.tree_util.tree_map(np.asarray, tr)


def test_ts_states_follow_motion_and_hold_after_stop(l_shape_runs):
    """Recorded states: x(t) = v t - mu g t^2/2 along v for a translation, and every state
    after the stop time equals the final state (the body is at rest)."""
    body, vs, tr = l_shape_runs
    a = MU * G
    # the same runs without `ts` give the final state and stop time
    plain = jax.tree_util.tree_map(np.asarray, run_batch(body, jnp.asarray(vs[:2])))
    np.testing.assert_allclose(tr.stop_time[:2], plain.stop_time, rtol=1e-9)
    np.testing.assert_allclose(tr.final_pose[:2], plain.final_pose, rtol=1e-9, atol=1e-12)
    assert np.all(tr.status == sj.SimulationStatus.STOPPED)
    for i in range(len(vs)):
        ts, states, t_stop = tr.ts[i], tr.states[i], tr.stop_time[i]
        np.testing.assert_allclose(states[0], np.concatenate([[0, 0, 0], vs[i]]), atol=1e-15)
        after = ts > t_stop
        assert after.sum() >= 3, "choose TS past the stop"
        final = np.concatenate([tr.final_pose[i], tr.final_velocity[i]])
        np.testing.assert_array_equal(states[after], np.broadcast_to(final, states[after].shape))
        assert np.all(np.isfinite(states))
        if vs[i, 2] == 0.0:
            speed, u = np.linalg.norm(vs[i, :2]), unit(vs[i, :2])
            before = ts <= t_stop
            t = ts[before]
            np.testing.assert_allclose(states[before, :2], np.outer(speed * t - a * t**2 / 2, u), atol=1e-9)
            np.testing.assert_allclose(states[before, 3:5], np.outer(speed - a * t, u), atol=1e-9)
        else:  # the speed never grows: friction only dissipates
            l2 = float(body.inertia / body.mass)
            s = np.sqrt(states[:, 3] ** 2 + states[:, 4] ** 2 + l2 * states[:, 5] ** 2)
            assert np.all(np.diff(s) <= 1e-12)


# ---------------------------------------------------------------------------- pure spin
def _abs_r_rectangle(a, b):
    """Integral of |r| over [-a, a] x [-b, b] (closed form, see test_friction)."""
    d = np.hypot(a, b)
    return 4 * (2 * a * b * d + a**3 * np.log((b + d) / a) + b**3 * np.log((a + d) / b)) / 6


@pytest.mark.parametrize(
    "friction, rtol", [(sj.EdgeIntegrals(), 1e-8), (sj.GaussQuadrature(), 3e-3)], ids=["edges", "gauss"]
)
def test_pure_spin_rectangle(friction, rtol):
    """Spin about the COM of the rectangle: constant deceleration alpha = mu g rho int|r| dA / I,
    stop when L|w| = STOP: time (w0 - w_s)/alpha, angle (w0^2 - w_s^2)/(2 alpha), no drift.
    EdgeIntegrals is exact; the 144-node Gauss cloud is within its torque error (~1e-3)."""
    body = sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=friction)
    inertia = RHO * 0.02 * (0.2**2 + 0.1**2) / 12
    alpha = MU * G * RHO * _abs_r_rectangle(0.1, 0.05) / inertia
    w_stop = STOP / np.sqrt(inertia / (RHO * 0.02))
    w0 = np.array([2.0, -7.0, 30.0])
    tr = jax.tree_util.tree_map(np.asarray, run_batch(body, jnp.asarray([[0, 0, w] for w in w0])))
    assert np.all(tr.status == sj.SimulationStatus.STOPPED)
    np.testing.assert_allclose(tr.stop_time, (np.abs(w0) - w_stop) / alpha, rtol=rtol)
    np.testing.assert_allclose(
        tr.final_pose[:, 2], np.sign(w0) * (w0**2 - w_stop**2) / (2 * alpha), rtol=rtol
    )
    drift = 1e-12 if isinstance(friction, sj.EdgeIntegrals) else 1e-3
    assert np.max(np.abs(tr.final_pose[:, :2])) < drift


def test_translation_and_rotation_stop_together(triangle_runs, triangle):
    """At the stop event both the COM speed and the spin are small (|v| < STOP, L|w| < STOP);
    and neither died first: over 1000 random launches of the triangle the final ratio
    |v|/(L|w|) stays between 0.05 and 100 (observed 0.14-28), never ~0 or ~inf."""
    vs, tr, _ = triangle_runs
    rnd = slice(len(TRANSLATIONS), None)
    v, w = tr.final_velocity[rnd, :2], tr.final_velocity[rnd, 2]
    l = float(jnp.sqrt(triangle.inertia / triangle.mass))
    speed = np.linalg.norm(v, axis=1)
    assert np.all(speed <= STOP * (1 + 1e-6)) and np.all(l * np.abs(w) <= STOP * (1 + 1e-6))
    np.testing.assert_allclose(np.hypot(speed, l * w), STOP, rtol=1e-6)
    q = speed / (l * np.abs(w))
    assert np.all((q > 0.05) & (q < 100)), (q.min(), q.max())


def test_no_grinding_random_launches(triangle_runs):
    """1000 random launches of the triangle (default smoothed GaussQuadrature), one vmapped call:
    all stop, with a modest number of solver steps (observed max 190, mean 98)."""
    vs, tr, _ = triangle_runs
    rnd = slice(len(TRANSLATIONS), None)
    steps = tr.steps[rnd]
    print(f"steps over {N_RANDOM} random launches: max {steps.max()}, mean {steps.mean():.1f}")
    assert np.all(tr.status[rnd] == sj.SimulationStatus.STOPPED)
    assert steps.max() < 300
    assert steps.mean() < 150
    assert np.all(np.isfinite(tr.final_pose[rnd]))


def test_max_steps_status(triangle):
    """With max_steps=5 the solver cannot reach the stop: status MAX_STEPS and its message."""
    tr = run_batch(triangle, jnp.asarray(random_velocities(3)), sj.SolverSettings(max_steps=5))
    assert np.all(np.asarray(tr.status) == sj.SimulationStatus.MAX_STEPS)
    assert all("max_steps" in m for m in tr.message)


def test_start_pose_invariance(triangle_runs):
    """Starting at (x0, y0, th0) with the velocity rotated by th0 gives the run from the origin,
    rigidly moved: same stop time, final pose R(th0) p + (x0, y0), angle th0 + theta."""
    _, ref, tr = triangle_runs
    starts = moved_starts()
    c, s = np.cos(starts[:, 2]), np.sin(starts[:, 2])
    p = ref.final_pose[START_IDX]
    moved = np.stack(
        [
            starts[:, 0] + c * p[:, 0] - s * p[:, 1],
            starts[:, 1] + s * p[:, 0] + c * p[:, 1],
            starts[:, 2] + p[:, 2],
        ],
        1,
    )
    assert np.all(tr.status == sj.SimulationStatus.STOPPED)
    # the world-frame runs take different steps; solver rtol 1e-9 on |theta| up to ~20 rad
    # allows ~2e-8 (observed 1.5e-8)
    np.testing.assert_allclose(tr.final_pose, moved, rtol=0, atol=2e-7)
    np.testing.assert_allclose(tr.stop_time, ref.stop_time[START_IDX], rtol=1e-8)


# --------------------------------------------------------------------------- gradients
def _outputs(body, x, adjoint):
    """(X, Y, theta, t_stop) after a slide with velocity x[:3] and friction coefficient x[3]."""
    tr = sj.simulate(body.replace(mu=x[3]), x[:3], adjoint=adjoint)
    return jnp.concatenate([tr.final_pose, tr.stop_time[None]])


@eqx.filter_jit
def outputs_batch(body, xs):
    return jax.vmap(lambda x: _outputs(body, x, diffrax.RecursiveCheckpointAdjoint()))(xs)


@eqx.filter_jit
def jac_forward(body, x):
    return jax.jacfwd(lambda x: _outputs(body, x, diffrax.ForwardMode()))(x)


@eqx.filter_jit
def jac_reverse(body, x):
    return jax.jacrev(lambda x: _outputs(body, x, diffrax.RecursiveCheckpointAdjoint()))(x)


GRAD_POINTS = [
    np.array([1.0, 0.5, 3.0, 0.5]),
    np.array([2.0, -1.0, -15.0, 0.4]),
    np.array([1.0, 0.5, 0.0, 0.5]),
]


@pytest.fixture(scope="module")
def smoothed_triangle():
    """The paper's smoothed cloud (GaussQuadrature): exact area friction has a Jacobian
    that is only continuous where the instantaneous centre crosses the boundary, and AD
    through the discrete solve at rtol 1e-9 is then off by ~4e-5 (diffrax's step control
    watches the state, not its tangents; see the centred rule's notes)."""
    from conftest import TRIANGLE

    return sj.Body.polygon(TRIANGLE, RHO, MU, G, friction=sj.GaussQuadrature())


@pytest.fixture(scope="module")
def triangle_jacobians(smoothed_triangle):
    """(x, jacfwd, jacrev, central differences) at each of GRAD_POINTS."""
    triangle = smoothed_triangle
    out = []
    for x in GRAD_POINTS:
        xj = jnp.asarray(x)
        fd = central_difference(
            lambda p: outputs_batch(triangle, jnp.asarray(p)),
            x,
            1e-4 * np.maximum(np.abs(x), 1.0),
            batched=True,
        )
        out.append((x, np.asarray(jac_forward(triangle, xj)), np.asarray(jac_reverse(triangle, xj)), fd))
    return out


@pytest.mark.parametrize("mode", ["jacfwd", "jacrev"])
def test_gradients_match_finite_differences(triangle_jacobians, mode):
    """d(final pose, stop time)/d(velocity, mu) by jax.jacfwd (ForwardMode adjoint) and jax.jacrev
    (RecursiveCheckpointAdjoint) equal central differences (relative step 1e-4; observed
    agreement 2e-7 of the largest entry), the stop time's own dependence included."""
    for x, jf, jr, fd in triangle_jacobians:
        jac = jf if mode == "jacfwd" else jr
        assert np.all(np.isfinite(jac))
        scale = np.abs(fd).max(axis=1, keepdims=True)  # per output row
        err = np.abs(jac - fd) - (1e-5 * np.abs(fd) + 1e-5 * scale)
        assert np.all(err <= 0), (x, jac, fd)


def test_gradients_pure_translation_closed_form(triangle_jacobians):
    """For w0 = 0: X = v_x (V^2 - s^2)/(2 mu g V), t = (V - s)/(mu g), s the stop speed, so
    dX/dv, dt/dv and d/dmu = -(.)/mu are known in closed form; both AD modes give them."""
    x, jf, jr, _ = triangle_jacobians[2]
    vx, vy, _, mu = x
    v = np.array([vx, vy])
    speed = np.linalg.norm(v)
    a = mu * G
    pos = v * (speed**2 - STOP**2) / (2 * a * speed)
    dpos = (np.eye(2) * (speed - STOP**2 / speed) + np.outer(v, v) / speed**2 * (speed + STOP**2 / speed)) / (
        2 * a
    )
    t = (speed - STOP) / a
    for jac in (jf, jr):
        np.testing.assert_allclose(jac[:2, :2], dpos, rtol=1e-7)
        np.testing.assert_allclose(jac[:2, 3], -pos / mu, rtol=1e-7)
        np.testing.assert_allclose(jac[3, :2], v / (speed * a), rtol=1e-7)
        np.testing.assert_allclose(jac[3, 3], -t / mu, rtol=1e-7)
        np.testing.assert_allclose(jac[2, [0, 1, 3]], 0.0, atol=1e-12)  # no rotation is started


@pytest.mark.parametrize("v", [(0.0, 0.0, 0.0), (0.5 * STOP, 0.0, 0.0), (0.0, 0.3 * STOP, 0.2 * STOP)])
def test_start_at_or_below_the_stop_speed_stops_at_t0(triangle, v):
    """The event looks for the speed falling through the threshold; from below it never
    would (NOT_STOPPED before the fix): a start at rest is a stop at t = 0 where it is."""
    start = (0.4, -0.2, 0.7)
    traj = sj.simulate(triangle, v, start)
    assert int(traj.status) == sj.SimulationStatus.STOPPED
    assert float(traj.stop_time) == 0.0 and int(traj.steps) == 0
    np.testing.assert_array_equal(np.asarray(traj.final_pose), start)


def test_zero_velocity_has_finite_derivatives(smoothed_triangle):
    """At rest the pose does not move to first order: both modes give 0, not NaN, for the
    velocity and mu alike, and the stop time (t = 0 for any start below the stop speed) has
    zero derivatives too. Through the module's compiled Jacobians (jacfwd with ForwardMode,
    jacrev with RecursiveCheckpointAdjoint); the default rule's, in both modes, in
    test_centred_gradients.py::test_simulate_jacobians_from_special_centres."""
    x = jnp.array([0.0, 0.0, 0.0, MU])
    for jac in (jac_forward(smoothed_triangle, x), jac_reverse(smoothed_triangle, x)):
        np.testing.assert_array_equal(np.asarray(jac), 0.0)
