"""Slides with the default friction (CentredRule): against EdgeIntegrals at the same solver settings,
against an independent integration (scipy DOP853 at rtol 1e-11), and the solver's step counts."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RHO, TRIANGLE, UNEVEN, G
from scipy.integrate import solve_ivp

import slidejax as sj


def smooth_rho(x, y):
    return 200.0 * (1.0 + 3.0 * x + 2.0 * y**2 + 0.5 * jnp.sin(20.0 * x))


def make(kind, friction=None):
    if kind == "triangle":
        return sj.Body.polygon(TRIANGLE, RHO, MU, G, friction)
    if kind == "uneven":
        return sj.Body.regions(UNEVEN, MU, G, friction)
    return sj.Body.polygon(TRIANGLE, smooth_rho, MU, G, friction)


def launches(n=20, seed=4):
    """Spin-heavy launches: 0.3-1.5 m/s in any direction, 4-15 rad/s either way."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    speed = rng.uniform(0.3, 1.5, n)
    w = rng.choice([-1.0, 1.0], n) * rng.uniform(4.0, 15.0, n)
    return np.stack([speed * np.cos(ang), speed * np.sin(ang), w], 1)


@eqx.filter_jit
def slide_all(body, vs, settings=sj.SolverSettings()):
    tr = jax.vmap(lambda v: sj.simulate(body, v, settings=settings))(vs)
    return tr.final_pose, tr.steps, tr.status


@pytest.mark.parametrize("kind", ["triangle", "uneven"])
def test_matches_edge_integrals_and_steps(kind):
    """Default settings: final poses within 1e-8 of EdgeIntegrals', and mean and max accepted
    steps within 10 % of EdgeIntegrals' (no smoothing, and none needed: the rule is smooth in c)."""
    vs = jnp.asarray(launches())
    pose, steps, status = map(np.asarray, slide_all(make(kind), vs))
    ref, ref_steps, _ = map(np.asarray, slide_all(make(kind, sj.EdgeIntegrals()), vs))
    assert np.all(status == sj.SimulationStatus.STOPPED)
    assert np.abs(pose - ref).max() <= 1e-8
    assert abs(steps.mean() / ref_steps.mean() - 1) <= 0.1
    assert abs(steps.max() / ref_steps.max() - 1) <= 0.1


def independent_slide(body, exact, v):
    """scipy DOP853 at rtol 1e-11 on eqs. (8)-(9), friction from `exact`, to the stop speed."""
    acc = jax.jit(lambda y: sj.friction(exact, y[3:], y[2]) / jnp.stack([exact.mass, exact.mass, exact.inertia]))
    l2 = float(exact.inertia / exact.mass)

    def rhs(t, y):
        return np.concatenate([y[3:], np.asarray(acc(jnp.asarray(y)))])

    def stop(t, y):
        return np.sqrt(y[3] ** 2 + y[4] ** 2 + l2 * y[5] ** 2) - 1e-4

    stop.terminal, stop.direction = True, -1
    sol = solve_ivp(rhs, (0, 10.0), np.concatenate([np.zeros(3), v]), "DOP853", rtol=1e-11, atol=1e-13, events=stop)
    assert sol.status == 1  # stopped at the event
    return sol.y_events[0][0][:3]


@pytest.mark.parametrize("kind", ["uneven", "smooth"])  # the triangle is the uneven body's special case
def test_matches_independent_integration(kind):
    """Tight settings (rtol 1e-11): final poses within 1e-6 of scipy's DOP853 on the same
    equations, whose friction is the closed form (constant pieces) or, for the smooth rho, a
    centred rule of twice the orders (which the friction tests check against scipy quad)."""
    exact = make(kind, sj.EdgeIntegrals() if kind != "smooth" else sj.CentredRule(along=40, radial=20))
    vs = launches(3, seed=5)
    tight = sj.SolverSettings(rtol=1e-11, atol=1e-11, max_steps=8192)
    pose, _, status = map(np.asarray, slide_all(make(kind), jnp.asarray(vs), tight))
    assert np.all(status == sj.SimulationStatus.STOPPED)
    for v, p in zip(vs, pose):
        np.testing.assert_allclose(p, independent_slide(make(kind), exact, v), atol=1e-6)
