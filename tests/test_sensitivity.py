"""Sensitivities: forward-mode Jacobians vs central differences, closed forms and Monte Carlo.

The finite differences and the Monte-Carlo draws take their rest poses from
`sensitivity(...).final_pose` and `.stop_time` (plain simulation results) so that the whole
file, and test_robust's independent checks, share one compilation.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, TRIANGLE

import slidejax as sj

G = 9.8
V = np.array([2.9686, 3.9595, 1.7257])  # the paper's triangle answer for goal (1.5, 2, 1)
START = np.array([0.3, -0.2, 0.4])
H_V, H_MU = 1e-4, 1e-5
N_MC, SIGMA = 48, 1e-3


@pytest.fixture(scope="module")
def body():
    # The paper's smoothed cloud: with exact (unsmoothed) area friction the tangents are only
    # continuous where the rotation centre crosses the boundary, too rough for these checks
    # (see docs/model.md).
    return sj.Body.polygon(TRIANGLE, 200.0, MU, G, friction=sj.GaussQuadrature())


def _slide(body, v, mu=MU):
    s = sj.sensitivity(body.replace(mu=mu), v, START)
    return np.append(np.asarray(s.final_pose), float(s.stop_time))


@pytest.fixture(scope="module")
def batch(body):
    """(pose, stop time) rows: velocity +-h (0-5), mu +-h (6-7), then the draws."""
    rng = np.random.default_rng(3)
    eps = SIGMA * rng.standard_normal((N_MC, 3)) * np.array([1.0, 1.0, 2.0])
    rows = [_slide(body, V + sign * H_V * e) for sign in (1, -1) for e in np.eye(3)]
    rows += [_slide(body, V, MU + H_MU), _slide(body, V, MU - H_MU)]
    rows += [_slide(body, V + e) for e in eps]
    return np.array(rows), eps


@pytest.fixture(scope="module")
def sens(body, batch):
    _, eps = batch
    return sj.sensitivity(body, V, START, velocity_cov=np.cov(eps.T))


def test_jacobians_match_central_differences(sens, batch):
    out, _ = batch
    fd_v = (out[0:3] - out[3:6]).T / (2 * H_V)  # (4 outputs, 3 velocity components)
    fd_mu = (out[6] - out[7]) / (2 * H_MU)
    # Entries are O(1). Truncation ~ h^2 f''' is ~1e-8; integration error (tolerance 1e-9)
    # over 2h is below ~1e-5 and in practice far smaller (it is smooth in the inputs).
    # The stop time also carries the event root finder's tolerance, hence the looser bound.
    np.testing.assert_allclose(sens.d_pose_d_velocity, fd_v[:3], rtol=0, atol=1e-7)
    np.testing.assert_allclose(sens.d_pose_d_mu, fd_mu[:3], rtol=0, atol=1e-7)
    np.testing.assert_allclose(sens.d_stop_time_d_velocity, fd_v[3], rtol=0, atol=2e-6)
    np.testing.assert_allclose(sens.d_stop_time_d_mu, fd_mu[3], rtol=0, atol=1e-5)
    assert int(sens.status) == sj.SimulationStatus.STOPPED


def test_pose_covariance_matches_monte_carlo(sens, batch):
    out, eps = batch
    sample = np.cov(out[8:, :3].T)
    # Same draws on both sides (velocity_cov is their sample covariance), so the sampling
    # error cancels and what is left is the curvature of the map: relative size at most
    # ~ sigma |d2 pose / dv2| / |d pose / dv| ~ 1e-3 (less, as the odd moments average out).
    err = np.linalg.norm(sample - np.asarray(sens.pose_cov)) / np.linalg.norm(sample)
    assert err < 1e-3
    # and the spread is a real one: the pose moves by millimetres for a 1 mm/s push
    assert np.sqrt(np.trace(sample[:2, :2])) > 1e-4


def test_pure_translation_closed_forms(body):
    """w = 0: v(t) = v0 - mu g t until speed s, so X = (v0^2 - s^2) / (2 mu g), T = (v0 - s) / (mu g)."""
    v0, s = 2.0, 1e-4
    sens = sj.sensitivity(body, (v0, 0.0, 0.0))
    x, t = (v0**2 - s**2) / (2 * MU * G), (v0 - s) / (MU * G)
    np.testing.assert_allclose(sens.final_pose, [x, 0.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(sens.stop_time, t, rtol=1e-8)
    j = np.asarray(sens.d_pose_d_velocity)
    np.testing.assert_allclose(j[:, 0], [v0 / (MU * G), 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(j[:, 1], [0.0, x / v0, 0.0], atol=1e-7)  # a turn of the direction
    np.testing.assert_allclose(sens.d_pose_d_mu, [-x / MU, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(sens.d_stop_time_d_velocity[:2], [1 / (MU * G), 0.0], atol=1e-7)
    np.testing.assert_allclose(sens.d_stop_time_d_mu, -t / MU, rtol=1e-7)
    assert sens.pose_cov is None


def test_accepts_a_plan(body, sens):
    plan = sj.Plan(
        velocity=jnp.asarray(V),
        stop_time=jnp.asarray(0.0),
        converged=jnp.asarray(True),
        iterations=jnp.asarray(0),
        ode_solves=jnp.asarray(0),
        residual=jnp.asarray(0.0),
        status=jnp.asarray(0),
        final_pose=jnp.zeros(3),
        history=jnp.zeros(1),
        iterates=jnp.zeros((1, 3)),
    )
    again = sj.sensitivity(body, plan, START)
    np.testing.assert_array_equal(again.d_pose_d_velocity, sens.d_pose_d_velocity)


@pytest.mark.parametrize(
    "velocity, cov, match",
    [
        ((1.0, 2.0), None, "3 finite numbers"),
        ((1.0, np.nan, 0.0), None, "3 finite numbers"),
        (V, np.eye(2), r"\(3, 3\)"),
        (V, np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), "symmetric"),
        (V, -np.eye(3), "positive semi-definite"),
    ],
)
def test_bad_input(body, velocity, cov, match):
    with pytest.raises(ValueError, match=match):
        sj.sensitivity(body, velocity, velocity_cov=cov)
