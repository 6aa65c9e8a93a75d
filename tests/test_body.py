"""Mass properties (paper App. A, eqs. 35-42) against closed forms, and input validation."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ANGLE_A, L_SHAPE, MU, PENTAGON, RECTANGLE, RHO, TRIANGLE, UNEVEN, G
from helpers import polygon_moments, regular_polygon

import slidejax as sj

STRATEGIES = [sj.CentredRule(), sj.GaussQuadrature(), sj.GaussQuadrature(2, 1, 0.0), sj.EdgeIntegrals()]
IDS = ["centred", "gauss", "gauss-2-1", "edges"]
# The collapsed Gauss rule of order p is exact for degree 2p - 2 >= 2, so mass, first and
# second moments come out exact to round-off for every strategy.
RTOL = 1e-12


def assert_props(body, m, com, inertia, rtol=RTOL):
    np.testing.assert_allclose(float(body.mass), m, rtol=rtol)
    np.testing.assert_allclose(np.asarray(body.com), com, rtol=rtol, atol=rtol * 0.2)
    np.testing.assert_allclose(float(body.inertia), inertia, rtol=rtol)


@pytest.mark.parametrize("friction", STRATEGIES, ids=IDS)
def test_triangle_closed_form(friction):
    """Triangle: m = rho b c sin(A)/2, COM = vertex mean, I_com = m (a^2+b^2+c^2)/36."""
    b, c = 0.17, 0.2
    body = sj.Body.polygon(TRIANGLE, RHO, MU, G, friction=friction)
    a2 = b**2 + c**2 - 2 * b * c * np.cos(ANGLE_A)  # law of cosines
    m = RHO * 0.5 * b * c * np.sin(ANGLE_A)
    assert_props(body, m, np.mean(np.asarray(TRIANGLE), axis=0), m * (a2 + b**2 + c**2) / 36)


@pytest.mark.parametrize("friction", STRATEGIES, ids=IDS)
def test_rectangle_closed_form(friction):
    """Rectangle w x h: m = rho w h, COM at the centre, I = m (w^2 + h^2) / 12."""
    body = sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=friction)
    w, h = 0.2, 0.1
    m = RHO * w * h
    assert_props(body, m, [w / 2, h / 2], m * (w**2 + h**2) / 12)


@pytest.mark.parametrize("n", [3, 5, 6, 8, 13, 64])
def test_regular_polygon_closed_form(n):
    """Regular n-gon of circumradius R: A = n R^2 sin(2 pi/n)/2, I = m R^2 (1 + 2 cos^2(pi/n))/6."""
    r, centre = 0.07, (0.3, -0.1)
    body = sj.Body.polygon(regular_polygon(n, r, centre, phase=0.3), 150.0, MU, G)
    m = 150.0 * n * r**2 * np.sin(2 * np.pi / n) / 2
    assert_props(body, m, centre, m * r**2 * (1 + 2 * np.cos(np.pi / n) ** 2) / 6)


def test_uneven_rectangle_parallel_axis(uneven_rectangle):
    """Two 0.1 x 0.1 halves (rho 100 | 200): masses add, COM is mass-weighted, I by parallel axis."""
    m1, m2 = 100 * 0.01, 200 * 0.01
    c1, c2 = np.array([0.05, 0.05]), np.array([0.15, 0.05])
    m = m1 + m2
    com = (m1 * c1 + m2 * c2) / m
    i_own = (0.1**2 + 0.1**2) / 12
    inertia = m1 * (i_own + np.sum((c1 - com) ** 2)) + m2 * (i_own + np.sum((c2 - com) ** 2))
    assert_props(uneven_rectangle, m, com, inertia)
    edges = sj.Body.regions(UNEVEN, MU, G, friction=sj.EdgeIntegrals())
    assert_props(edges, m, com, inertia)


def test_pentagon_green_theorem(pentagon):
    """The paper's pentagon against Green's-theorem moments of its vertex list."""
    m, com, inertia = polygon_moments(PENTAGON, RHO)
    assert_props(pentagon, m, com, inertia)


@pytest.mark.parametrize("reverse", [False, True], ids=["ccw", "cw"])
def test_non_convex_l_shape_equals_two_rectangles(reverse):
    """A non-convex L (either vertex order) has the mass properties of its two rectangles."""
    verts = L_SHAPE[::-1] if reverse else L_SHAPE
    body = sj.Body.polygon(verts, RHO, MU, G)
    foot = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.05), (0.0, 0.05)]
    upright = [(0.0, 0.05), (0.05, 0.05), (0.05, 0.2), (0.0, 0.2)]
    parts = sj.Body.regions([(foot, RHO), (upright, RHO)], MU, G)
    assert_props(body, float(parts.mass), np.asarray(parts.com), float(parts.inertia))
    # and both against the parallel-axis closed form
    m1, m2 = RHO * 0.2 * 0.05, RHO * 0.05 * 0.15
    c1, c2 = np.array([0.1, 0.025]), np.array([0.025, 0.125])
    com = (m1 * c1 + m2 * c2) / (m1 + m2)
    inertia = m1 * ((0.2**2 + 0.05**2) / 12 + np.sum((c1 - com) ** 2)) + m2 * (
        (0.05**2 + 0.15**2) / 12 + np.sum((c2 - com) ** 2)
    )
    assert_props(body, m1 + m2, com, inertia)


def test_body_frame_centred_and_masses_sum():
    """The node cloud is centred on the COM (sum m_i r_i = 0) and its masses sum to m."""
    body = sj.Body.polygon(L_SHAPE, RHO, MU, G)
    np.testing.assert_allclose(np.sum(body.node_mass), float(body.mass), rtol=1e-14)
    first = np.sum(np.asarray(body.node_mass)[:, None] * np.asarray(body.nodes), axis=0)
    np.testing.assert_allclose(first, 0.0, atol=1e-15)
    shifted = sj.Body.polygon(np.asarray(L_SHAPE) + [1.0, -2.0], RHO, MU, G)
    np.testing.assert_allclose(np.asarray(shifted.com), np.asarray(body.com) + [1.0, -2.0], rtol=1e-13)
    np.testing.assert_allclose(float(shifted.inertia), float(body.inertia), rtol=1e-10)


def _linear_density_moments(a, b, w, h):
    """rho = a + b x on [0, w] x [0, h]: m, COM and I_com by direct integration."""
    m = h * (a * w + b * w**2 / 2)
    sx = h * (a * w**2 / 2 + b * w**3 / 3)  # integral of x rho
    sxx = h * (a * w**3 / 3 + b * w**4 / 4)  # integral of x^2 rho
    line = a * w + b * w**2 / 2  # integral of rho dx
    sy, syy = line * h**2 / 2, line * h**3 / 3
    com = np.array([sx, sy]) / m
    return m, com, sxx + syy - m * np.sum(com**2)


def test_density_function_linear_in_x():
    """rho(x, y) = a + b x over the rectangle: mass properties match the direct integrals."""
    a, b = 100.0, 1000.0
    body = sj.Body.polygon(RECTANGLE, lambda x, y: a + b * x, MU, G)
    assert_props(body, *_linear_density_moments(a, b, 0.2, 0.1))
    params = sj.Body.polygon(
        RECTANGLE, lambda x, y, p: p[0] + p[1] * x, MU, G, density_params=np.array([a, b])
    )
    assert_props(params, *_linear_density_moments(a, b, 0.2, 0.1))


def _smooth_rho(x, y, np=np):
    return 200.0 * (1.0 + 3.0 * x + 2.0 * y**2 + 0.5 * np.sin(20.0 * x))


def _dblquad_moments(vertices, rho):
    """Mass, COM and inertia about the COM of rho over a convex polygon by scipy dblquad,
    on the fan of triangles from vertex 0 (each as x between two lines, y between them)."""
    from scipy.integrate import dblquad

    v = np.asarray(vertices, dtype=float)
    sums = np.zeros(6)  # 1, x, y, x^2 + y^2 weighted by rho
    for k in range(1, len(v) - 1):
        a, b, c = v[0], v[k], v[k + 1]

        def integrand(t, s, f):  # (s, t) on the unit triangle, area element 2A
            p = a + s * (b - a) + t * (c - a)
            return f(p[0], p[1]) * rho(p[0], p[1])

        jac = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        for i, f in enumerate([lambda x, y: 1.0, lambda x, y: x, lambda x, y: y, lambda x, y: x * x + y * y]):
            sums[i] += (
                jac * dblquad(integrand, 0, 1, 0, lambda s: 1 - s, args=(f,), epsabs=0, epsrel=1e-13)[0]
            )
    m = sums[0]
    com = sums[1:3] / m
    return m, com, sums[3] - m * np.sum(com**2)


@pytest.mark.parametrize("friction", [sj.CentredRule(), sj.GaussQuadrature()], ids=["centred", "gauss"])
def test_smooth_density_mass_properties_exact(friction):
    """rho = 200 (1 + 3x + 2y^2 + 0.5 sin 20x): mass, COM and inertia to 1e-12 relative of
    scipy's dblquad, for every strategy: they come from a high-order rule of their own
    (`_mass.MASS_RULE`), except GaussQuadrature's, which are its own cloud's (paper App. A),
    off by ~1e-6 at its default rule, and exact only as that cloud is refined."""
    body = sj.Body.polygon(PENTAGON, lambda x, y: _smooth_rho(x, y, jnp), MU, G, friction=friction)
    m, com, inertia = _dblquad_moments(PENTAGON, _smooth_rho)
    if isinstance(friction, sj.GaussQuadrature):
        cloud = (
            np.sum(body.node_mass),
            np.sum(np.asarray(body.node_mass) * np.sum(np.asarray(body.nodes) ** 2, 1)),
        )
        np.testing.assert_allclose(cloud, [float(body.mass), float(body.inertia)], rtol=1e-13)
        assert 1e-9 < abs(float(body.mass) / m - 1) < 1e-4  # the cloud's own (inexact) quadrature
    else:
        assert_props(body, m, com, inertia, rtol=1e-12)


def test_replace_rescales_density_and_keeps_geometry(uneven_rectangle):
    """replace(region_density=k rho) scales m and I by k, keeps the COM; replace(mu) only mu."""
    doubled = uneven_rectangle.replace(region_density=2 * np.asarray(uneven_rectangle.region_density))
    np.testing.assert_allclose(float(doubled.mass), 2 * float(uneven_rectangle.mass), rtol=1e-14)
    np.testing.assert_allclose(float(doubled.inertia), 2 * float(uneven_rectangle.inertia), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(doubled.com), np.asarray(uneven_rectangle.com), rtol=1e-14)
    slick = uneven_rectangle.replace(mu=0.2)
    assert float(slick.mu) == 0.2 and float(slick.mass) == float(uneven_rectangle.mass)
    # equal densities make it the uniform rectangle
    uniform = uneven_rectangle.replace(region_density=np.array([RHO, RHO]))
    assert_props(uniform, RHO * 0.02, [0.1, 0.05], RHO * 0.02 * (0.2**2 + 0.1**2) / 12)


def test_constructed_body_equals_its_traced_rebuild(uneven_rectangle):
    """A constructor builds through a compiled executable kept on disk (`_assemble`), and
    `replace()` through the traced code: the same arrays to rounding, the same structure."""
    import jax

    from slidejax._body._assemble import FIELDS

    rebuilt = uneven_rectangle.replace()
    assert jax.tree.structure(rebuilt) == jax.tree.structure(uneven_rectangle)
    for name in FIELDS:
        a, b = np.asarray(getattr(uneven_rectangle, name)), np.asarray(getattr(rebuilt, name))
        assert a.dtype == b.dtype, name
        np.testing.assert_allclose(
            a, b, rtol=1e-14, atol=1e-14 * float(np.max(np.abs(b), initial=1.0)), err_msg=name
        )
    for a, b in zip(uneven_rectangle.outlines, rebuilt.outlines):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-15)


# ---------------------------------------------------------------------- invalid input
SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


@pytest.mark.parametrize(
    "vertices, match",
    [
        ([(0.0, 0.0), (1.0, 0.0)], "at least 3 vertices"),
        ([], "shape|at least 3"),
        ([(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)], "zero area"),
        ([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)], "zero area"),
        ([(0.0, 0.0), (2.0, 2.0), (2.0, 0.0), (0.0, 1.0)], "self-intersecting"),
        # The symmetric bow-tie's two lobes cancel to zero signed area: it must still be
        # reported as self-intersecting, not as collinear.
        ([(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)], "self-intersecting"),
        ([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (1.0, -1.0)], "self-intersecting"),
        ([(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0)], "repeat"),
        ([(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0)], "repeat"),
        ([(0.0, 0.0), (np.nan, 0.0), (0.0, 1.0)], "non-finite"),
        ([(0.0, 0.0), (np.inf, 0.0), (0.0, 1.0)], "non-finite"),
        ([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], "shape"),
        ([("a", "b"), (1.0, 0.0), (0.0, 1.0)], "numbers"),
    ],
    ids=[
        "two-vertices",
        "empty",
        "collinear",
        "collinear-4",
        "bow-tie",
        "symmetric-bow-tie",
        "crossing-edges",
        "repeated",
        "closed-loop",
        "nan",
        "inf",
        "3d",
        "strings",
    ],
)
def test_invalid_vertices_raise(vertices, match):
    """Degenerate polygons are rejected with a message naming the problem."""
    with pytest.raises(ValueError, match=match):
        sj.Body.polygon(vertices)


@pytest.mark.parametrize(
    "rho, match",
    [(0.0, "density must be > 0"), (-5.0, "density must be > 0"), (np.nan, "density must be finite")],
)
def test_invalid_density_raises(rho, match):
    """Mass per area must be finite and positive."""
    with pytest.raises(ValueError, match=match):
        sj.Body.polygon(SQUARE, rho)


def test_invalid_density_function_raises():
    """A density function that is <= 0 somewhere on the polygon is rejected."""
    with pytest.raises(ValueError, match="density function must be finite and > 0"):
        sj.Body.polygon(SQUARE, lambda x, y: x - 0.5)


def test_invalid_region_density_raises():
    """Each region's density is checked and named in the message."""
    with pytest.raises(ValueError, match="region 1 density must be > 0"):
        sj.Body.regions([(UNEVEN[0][0], 100.0), (UNEVEN[1][0], 0.0)])


@pytest.mark.parametrize(
    "name, kwargs",
    [
        ("mu", {"mu": 0.0}),
        ("mu", {"mu": -0.5}),
        ("g", {"g": 0.0}),
        ("g", {"g": -9.8}),
        ("mu", {"mu": np.inf}),
    ],
)
def test_invalid_mu_g_raise(name, kwargs):
    """The friction coefficient and gravity must be finite and positive."""
    with pytest.raises(ValueError, match=f"{name} must be"):
        sj.Body.polygon(SQUARE, **kwargs)


def test_overlapping_regions_raise():
    """Regions that share area (not just an edge) are rejected."""
    other = [(0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (0.5, 1.5)]
    with pytest.raises(ValueError, match="overlap"):
        sj.Body.regions([(SQUARE, 1.0), (other, 2.0)])
    inside = [(0.25, 0.25), (0.75, 0.25), (0.75, 0.75), (0.25, 0.75)]
    with pytest.raises(ValueError, match="overlap"):
        sj.Body.regions([(SQUARE, 1.0), (inside, 2.0)])


def test_invalid_regions_and_strategy_raise():
    """Malformed region lists, unknown friction strategies and bad quadrature settings."""
    with pytest.raises(ValueError, match="non-empty"):
        sj.Body.regions([])
    with pytest.raises(ValueError, match="region 0 must be a"):
        sj.Body.regions([SQUARE])
    with pytest.raises(ValueError, match="friction must be"):
        sj.Body.polygon(SQUARE, friction="gauss")
    with pytest.raises(ValueError, match="EdgeIntegrals needs piecewise-constant"):
        sj.Body.polygon(SQUARE, lambda x, y: 1.0 + x, friction=sj.EdgeIntegrals())
    with pytest.raises(ValueError, match="PointSupports is for Body.points"):
        sj.Body.polygon(SQUARE, friction=sj.PointSupports())
    for bad, match in [
        (dict(along=1), "along must be an integer >= 2"),
        (dict(radial=2.5), "radial must be an integer >= 1"),
        (dict(far_order=1), "far_order must be an integer >= 2"),
        (dict(switch=0.5), "switch must be > 1 body radius"),
    ]:
        with pytest.raises(ValueError, match=match):
            sj.CentredRule(**bad)
    with pytest.raises(ValueError, match="order must be >= 2"):
        sj.GaussQuadrature(order=1)
    with pytest.raises(ValueError, match="subdivisions must be >= 1"):
        sj.GaussQuadrature(subdivisions=0)
    with pytest.raises(ValueError, match="smoothing must be >= 0"):
        sj.GaussQuadrature(smoothing=-1.0)
