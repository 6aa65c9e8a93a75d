"""Gradients through `plan_batch` (implicit function theorem, `_batch/_differentiable.py`).

The derivatives are checked by what they mean, with an independent computation: moving the
inputs along a direction and the planned velocity along its derivative, a central
difference of re-simulated slides (`simulate`, tight tolerances) must keep the body landing
on the goal, moved as the goal moved; and the stop time must change as its derivative says.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import slidejax as sj

TIGHT = sj.SolverSettings(rtol=1e-12, atol=1e-12)
H = 1e-4  # central-difference step; the error is O(H^2) plus the slides' error over H


@pytest.fixture(scope="module")
def batch(triangle):
    rng = np.random.default_rng(3)
    goals = np.c_[rng.uniform(0.4, 1.4, (5, 2)), rng.uniform(-1.0, 1.0, 5)]
    goals[2] = np.nan  # a row that cannot converge
    starts = np.c_[rng.uniform(-0.2, 0.2, (5, 2)), rng.uniform(-0.5, 0.5, 5)]

    def planned(mu, rho, goals, starts):
        p = sj.plan_batch(triangle.replace(mu=mu, region_density=rho), goals, starts)
        return p.velocity, p.stop_time

    x = (triangle.mu, triangle.region_density, goals, starts)
    (v, t), (dv, dt) = planned(*x), jax.jacrev(planned, argnums=(0, 1, 2, 3))(*x)
    return triangle, x, np.asarray(v), np.asarray(t), dv, dt


def _slides(body, mu, rho, v, starts):
    def one(mu, rho, v, s):
        traj = sj.simulate(body.replace(mu=mu, region_density=rho), v, s, settings=TIGHT)
        return traj.final_pose, traj.stop_time

    return jax.jit(jax.vmap(one))(mu, rho, v, starts)


def test_derivatives_keep_the_landing(batch):
    body, (mu, rho, goals, starts), v, t, dv, dt = batch
    rows = np.array([0, 1, 3, 4])
    n = rows.size
    # directions: mu, rho, each goal component, each start component (one row each)
    cases = []
    for k, (d_mu, d_rho) in enumerate([(1.0, 0.0), (0.0, 1.0)]):
        cases.append((d_mu, d_rho, np.zeros(3), np.zeros(3), dv[k], dt[k]))
    for c in range(3):
        e = np.eye(3)[c]
        cases.append((0.0, 0.0, e, np.zeros(3), dv[2][..., c], dt[2][..., c]))
        cases.append((0.0, 0.0, np.zeros(3), e, dv[3][..., c], dt[3][..., c]))
    inputs, wants = [], []
    for d_mu, d_rho, d_goal, d_start, dv_x, dt_x in cases:
        # the derivative of row r in the direction: the diagonal for per-row inputs
        dv_x = np.asarray(dv_x).reshape(5, 3, -1)
        dt_x = np.asarray(dt_x).reshape(5, -1)
        per_row = dv_x.shape[-1] == 5
        step_v = np.stack([dv_x[r, :, r] if per_row else dv_x[r, :, 0] for r in rows])
        step_t = np.array([dt_x[r, r] if per_row else dt_x[r, 0] for r in rows])
        for h in (H, -H):
            mus, rhos = np.full(n, float(mu) + h * d_mu), np.full((n, 1), float(rho[0]) + h * d_rho)
            inputs.append((mus, rhos, v[rows] + h * step_v, starts[rows] + h * d_start))
        wants.append((np.broadcast_to(d_goal, (n, 3)), step_t))
    pose, stop = _slides(body, *(np.concatenate(x) for x in zip(*inputs)))
    pose, stop = np.asarray(pose).reshape(-1, 2, n, 3), np.asarray(stop).reshape(-1, 2, n)
    for k, (d_pose, d_stop) in enumerate(wants):
        np.testing.assert_allclose((pose[k, 0] - pose[k, 1]) / (2 * H), d_pose, atol=2e-5)
        np.testing.assert_allclose((stop[k, 0] - stop[k, 1]) / (2 * H), d_stop, rtol=1e-4, atol=1e-6)


def test_uniform_density_scaling_changes_nothing(batch):
    # all densities times c: the same slide (friction and inertia scale together)
    _, (_, rho, _, _), _, _, dv, dt = batch
    ok = [0, 1, 3, 4]
    scale = np.max(np.abs(np.asarray(dv[0])[ok]))
    assert np.max(np.abs(np.asarray(dv[1])[ok] * rho[0])) < 1e-9 * scale
    assert np.all(np.isnan(np.asarray(dv[1])[2]))


def test_unconverged_rows_are_nan_and_masked_losses_finite(batch):
    body, (mu, rho, goals, starts), v, t, dv, dt = batch

    def loss(mu, mask):
        p = sj.plan_batch(body.replace(mu=mu), goals, starts)
        p = sj.converged_only(p) if mask else p
        return jnp.sum(jnp.sum(p.velocity**2, axis=1) + p.stop_time)

    assert np.isnan(jax.grad(loss)(mu, False))
    masked = jax.jit(jax.grad(loss), static_argnums=1)(mu, True)
    ok = [0, 1, 3, 4]
    want = np.sum(2 * np.sum(v[ok] * np.asarray(dv[0])[ok], axis=1) + np.asarray(dt[0])[ok])
    np.testing.assert_allclose(masked, want, rtol=1e-10)


def test_velocity_sensitivities_match_reverse_mode(batch):
    body, (mu, rho, goals, starts), v, t, dv, dt = batch
    s = sj.velocity_sensitivities(body, goals, starts, params=("mu", "region_density"))
    # the same slides from velocities equal to rounding: the steps' choices agree to ~rtol
    np.testing.assert_allclose(s.velocity["mu"], dv[0], rtol=1e-7, atol=1e-12)
    # uniform density cancels out of the slide: both are rounding around zero
    # (test_uniform_density_scaling_changes_nothing), compared to a floor set by mu's scale
    floor = 1e-12 * np.nanmax(np.abs(np.asarray(dv[0]))) / float(rho[0])
    np.testing.assert_allclose(s.velocity["region_density"], dv[1], rtol=1e-7, atol=floor)
    np.testing.assert_allclose(s.stop_time["mu"], dt[0], rtol=1e-7, atol=1e-12)
    with pytest.raises(ValueError, match="body parameters"):
        sj.velocity_sensitivities(body, goals, params=("friction",))


def test_forward_mode_names_the_supported_transforms(batch):
    body, (mu, _, goals, _), *_ = batch
    with pytest.raises(ValueError, match="jax.grad"):
        jax.jvp(lambda m: sj.plan_batch(body.replace(mu=m), goals).velocity, (mu,), (1.0,))
