"""Standard shapes (Body.rectangle / regular_polygon / disk / annulus): mass properties
against closed forms, and invalid sizes."""

import numpy as np
import pytest
from helpers import polygon_moments

import slidejax as sj

RHO = 150.0
RTOL = 1e-12  # the quadrature is exact for the mass, first and second moments


def regular_moments(n, r, rho):
    """Regular n-gon of circumradius r: A = n r^2 sin(2 pi/n)/2, I = m r^2 (1 + 2 cos^2(pi/n))/6."""
    m = rho * n * r**2 * np.sin(2 * np.pi / n) / 2
    return m, m * r**2 * (1 + 2 * np.cos(np.pi / n) ** 2) / 6


def test_rectangle_matches_paper_frame():
    w, h = 0.2, 0.1
    body = sj.Body.rectangle(w, h, RHO, 0.5, 9.8)
    m = RHO * w * h
    np.testing.assert_allclose(float(body.mass), m, rtol=RTOL)
    np.testing.assert_allclose(np.asarray(body.com), [w / 2, h / 2], rtol=RTOL)
    np.testing.assert_allclose(float(body.inertia), m * (w**2 + h**2) / 12, rtol=RTOL)
    corners = np.asarray(body.outlines[0] + body.com)  # back to the as-given frame
    np.testing.assert_allclose(corners, [(0, 0), (w, 0), (w, h), (0, h)], atol=1e-15)
    assert float(body.mu) == 0.5 and float(body.g) == 9.8


# Few distinct vertex counts: building each new array shape costs seconds of small compiles.
@pytest.mark.parametrize("n", [4, 64])
def test_regular_polygon(n):
    r = 0.08
    body = sj.Body.regular_polygon(n, r, RHO)
    m, inertia = regular_moments(n, r, RHO)
    np.testing.assert_allclose(float(body.mass), m, rtol=RTOL)
    np.testing.assert_allclose(np.asarray(body.com), [0, 0], atol=1e-15)
    np.testing.assert_allclose(float(body.inertia), inertia, rtol=RTOL)
    v = np.asarray(body.outlines[0] + body.com)
    np.testing.assert_allclose(v[0], [r, 0.0], atol=1e-15)  # a vertex at angle 0
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), r, rtol=1e-14)


@pytest.mark.parametrize("sides", [4, 64])
def test_disk_against_polygon_and_circle(sides):
    """Exact for the inscribed polygon; against the round disk (m = rho pi r^2, I = m r^2/2)
    the relative shortfall is 1 - n sin(2 pi/n)/(2 pi), at most (2 pi/n)^2/6, in mass and at
    most twice that in inertia (1.6e-3 and 3.2e-3 for 64 sides; 0.36 and 0.58 for a square)."""
    r = 0.05
    body = sj.Body.disk(r, sides, RHO)
    m, inertia = regular_moments(sides, r, RHO)
    np.testing.assert_allclose(float(body.mass), m, rtol=RTOL)
    np.testing.assert_allclose(float(body.inertia), inertia, rtol=RTOL)
    shortfall = (2 * np.pi / sides) ** 2 / 6
    m_round = RHO * np.pi * r**2
    i_round = m_round * r**2 / 2
    assert 0 < 1 - float(body.mass) / m_round <= 1.01 * shortfall
    assert 0 < 1 - float(body.inertia) / i_round <= 2.01 * shortfall


@pytest.mark.parametrize("sides", [64])
def test_annulus(sides):
    """The ring is the outer polygon minus the inner one (same n, circumradii r_out, r_in);
    against the round ring (m = rho pi (R^2 - r^2), I = rho pi (R^4 - r^4)/2) the shortfall is
    as for the disk."""
    r_in, r_out = 0.03, 0.07
    body = sj.Body.annulus(r_in, r_out, sides, RHO)
    m_o, i_o = regular_moments(sides, r_out, RHO)
    m_i, i_i = regular_moments(sides, r_in, RHO)
    np.testing.assert_allclose(float(body.mass), m_o - m_i, rtol=RTOL)
    np.testing.assert_allclose(np.asarray(body.com), [0, 0], atol=1e-15)
    np.testing.assert_allclose(float(body.inertia), i_o - i_i, rtol=RTOL)
    # Independent of the closed form: Green's theorem on each trapezoid region.
    pieces = [polygon_moments(np.asarray(o), RHO)[0] for o in body.outlines]
    np.testing.assert_allclose(sum(pieces), m_o - m_i, rtol=RTOL)
    shortfall = (2 * np.pi / sides) ** 2 / 6
    m_round = RHO * np.pi * (r_out**2 - r_in**2)
    i_round = RHO * np.pi * (r_out**4 - r_in**4) / 2
    assert 0 < 1 - float(body.mass) / m_round <= 1.01 * shortfall
    assert 0 < 1 - float(body.inertia) / i_round <= 2.01 * shortfall


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: sj.Body.rectangle(0.0, 0.1), "width w must be finite and > 0"),
        (lambda: sj.Body.rectangle(0.2, -0.1), "height h must be finite and > 0"),
        (lambda: sj.Body.rectangle(float("nan"), 0.1), "finite"),
        (lambda: sj.Body.rectangle("wide", 0.1), "must be a number"),
        (lambda: sj.Body.regular_polygon(2, 0.1), "integer >= 3"),
        (lambda: sj.Body.regular_polygon(4.5, 0.1), "integer >= 3"),
        (lambda: sj.Body.regular_polygon(True, 0.1), "integer >= 3"),
        (lambda: sj.Body.regular_polygon(5, 0.0), "radius must be finite and > 0"),
        (lambda: sj.Body.disk(-1.0), "radius must be finite and > 0"),
        (lambda: sj.Body.disk(0.1, sides=2), "sides must be an integer >= 3"),
        (lambda: sj.Body.annulus(0.1, 0.1), "r_in < r_out"),
        (lambda: sj.Body.annulus(0.2, 0.1), "r_in < r_out"),
        (lambda: sj.Body.annulus(0.0, 0.1), "r_in must be finite and > 0"),
        (lambda: sj.Body.annulus(0.05, float("inf")), "radius must be finite"),
        (lambda: sj.Body.rectangle(0.2, 0.1, density=-5.0), "density must be > 0"),
        (lambda: sj.Body.disk(0.1, mu=0.0), "mu must be > 0"),
    ],
)
def test_invalid_sizes(make, match):
    with pytest.raises(ValueError, match=match):
        make()
