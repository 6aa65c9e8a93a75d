"""Limit-surface friction: surface geometry against numpy, fits, derivatives, bodies using it.

The checks of normality and convexity recompute H and its derivatives in numpy from the
stored coefficients, independently of the module's JAX code.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, TRIANGLE
from helpers import central_difference

import slidejax as sj

G = 9.8


def _sym(c):
    a11, a12, a13, a22, a23, a33 = c
    return np.array([[a11, a12, a13], [a12, a22, a23], [a13, a23, a33]])


def _mats(ls):
    c = np.asarray(ls.coefficients).reshape(-1, 6)
    return np.stack([_sym(x) for x in c])


def _grad_hess(b, u):
    """Gradient and Hessian of H(u) = sum_k (u^T B_k u)^2, by hand."""
    g, h = np.zeros(3), np.zeros((3, 3))
    for bk in b:
        q, bu = u @ bk @ u, bk @ u
        g += 4 * q * bu
        h += 4 * q * bk + 8 * np.outer(bu, bu)
    return g, h


@pytest.fixture(scope="module")
def exact():
    return sj.Body.polygon(TRIANGLE, 200.0, MU, G, friction=sj.EdgeIntegrals())


@pytest.fixture(scope="module")
def fits(exact):
    return {k: sj.LimitSurface.fit(exact, k, samples=200) for k in ("ellipsoid", "quartic")}


@pytest.fixture(scope="module")
def twists():
    return np.random.default_rng(3).normal(size=(50, 3))


def test_quartic_wrench_is_on_the_surface_with_normal_along_the_twist(fits, twists):
    ls = fits["quartic"]
    b = _mats(ls)
    u = np.asarray(jax.vmap(ls.wrench)(jnp.asarray(twists)))
    for ui, ti in zip(u, twists):
        assert sum((ui @ bk @ ui) ** 2 for bk in b) == pytest.approx(1.0, abs=1e-12)
        g, h = _grad_hess(b, ui)
        np.testing.assert_allclose(g / np.linalg.norm(g), ti / np.linalg.norm(ti), atol=1e-10)
        assert np.linalg.eigvalsh(h).min() >= -1e-12  # convex by construction
        assert ui @ ti > 0  # friction dissipates


def test_ellipsoid_closed_form(fits, twists):
    ls = fits["ellipsoid"]
    a = _mats(ls)[0]
    for ti in twists:
        u = np.asarray(ls.wrench(jnp.asarray(ti)))
        assert u @ a @ u == pytest.approx(1.0, abs=1e-12)
        au = a @ u
        np.testing.assert_allclose(au / np.linalg.norm(au), ti / np.linalg.norm(ti), atol=1e-12)


def test_fit_from_measured_pairs_recovers_a_known_ellipsoid(exact):
    a = np.array([[1.2, 0.1, 0.05], [0.1, 0.9, -0.08], [0.05, -0.08, 2.0]])
    m, l, k = float(exact.mass), float(exact.radius_of_gyration), MU * G * float(exact.mass)
    rng = np.random.default_rng(0)
    twists = rng.normal(size=(40, 3)) * [0.3, 0.3, 5.0]  # (v_x, v_y, w): m/s, rad/s
    t = twists * [1.0, 1.0, l]
    pu = t @ np.linalg.inv(a)
    u = pu / np.sqrt(np.sum(pu * t, axis=1))[:, None]
    wrenches = -k * u * [1.0, 1.0, l]  # newtons and N m about the COM
    ls = sj.LimitSurface.fit(exact, "ellipsoid", twists=twists, wrenches=wrenches)
    np.testing.assert_allclose(_mats(ls)[0], a, atol=1e-8)
    assert ls.fit_error[1] < 1e-8 and m > 0


def test_quartic_fits_exact_friction_better_than_ellipsoid(fits):
    ell, quart = fits["ellipsoid"].fit_error, fits["quartic"].fit_error
    assert quart[0] < 0.7 * ell[0]
    assert 0 < ell[0] < 0.2  # a fit, not a copy: the exact surface is not an ellipsoid


def test_friction_of_a_body_using_it(exact, fits):
    for ls in fits.values():
        body = exact.with_friction(ls)
        assert body.friction == ls and hash(body.friction) == hash(ls)
        np.testing.assert_array_equal(body.nodes, exact.nodes)
        np.testing.assert_array_equal(body.mass, exact.mass)
        np.testing.assert_array_equal(body.inertia, exact.inertia)
        v = jnp.array([0.7, -0.3, 4.0])
        f = np.asarray(sj.friction(body, v, 0.4))
        # the direction of the twist alone sets the wrench (no velocity scale)
        np.testing.assert_allclose(sj.friction(body, 1e-9 * v, 0.4), f, rtol=1e-12)
        # a pure translation feels mu m g against the motion, like the exact law
        ft = np.asarray(sj.friction(body, jnp.array([1.0, 0.0, 0.0]), 0.0))
        assert np.linalg.norm(ft[:2]) == pytest.approx(MU * G * float(body.mass), rel=0.05)


def test_derivatives_finite_at_rest_and_match_differences(exact, fits):
    body = exact.with_friction(fits["quartic"])
    fun = jax.jit(lambda v: sj.friction(body, v, 0.3))
    for jac in (jax.jacfwd(fun)(jnp.zeros(3)), jax.jacrev(fun)(jnp.zeros(3))):
        assert np.all(np.isfinite(jac))
    np.testing.assert_array_equal(fun(jnp.zeros(3)), 0.0)
    v = np.array([0.5, 0.2, -3.0])
    fd = central_difference(lambda x: fun(jnp.asarray(x)), v, 1e-6)
    np.testing.assert_allclose(jax.jacfwd(fun)(jnp.asarray(v)), fd, rtol=1e-6, atol=1e-6)


def test_slide_with_a_limit_surface_stops(exact, fits):
    body = exact.with_friction(fits["ellipsoid"])
    traj = sj.simulate(body, jnp.array([1.0, 0.2, 3.0]))
    assert traj.status == sj.SimulationStatus.STOPPED
    ref = sj.simulate(exact, jnp.array([1.0, 0.2, 3.0]))
    np.testing.assert_allclose(traj.final_pose[:2], ref.final_pose[:2], atol=5e-3)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kind="cube"), "kind must be one of"),
        (dict(coefficients=(1.0, 0.0)), "6 per symmetric"),
        (dict(coefficients=(1, 0, 0, 1, 0, 1)), "Python floats"),
        (dict(coefficients=(-1.0, 0.0, 0.0, 1.0, 0.0, 1.0)), "positive semi-definite"),
    ],
)
def test_bad_surfaces(kw, match):
    with pytest.raises(ValueError, match=match):
        sj.LimitSurface(**kw)


def test_bad_fit_input(exact, fits):
    with pytest.raises(ValueError, match="kind must be one of"):
        sj.LimitSurface.fit(exact, "sphere")
    with pytest.raises(ValueError, match="both twists"):
        sj.LimitSurface.fit(exact, twists=np.ones((10, 3)))
    with pytest.raises(ValueError, match="zero carries no direction"):
        sj.LimitSurface.fit(exact, twists=np.zeros((10, 3)), wrenches=np.ones((10, 3)))
    with pytest.raises(ValueError, match="exact strategy"):
        sj.LimitSurface.fit(exact.with_friction(fits["ellipsoid"]))
    with pytest.raises(ValueError, match="AbstractFriction"):
        exact.with_friction("exact")
    feet = sj.Body.points([(0.0, 0.0), (0.3, 0.0), (0.1, 0.2)], [0.3, 0.3, 0.4], 2.0, 0.02)
    with pytest.raises(ValueError, match="no contact area"):
        feet.with_friction(sj.EdgeIntegrals())
