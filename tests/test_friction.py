"""Friction force and torque (paper eqs. 1-7) against closed forms and independent integrals."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import L_SHAPE, MU, PENTAGON, RECTANGLE, RHO, TRIANGLE, UNEVEN, G
from helpers import central_difference, regular_polygon
from scipy import integrate

import slidejax as sj

GAUSS = [sj.CentredRule(), sj.GaussQuadrature(), sj.GaussQuadrature(smoothing=0.0), sj.EdgeIntegrals()]
GAUSS_IDS = ["centred", "gauss", "gauss-unsmoothed", "edges"]

# `sj.friction` compiled once per body (eagerly, every primitive compiles on its own for
# each body's shapes, which cost this file most of its time); arrays in, so that the
# velocity and angle are traced, not baked in.
_friction = eqx.filter_jit(sj.friction)
_friction_rows = eqx.filter_jit(jax.vmap(sj.friction, in_axes=(None, 0, None)))


def friction_at(body, v, theta):
    return _friction(body, jnp.asarray(v, dtype=float), jnp.asarray(theta, dtype=float))


def friction_rows(body, vs, theta):
    """friction_at(body, v, theta) for each row v of vs."""
    return _friction_rows(body, jnp.asarray(vs, dtype=float), jnp.asarray(theta, dtype=float))


def velocity_about(c, w):
    """Body-frame (theta = 0) velocity whose instantaneous centre of rotation is at c."""
    return jnp.array([w * c[1], -w * c[0], w])


def body_of(shape, friction):
    if shape == "uneven":
        return sj.Body.regions(UNEVEN, MU, G, friction=friction)
    verts = {"triangle": TRIANGLE, "pentagon": PENTAGON, "L": L_SHAPE, "rectangle": RECTANGLE}
    return sj.Body.polygon(verts[shape], RHO, MU, G, friction=friction)


def scales(body):
    """Force scale mu g m and torque scale mu g m r_max, for errors relative to the maxima."""
    f = float(body.mu * body.g * body.mass)
    return f, f * float(body.radius)


# ----------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("friction", GAUSS, ids=GAUSS_IDS)
@pytest.mark.parametrize("shape", ["triangle", "pentagon", "L", "uneven"])
def test_pure_translation(shape, friction):
    """w = 0: every element slides along v, so F = -mu g m v/|v| and the torque about the COM is 0."""
    body = body_of(shape, friction)
    fs, ts = scales(body)
    for vx, vy, theta in [(1.0, 0.0, 0.0), (-0.3, 2.0, 0.7), (0.01, -0.02, -2.5)]:
        f = np.asarray(friction_at(body, jnp.array([vx, vy, 0.0]), theta))
        v = np.array([vx, vy])
        np.testing.assert_allclose(f[:2], -fs * v / np.linalg.norm(v), rtol=1e-13, atol=1e-14 * fs)
        assert abs(f[2]) < 1e-13 * ts


def _abs_r_rectangle(a, b):
    """Integral of |r| over [-a, a] x [-b, b]: four times the corner integral
    int_0^a int_0^b sqrt(x^2+y^2) = (2abd + a^3 ln((b+d)/a) + b^3 ln((a+d)/b))/6, d = |(a, b)|."""
    d = np.hypot(a, b)
    return 4 * (2 * a * b * d + a**3 * np.log((b + d) / a) + b**3 * np.log((a + d) / b)) / 6


def _abs_r_regular_polygon(n, circumradius):
    """Integral of |r| over a regular n-gon about its centre: 2n right triangles with apothem
    p and half angle pi/n, each int_0^{pi/n} int_0^{p/cos phi} r^2 = p^3/6 [sec tan + ln(sec + tan)]."""
    p, phi = circumradius * np.cos(np.pi / n), np.pi / n
    sec, tan = 1 / np.cos(phi), np.tan(phi)
    return 2 * n * p**3 / 6 * (sec * tan + np.log(sec + tan))


@pytest.mark.parametrize("friction", GAUSS, ids=GAUSS_IDS)
def test_pure_spin_rectangle(friction, rectangle):
    """Spin about the COM of a centrally symmetric rectangle: F = 0, T = -mu g sign(w) rho int |r| dA.

    EdgeIntegrals is exact; the Gauss node cloud (144 nodes, not centrally symmetric) is within
    its discretisation error (observed 1e-3 of T, 7e-4 of mu g m in F)."""
    body = sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=friction)
    fs, _ = scales(body)
    t_exact = MU * G * RHO * _abs_r_rectangle(0.1, 0.05)
    # an independent 2-d quadrature of the closed form's integrand
    t_quad = (
        MU
        * G
        * RHO
        * integrate.dblquad(lambda y, x: np.hypot(x, y), -0.1, 0.1, -0.05, 0.05, epsabs=1e-14, epsrel=1e-12)[
            0
        ]
    )
    np.testing.assert_allclose(t_quad, t_exact, rtol=1e-10)
    exact = isinstance(friction, sj.EdgeIntegrals)
    rtol = 1e-12 if exact else 3e-3
    for w, theta in [(3.0, 0.0), (-0.5, 1.1), (40.0, -2.0)]:
        f = np.asarray(friction_at(body, jnp.array([0.0, 0.0, w]), theta))
        np.testing.assert_allclose(f[2], -np.sign(w) * t_exact, rtol=rtol)
        assert np.linalg.norm(f[:2]) < (1e-13 if exact else 3e-3) * fs


@pytest.mark.parametrize("n", [6, 64])
def test_pure_spin_regular_polygon(n):
    """Spin of a regular n-gon about its centre with exact edge integrals: T = -mu g rho int |r| dA."""
    r = 0.1
    body = sj.Body.polygon(regular_polygon(n, r, (0.4, 0.2)), RHO, MU, G, friction=sj.EdgeIntegrals())
    f = np.asarray(friction_at(body, jnp.array([0.0, 0.0, -2.0]), 0.4))
    np.testing.assert_allclose(f[2], MU * G * RHO * _abs_r_regular_polygon(n, r), rtol=1e-12)
    if n == 64:  # nearly the disk: int |r| dA -> 2 pi R^3 / 3
        np.testing.assert_allclose(f[2], MU * G * RHO * 2 * np.pi * r**3 / 3, rtol=3e-3)


# ------------------------------------------------------------- independent dblquad of eqs 1-3
def _paper_friction_rectangle(vx, vy, w, theta, half=(0.1, 0.05)):
    """Eqs. (1)-(7) literally, integrated with scipy dblquad over the centred rectangle.

    The integrand jumps at the instantaneous centre of rotation, so the rectangle is cut
    through it into pieces whose corner holds the jump."""
    a, b = half
    s, co = np.sin(theta), np.cos(theta)

    def parts(x, y):
        ax = vx - co * w * y - s * w * x  # eq. (4)
        ay = vy - s * w * y + co * w * x  # eq. (5)
        at = -(vx * x + vy * y) * s - (vx * y - vy * x) * co + w * (x**2 + y**2)  # eq. (6)
        return ax, ay, at, np.sqrt(ax**2 + ay**2)  # sqrt of eq. (7)

    # body-frame centre: v_b + w z x c = 0
    vbx, vby = co * vx + s * vy, -s * vx + co * vy
    cx, cy = -vby / w, vbx / w
    xs = sorted({-a, a} | ({cx} if -a < cx < a else set()))
    ys = sorted({-b, b} | ({cy} if -b < cy < b else set()))
    out = np.zeros(3)
    for k in range(3):

        def integrand(y, x, k=k):
            p = parts(x, y)
            return p[k] / p[3] if p[3] > 0 else 0.0

        for x0, x1 in zip(xs[:-1], xs[1:]):
            for y0, y1 in zip(ys[:-1], ys[1:]):
                out[k] += integrate.dblquad(integrand, x0, x1, y0, y1, epsabs=1e-13, epsrel=1e-11)[0]
    return -MU * G * RHO * out


@pytest.mark.parametrize(
    "c, w, theta",
    [
        ((0.03, -0.01), 2.0, 0.0),
        ((-0.06, 0.035), -7.0, 0.9),
        ((0.25, 0.1), 1.5, -0.4),
        ((0.0, -0.12), -3.0, 2.0),
    ],
    ids=["inside", "inside-rotated", "outside", "outside-near"],
)
def test_edge_integrals_match_dblquad(c, w, theta):
    """EdgeIntegrals equals scipy's dblquad of the paper's eqs. (1)-(7) to 1e-7, in the world frame."""
    body = sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=sj.EdgeIntegrals())
    vb = velocity_about(c, w)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    v = np.concatenate([rot @ np.asarray(vb[:2]), [w]])
    ref = _paper_friction_rectangle(*v, theta)
    got = np.asarray(friction_at(body, jnp.asarray(v), theta))
    fs, ts = scales(body)
    np.testing.assert_allclose(got[:2], ref[:2], rtol=1e-7, atol=1e-9 * fs)
    np.testing.assert_allclose(got[2], ref[2], rtol=1e-7, atol=1e-9 * ts)
    np.testing.assert_allclose(np.linalg.norm(got[:2] - ref[:2]), 0.0, atol=1e-7 * np.linalg.norm(ref[:2]))


# -------------------------------------------------------------- Gauss -> exact convergence
INSIDE = [(0.01, 0.005), (-0.03, -0.01), (0.04, -0.02)]
OUTSIDE = [(0.15, 0.12), (-0.1, -0.1), (0.0, -0.08)]
KS = [4, 8, 16, 32, 64]


def _max_error(friction, centres):
    """Largest error over the states, force relative to mu g m, torque to mu g m r_max."""
    exact = body_of("triangle", sj.EdgeIntegrals())
    body = body_of("triangle", friction)
    fs, ts = scales(exact)
    vs = jnp.stack([velocity_about(c, w) for c in centres for w in (2.0, -5.0)])
    f = np.asarray(friction_rows(body, vs, 0.0))
    r = np.asarray(friction_rows(exact, vs, 0.0))
    return max(
        np.max(np.linalg.norm(f[:, :2] - r[:, :2], axis=1)) / fs, np.max(np.abs(f[:, 2] - r[:, 2])) / ts
    )


@pytest.mark.parametrize("smoothing", [0.0, 1.0])
def test_gauss_converges_centre_inside(smoothing):
    """Centre of rotation inside the triangle: GaussQuadrature -> EdgeIntegrals as subdivisions grow.

    v/|v| jumps at the centre, so the error falls like 1/N (N nodes, ~ k^-2 in subdivisions k).
    Observed (max over 6 states, relative to mu g m and mu g m r_max), k = 4..64:
    smoothing 1: 4.0e-3, 8.7e-4, 2.5e-4, 3.8e-5, 1.6e-5 (slope -2.0);
    smoothing 0: 5.4e-3, 1.4e-3, 6.2e-4, 1.0e-4, 5.7e-5 (slope -1.7, erratic)."""
    errs = np.array([_max_error(sj.GaussQuadrature(3, k, smoothing), INSIDE) for k in KS])
    slope = np.polyfit(np.log(KS), np.log(errs), 1)[0]
    assert errs[-1] < 2e-4, errs
    assert errs[-1] < errs[0] / 20, errs
    assert slope < -1.3, (slope, errs)


@pytest.mark.parametrize("smoothing", [0.0, 1.0])
def test_gauss_converges_centre_outside(smoothing):
    """Centre outside the triangle: the integrand is smooth there and the error falls like h^6
    (order-3 rule). Observed k = 4..64: 3.4e-6, 3.2e-8, 1.0e-9, 4.0e-11, 1.4e-12 (slope ~ -5.3);
    smoothing leaves these nodes untouched."""
    errs = np.array([_max_error(sj.GaussQuadrature(3, k, smoothing), OUTSIDE) for k in KS])
    slope = np.polyfit(np.log(KS), np.log(errs), 1)[0]
    assert errs[2] < 1e-8, errs
    assert errs[-1] < 1e-10, errs
    assert slope < -4.0, (slope, errs)


# ------------------------------------------------------------------- switch, NaNs, frames
@pytest.mark.parametrize("switch", [20.0, 5.0])
@pytest.mark.parametrize("direction", [0.0, 0.7, 2.0])
def test_edge_integrals_continuous_at_switch(switch, direction):
    """Across |v_b| = switch r_max |w| (edge formulas <-> Gauss fallback) the friction is continuous,
    and both sides match a fine Gauss reference (smooth integrand there). Observed jump ~1e-13."""
    body = sj.Body.polygon(TRIANGLE, RHO, MU, G, friction=sj.EdgeIntegrals(switch=switch))
    fine = sj.Body.polygon(TRIANGLE, RHO, MU, G, friction=sj.GaussQuadrature(8, 8, 0.0))
    fs, ts = scales(body)
    w = 1.5
    s = switch * float(body.radius) * w
    u = np.array([np.cos(direction), np.sin(direction)])
    sides = [np.asarray(friction_at(body, jnp.array([*(s * (1 + e) * u), w]), 0.0)) for e in (-1e-12, 1e-12)]
    ref = np.asarray(friction_at(fine, jnp.array([*(s * u), w]), 0.0))
    norm = np.array([fs, fs, ts])
    for side in sides:
        assert np.max(np.abs(side - ref) / norm) < 1e-10
    assert np.max(np.abs(sides[0] - sides[1]) / norm) < 1e-10


@eqx.filter_jit
def _value_and_derivatives(body, v, theta):
    """Friction, its forward and reverse Jacobians and a reverse gradient, wrt the velocity."""

    def f(v):
        return sj.friction(body, v, theta)

    g = jax.grad(lambda v: jnp.sum(f(v) * jnp.array([1.0, -2.0, 3.0])))(v)
    return f(v), jax.jacfwd(f)(v), jax.jacrev(f)(v), g


def _finite_everywhere(body, v, theta=0.0):
    """Value, forward Jacobian and reverse gradients of friction wrt the velocity, all finite."""
    out = _value_and_derivatives(body, jnp.asarray(v), jnp.asarray(theta))
    for a in out:
        assert np.all(np.isfinite(np.asarray(a))), a
    return tuple(np.asarray(a) for a in out[:3])


@pytest.mark.parametrize("friction", GAUSS, ids=GAUSS_IDS)
def test_no_nan_when_a_node_is_at_rest(friction):
    """Spin about a quadrature node (its velocity is exactly 0): value and gradients stay finite,
    and forward and reverse mode agree."""
    body = body_of("triangle", friction)
    nodes = np.asarray(body.nodes)
    for k in (0, len(nodes) // 2, len(nodes) - 1):
        for w in (2.0, -0.5):
            v = velocity_about(nodes[k], w)
            u = v[:2] + w * jnp.array([-nodes[k, 1], nodes[k, 0]])
            assert np.all(np.asarray(u) == 0.0)  # the node really is at rest
            _, jf, jr = _finite_everywhere(body, v)
            np.testing.assert_allclose(jf, jr, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("friction", [sj.CentredRule(), sj.EdgeIntegrals()], ids=["centred", "edges"])
@pytest.mark.parametrize("where", ["vertex", "edge-midpoint"])
def test_no_nan_when_centre_on_boundary(where, friction):
    """The exact rules with the rotation centre exactly on a vertex or an edge (h = 0, |r - c| = 0
    at an end): finite value and gradients, equal to the value a hair inside."""
    body = body_of("triangle", friction)
    o = np.asarray(body.outlines[0])
    c = o[1] if where == "vertex" else 0.5 * (o[1] + o[2])
    val, _, _ = _finite_everywhere(body, velocity_about(c, 2.0))
    near, _, _ = _finite_everywhere(body, velocity_about(c + 1e-9 * (-c / np.linalg.norm(c)), 2.0))
    fs, ts = scales(body)
    assert np.max(np.abs(val - near) / np.array([fs, fs, ts])) < 1e-6


@pytest.mark.parametrize("friction", GAUSS, ids=GAUSS_IDS)
def test_no_nan_at_zero_velocity(friction):
    """At exactly zero velocity there is no sliding: the friction is 0 and its derivatives finite."""
    body = body_of("L", friction)
    for theta in (0.0, 0.8):
        val, _, _ = _finite_everywhere(body, jnp.zeros(3), theta)
        np.testing.assert_array_equal(val, 0.0)


@pytest.mark.parametrize("friction", GAUSS, ids=GAUSS_IDS)
def test_rotation_invariance(friction):
    """friction(v, theta) is the body-frame friction rotated by theta: F = R F_b(R^T v), T = T_b."""
    body = body_of("pentagon", friction)
    fs, ts = scales(body)
    rng = np.random.default_rng(0)
    for _ in range(4):
        vb = np.array([*rng.normal(size=2), rng.normal() * 10])
        fb = np.asarray(friction_at(body, jnp.asarray(vb), 0.0))
        for theta in (0.3, -2.0, 5.0):
            rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
            fw = np.asarray(friction_at(body, jnp.array([*(rot @ vb[:2]), vb[2]]), theta))
            np.testing.assert_allclose(fw[:2], rot @ fb[:2], rtol=1e-11, atol=1e-12 * fs)
            np.testing.assert_allclose(fw[2], fb[2], rtol=1e-11, atol=1e-12 * ts)


@pytest.mark.parametrize(
    "friction",
    [sj.CentredRule(), sj.GaussQuadrature(), sj.EdgeIntegrals()],
    ids=["centred", "gauss", "edges"],
)
def test_jacobian_matches_finite_differences(friction):
    """d(friction)/d(velocity, theta) by jax.jacfwd equals central differences (rtol 1e-6)."""
    body = body_of("pentagon", friction)
    f = jax.jit(lambda x: sj.friction(body, x[:3], x[3]))
    for x in (np.array([0.4, -0.2, 6.0, 0.3]), np.array([1.0, 2.0, -3.0, -1.0])):
        jac = np.asarray(jax.jacfwd(f)(jnp.asarray(x)))
        fd = central_difference(lambda y: np.asarray(f(jnp.asarray(y))), x, 1e-5)
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
