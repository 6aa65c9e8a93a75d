"""Robust planning under friction uncertainty and velocity noise.

Closed form: a pure translation stops after X = (v^2 - s^2) / (2 mu g), so with c = mu0 / mu
every sample lands at c X(v, mu0) on the goal line and E[(c X - d)^2] is least at
X* = d E[c] / E[c^2], with E* = d^2 (1 - E[c]^2 / E[c^2]). Spin perturbations of a pure
translation obey the same mu scaling to first order, so X* is stationary for any shape.
Both tests use M x n = 16 sample pairs, so they share one compiled objective.
"""

import equinox as eqx
import jax
import numpy as np
import pytest
from conftest import MU, G

import slidejax as sj

S = 1e-4  # the stop speed: the slide ends at this speed, not at 0


def test_pure_translation_matches_closed_form(triangle):
    d = 1.0
    mus = np.linspace(0.35, 0.65, 16)
    c = MU / mus
    rp = sj.plan_robust(triangle, (d, 0.0, 0.0), mu_samples=mus, steps=5)
    x_star = d * np.mean(c) / np.mean(c**2)
    np.testing.assert_allclose(rp.expected_error, d**2 * (1 - np.mean(c) ** 2 / np.mean(c**2)), rtol=1e-6)
    np.testing.assert_allclose(rp.nominal_expected_error, d**2 * np.mean((c - 1) ** 2), rtol=1e-5)
    np.testing.assert_allclose(rp.velocity, [np.sqrt(2 * MU * G * x_star + S**2), 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rp.final_poses[:, 0, 0], c * x_star, rtol=1e-6)
    assert rp.improved and rp.velocity[0] < rp.nominal.velocity[0]  # it aims short


def test_velocity_noise_never_worse_than_nominal(triangle):
    goal, start = np.array([1.0, 0.6, 0.8]), np.array([0.2, 0.1, 0.3])
    mus, std, key = np.array([0.4, 0.47, 0.53, 0.6]), np.array([0.05, 0.05, 0.3]), jax.random.key(5)
    rp = sj.plan_robust(
        triangle, goal, mu_samples=mus, velocity_noise=std, n_noise=4, key=key, start=start, steps=5
    )
    assert bool(rp.nominal.converged)
    assert rp.expected_error <= rp.nominal_expected_error
    assert rp.improved
    # a local minimum of the sampled objective: no +-h step along an axis does better
    # (E(v) at any v, from the same samples: start from it and take no steps)
    for step in np.concatenate([np.eye(3), -np.eye(3)]) * 1e-3:
        moved = eqx.tree_at(lambda p: p.velocity, rp.nominal, rp.velocity + step)
        again = sj.plan_robust(
            triangle, goal, mus, std, n_noise=4, key=key, start=start, steps=0, refine=False, nominal=moved
        )
        assert again.nominal_expected_error > rp.expected_error
    # the draws are the documented ones: N(0, I) from `key`, scaled by the standard deviation
    np.testing.assert_allclose(rp.noise, np.asarray(jax.random.normal(key, (4, 3))) * std, rtol=1e-14)
    # both scores are the mean squared error of the reported rest poses...
    for v, poses, err in [
        (rp.velocity, rp.final_poses, rp.expected_error),
        (rp.nominal.velocity, rp.nominal_final_poses, rp.nominal_expected_error),
    ]:
        np.testing.assert_allclose(np.mean(np.sum((poses - goal) ** 2, axis=-1)), err, rtol=1e-12)
        # ...and those rest poses are where an independent simulation stops
        for i, k in [(0, 0), (2, 1), (3, 3)]:
            body = triangle.replace(mu=mus[i])
            check = sj.sensitivity(body, np.asarray(v) + np.asarray(rp.noise[k]), start)
            np.testing.assert_allclose(poses[i, k], check.final_pose, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(goal=(1.0, 2.0)), "goal must be a pose"),
        (dict(mu_samples=[0.4, -0.1]), "mu_samples must all be > 0"),
        (dict(mu_samples=[[0.4, 0.5]]), r"mu_samples must have shape \(M,\)"),
        (dict(mu_samples=[0.4, np.nan]), "finite"),
        (dict(velocity_noise=(0.1, 0.1)), "velocity_noise must have shape"),
        (dict(velocity_noise=(0.1, -0.1, 0.1)), ">= 0"),
        (dict(velocity_noise=np.diag([1.0, -1.0, 1.0])), "positive semi-definite"),
        (dict(velocity_noise=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "symmetric"),
        (dict(velocity_noise=(0.1, 0.1, 0.1), n_noise=0), "n_noise"),
        (dict(velocity_noise=(0.1, 0.1, 0.1), key="seed"), "key must be"),
        (dict(optimizer=0.01), "optax.GradientTransformation"),
        (dict(nominal=(1.0, 2.0, 3.0)), "nominal must be a slidejax Plan"),
    ],
)
def test_bad_input(triangle, kwargs, match):
    args = dict(goal=(1.0, 0.5, 0.5))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        sj.plan_robust(triangle, **args)
