"""Shooting residuals: the event form against `simulate`, the boundary-value form before,
across and past the stop against independent integrations, and the frame helpers.

One compiled function evaluates both boundary-value variants and the Jacobian at a fixed
number of stop times; the references come from `simulate` (plain time, no rescaling).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import slidejax as sj
from slidejax._dynamics._simulate import speed
from slidejax._frames import rotation, to_start_frame, to_world, velocity_to_start_frame, velocity_to_world
from slidejax._solver._residuals import Tolerance

TOL = Tolerance()


@pytest.fixture(scope="module")
def triangle():
    """The paper's model, the smoothed body-fixed cloud (App. B): past the stop the boundary-
    value form integrates a body at rest, which exact unsmoothed friction (the default
    CentredRule, or EdgeIntegrals alike) does not hold cleanly still at 1e-4 m/s."""
    from conftest import TRIANGLE

    return sj.Body.polygon(TRIANGLE, 200.0, 0.5, 9.8, friction=sj.GaussQuadrature())


# A throw of the paper's triangle whose Xd changes sign while it still slides and spins.
V = np.array([0.1, 0.74, 2.6])
GOAL = np.array([0.05, 0.1, 0.5])
K = 4  # stop times per compiled evaluation


@pytest.fixture(scope="module")
def stop(triangle):
    traj = sj.simulate(triangle, V)
    assert int(traj.status) == sj.SimulationStatus.STOPPED
    return float(traj.stop_time), np.asarray(traj.final_pose)


@pytest.fixture(scope="module")
def tpbv(triangle):
    """(speed residual, eq.-18 residual, Jacobian of the speed residual) at K stop times."""
    by_speed, by_xd = sj.BoundaryValueResidual(), sj.BoundaryValueResidual(terminal="x_velocity")

    @jax.jit
    def evaluate(tfs, goal):
        args = (triangle, goal, TOL)
        s = jnp.concatenate([jnp.broadcast_to(jnp.asarray(V), (K, 3)), tfs[:, None]], axis=1)
        rs, shot = jax.vmap(lambda y: by_speed(y, args))(s)
        rx, _ = jax.vmap(lambda y: by_xd(y, args))(s)
        jac = jax.vmap(jax.jacfwd(lambda y: by_speed(y, args)[0]))(s)
        return rs, rx, jac, shot.ok

    return lambda tfs, goal=GOAL: jax.tree.map(
        np.asarray, evaluate(jnp.asarray(tfs, float), jnp.asarray(goal))
    )


@pytest.fixture(scope="module")
def state_at(triangle):
    """The state at time T by integrating to t_max = T, where the body has not yet stopped."""

    def at(t):
        traj = sj.simulate(triangle, V, t_max=t)
        assert int(traj.status) == sj.SimulationStatus.NOT_STOPPED
        return np.r_[traj.final_pose, traj.final_velocity]

    return at


def test_before_the_stop_it_is_the_state_at_T_f(triangle, tpbv, state_at, stop):
    ts = stop[0] * np.array([0.2, 0.5, 0.8, 0.95])
    rs, rx, _, ok = tpbv(ts)
    assert ok.all()
    for k, t in enumerate(ts):
        y = state_at(t)
        np.testing.assert_allclose(rs[k, :3] * TOL.pose_scale() + GOAL, y[:3], atol=1e-8)
        np.testing.assert_allclose(rs[k, 3] * TOL.velocity, speed(triangle, y), rtol=1e-6)
        np.testing.assert_allclose(rx[k, 3] * TOL.velocity, y[3], atol=1e-8)


def test_past_the_stop_the_pose_is_flat_and_the_speed_continues_linearly(tpbv, stop):
    t_s, pose = stop
    ts = t_s * np.array([1.1, 1.5, 2.0, 3.0])
    rs, _, _, ok = tpbv(ts)
    assert ok.all()
    np.testing.assert_allclose(rs[:, :3] * TOL.pose_scale() + GOAL, np.broadcast_to(pose, (K, 3)), atol=1e-9)
    slopes = np.diff(rs[:, 3]) / np.diff(ts)
    # Each T_f is its own discretisation in tau, so the deceleration at the stop event that
    # sets the slope agrees between them to the integration's accuracy (~1e-8), not to ulps.
    np.testing.assert_allclose(slopes, slopes[0], rtol=1e-7)
    assert slopes[0] < 0  # friction decelerates: the continued speed crosses zero ...
    t_zero = ts[0] - rs[0, 3] / slopes[0]
    assert 0 < t_zero - t_s < 1e-3  # ... just after the stop event (stop_speed = 1e-4 m/s)


def test_continuous_and_once_differentiable_across_the_stop(tpbv, stop):
    t_s = stop[0]
    rs, _, jac, _ = tpbv(t_s + np.array([-1e-9, 1e-9, -1e-6, 1e-6]))
    assert abs(rs[0, 3] - rs[1, 3]) < 0.05  # r4 is about 100 here (1e-4 m/s over 1e-6)
    np.testing.assert_allclose(rs[:2, :3], rs[2:, :3], atol=1e-2)
    np.testing.assert_allclose(jac[2, 3, 3], jac[3, 3, 3], rtol=1e-2)


def test_jacobian_past_the_stop_is_regular(tpbv, stop):
    """Pose rows do not depend on T_f there (up to the ~1e-4 m/s the body still has at the
    stop event: 1e-9 m per s of T_f, 1e-3 in scaled units); the speed row keeps its slope."""
    t_s = stop[0]
    ts = t_s * np.array([1.5, 1.5 + 1e-3, 2.0, 3.0])
    rs, _, jac, _ = tpbv(ts)
    np.testing.assert_allclose(jac[:, :3, 3], 0.0, atol=1e-2)
    assert np.all(np.max(np.abs(jac[:, :3, :3]), axis=(1, 2)) > 1e5)  # the velocity columns
    # Autodiff differentiates the discrete solve, whose steps move with T_f: 1e-4 relative.
    np.testing.assert_allclose(jac[0, 3, 3], (rs[1, 3] - rs[0, 3]) / (ts[1] - ts[0]), rtol=1e-3)
    assert np.all(np.linalg.cond(jac) < 1e10)


def test_eq_18_has_a_spurious_root_where_xd_changes_sign_and_the_speed_form_does_not(triangle, tpbv, stop):
    """Eq. (18) asks only Xd(1) = 0. This throw has Xd = 0 at T* before the stop, so
    (V, T*) with goal = pose(T*) solves eq. (18) although the body slides on past it."""
    t_s = stop[0]
    xd = lambda ts: tpbv(ts)[1][:, 3]  # noqa: E731
    a, b = 0.85 * t_s, 0.98 * t_s  # Xd(a) > 0 > Xd(b) for this throw
    fa, fb = xd([a] * K)[0], xd([b] * K)[0]
    assert fa > 0 > fb
    for _ in range(12):  # secant / regula falsi on Xd(T) = 0
        c = b - fb * (b - a) / (fb - fa)
        fc = xd([c] * K)[0]
        a, fa, b, fb = (a, fa, c, fc) if fc < 0 else (c, fc, b, fb)
        if abs(fc) < 0.1:
            break
    rs0, _, _, _ = tpbv([c] * K, goal=np.zeros(3))
    pose = rs0[0, :3] * TOL.pose_scale()
    rs, rx, _, _ = tpbv([c] * K, goal=pose)
    assert np.max(np.abs(rx[0])) <= 1.0  # "converged" for eq. (18) ...
    assert rs[0, 3] > 1e3  # ... while the speed there is still > 1 mm/s
    landed = np.asarray(sj.simulate(triangle, V).final_pose)
    assert np.max(np.abs(landed - pose)) > 1e-3  # and the body does not stop at that pose


def test_event_residual_is_the_scaled_pose_error_and_flags_failed_simulations(triangle, stop):
    fn = jax.jit(lambda s: sj.EventResidual()(s, (triangle, jnp.asarray(GOAL), TOL)))
    r, shot = fn(jnp.asarray(V))
    assert bool(shot.ok)
    np.testing.assert_allclose(np.asarray(shot.pose), stop[1], atol=1e-12)
    assert abs(float(shot.stop_time) - stop[0]) < 1e-12 and int(shot.steps) > 0
    np.testing.assert_allclose(np.asarray(r) * TOL.pose_scale(), stop[1] - GOAL, atol=1e-12)
    _, shot = fn(jnp.array([np.nan, 1.0, 0.0]))
    assert not bool(shot.ok)


def test_unknown_terminal_condition_raises():
    with pytest.raises(ValueError, match="terminal"):
        sj.BoundaryValueResidual(terminal="velocity")


poses = st.tuples(
    st.floats(-5, 5), st.floats(-5, 5), st.floats(-10, 10, allow_nan=False, allow_infinity=False)
).map(np.array)


@settings(max_examples=25, deadline=None)
@given(goal=poses, start=poses, v=poses)
def test_start_frame_round_trips(goal, start, v):
    for array in (np.asarray, jnp.asarray):  # numpy in, numpy arithmetic; otherwise jax's
        local = to_start_frame(array(goal), array(start))
        assert isinstance(local, np.ndarray) == (array is np.asarray)
        local = np.asarray(local)
        back = np.asarray(rotation(start[2])) @ local[:2] + start[:2]
        np.testing.assert_allclose(back, goal[:2], atol=1e-12)
        np.testing.assert_allclose(local[2], goal[2] - start[2], atol=1e-12)
        np.testing.assert_allclose(
            np.linalg.norm(local[:2]), np.linalg.norm(goal[:2] - start[:2]), atol=1e-12
        )
        np.testing.assert_allclose(to_world(array(local), array(start)), goal, atol=1e-12)
        w = np.asarray(velocity_to_world(velocity_to_start_frame(array(v), array(start)), array(start)))
        np.testing.assert_allclose(w, v, atol=1e-12)


def test_frames_broadcast_over_rows():
    """A batch of poses against one start, or against a start each, row by row as one at a time."""
    rng = np.random.default_rng(3)
    poses, starts = rng.uniform(-3, 3, (5, 3)), rng.uniform(-3, 3, (5, 3))
    for fn in (to_start_frame, to_world, velocity_to_start_frame, velocity_to_world):
        rows = np.stack([np.asarray(fn(jnp.asarray(p), jnp.asarray(s))) for p, s in zip(poses, starts)])
        np.testing.assert_allclose(fn(poses, starts), rows, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(fn(jnp.asarray(poses), jnp.asarray(starts)), rows, rtol=1e-14, atol=1e-14)
        one = np.stack([np.asarray(fn(jnp.asarray(p), jnp.asarray(starts[0]))) for p in poses])
        np.testing.assert_allclose(fn(poses, starts[0]), one, rtol=1e-14, atol=1e-14)
