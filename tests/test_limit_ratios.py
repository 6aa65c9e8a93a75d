"""The limiting ratio v / (R w) at the stop: uniform disk 0.653 (Voyenli & Eriksen 1985),
thin ring 1.0 (Weidman & Malhotra 2005), and annuli between, against a direct quadrature
of the annulus's friction and the fixed point of its reduced dynamics."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RHO, G
from helpers import half_annulus, regular_polygon
from scipy import integrate, optimize, special

import slidejax as sj


@eqx.filter_jit
def run_batch(body, velocities, settings):
    return jax.vmap(lambda v: sj.simulate(body, v, settings=settings))(velocities)


# ---------------------------------------------------- disk and ring: the limiting v/(R w)
def _annulus_phi_integrals(r, rho):
    """int_0^2pi D^(-1/2) dphi and int_0^2pi D^(1/2) dphi, D = r^2 + rho^2 - 2 r rho sin(phi),
    as complete elliptic integrals of parameter m = 4 r rho / (r + rho)^2."""
    s = r + rho
    m = 4 * r * rho / s**2
    return 4 * special.ellipk(m) / s, 4 * s * special.ellipe(m)


def annulus_force_torque(r, a):
    """Mass-averaged friction of a uniform annulus a <= rho <= 1 moving at v = r (along x) with
    w = 1, in units of mu g: force along -v and torque, by polar integration.

    A point at (rho, phi) moves at u = (r - rho sin phi, rho cos phi), |u|^2 = D, and
    r - rho sin phi = (r^2 - rho^2 + D)/(2r),  rho^2 - r rho sin phi = (rho^2 - r^2 + D)/2,
    so the phi integrals reduce to the two elliptic ones; rho is left to scipy's quad."""

    def force(rho):
        inv, sq = _annulus_phi_integrals(r, rho)
        return ((r * r - rho * rho) * inv + sq) / (2 * r) * rho

    def torque(rho):
        inv, sq = _annulus_phi_integrals(r, rho)
        return ((rho * rho - r * r) * inv + sq) / 2 * rho

    pts = [r] if a < r < 1 else None
    area = np.pi * (1 - a * a)
    return [
        integrate.quad(f, a, 1, points=pts, epsabs=1e-13, epsrel=1e-12, limit=200)[0] / area
        for f in (force, torque)
    ]


def annulus_fixed_ratio(a):
    """The ratio r = v/(R_out w) that the motion keeps: (dv/dt)/v = (dw/dt)/w, i.e.
    F(r)/r = T(r)/k^2 with k^2 = I/(m R_out^2) = (1 + a^2)/2."""
    k2 = (1 + a * a) / 2
    return optimize.brentq(
        lambda r: (lambda f, t: f / r - t / k2)(*annulus_force_torque(r, a)), 0.2, 2.0, xtol=1e-12
    )


def test_annulus_reduction_matches_direct_quadrature():
    """The elliptic reduction of the phi integral equals a direct quad over phi (spot check)."""
    r, rho = 0.7, 0.55
    direct = integrate.quad(
        lambda p: (r - rho * np.sin(p)) / np.sqrt(r * r + rho * rho - 2 * r * rho * np.sin(p)),
        0,
        2 * np.pi,
        epsabs=1e-13,
        epsrel=1e-12,
        limit=200,
    )[0]
    inv, sq = _annulus_phi_integrals(r, rho)
    np.testing.assert_allclose(((r * r - rho * rho) * inv + sq) / (2 * r), direct, rtol=1e-11)
    np.testing.assert_allclose(annulus_fixed_ratio(0.0), 0.653, atol=5e-4)  # the known disk value


R_OUT = 0.1
# initial ratios v0/(R w0) from 0.3 to 3, mixed directions and spin signs
DISK_V0 = np.array(
    [[0.3, 0.0, 10.0], [0.7, 0.7, -10.0], [-2.0, 1.0, 20.0], [0.0, -3.0, -10.0], [1.5, 0.0, 5.0]]
)
DISK_SETTINGS = sj.SolverSettings(stop_speed=1e-5)


def final_ratio(tr):
    vf = np.asarray(tr.final_velocity)
    return np.hypot(vf[:, 0], vf[:, 1]) / (R_OUT * np.abs(vf[:, 2]))


def test_disk_limit_ratio():
    """Uniform disk (regular 64-gon, exact friction): translation and spin die out together with
    v/(R w) -> 0.653 (Farkas et al. 2003), from any initial ratio; checked at the stop event
    (speed 1e-5 m/s), against 0.653 and the independent polar-integral fixed point."""
    body = sj.Body.polygon(regular_polygon(64, R_OUT), RHO, MU, G, friction=sj.EdgeIntegrals())
    tr = run_batch(body, jnp.asarray(DISK_V0), DISK_SETTINGS)
    assert np.all(np.asarray(tr.status) == sj.SimulationStatus.STOPPED)
    ratio = final_ratio(tr)
    np.testing.assert_allclose(ratio, 0.653, atol=0.01)
    np.testing.assert_allclose(ratio, annulus_fixed_ratio(0.0), atol=0.005)


@pytest.mark.parametrize("a", [0.9, 0.95])
def test_ring_limit_ratio(a):
    """Thin uniform ring (annulus r_in/r_out = a from two non-convex half-annuli, 128 chords):
    v/(R_out w) at the stop equals the polygon-free fixed point from polar integration (to 0.003),
    and a thin ring keeps v ~ R w: within 0.05 of 1 on the mean radius (observed 1.0001) and on
    the outer radius (observed 0.9506 at a = 0.9)."""
    segs = 64
    body = sj.Body.regions(
        [
            (half_annulus(a * R_OUT, R_OUT, segs, True), RHO),
            (half_annulus(a * R_OUT, R_OUT, segs, False), RHO),
        ],
        MU,
        G,
        friction=sj.EdgeIntegrals(),
    )
    expected = annulus_fixed_ratio(a)
    tr = run_batch(body, jnp.asarray(DISK_V0), DISK_SETTINGS)
    assert np.all(np.asarray(tr.status) == sj.SimulationStatus.STOPPED)
    ratio = final_ratio(tr)
    np.testing.assert_allclose(ratio, expected, atol=0.003)
    mean = (1 + a) / 2
    assert abs(expected / mean - 1) < 0.05  # 9e-4 for a = 0.9
    np.testing.assert_allclose(ratio / mean, 1.0, atol=0.05)
    # on the outer radius too, though with little margin at a = 0.9 (r = 0.9508)
    assert abs(expected - 1) < 0.05
    np.testing.assert_allclose(ratio, 1.0, atol=0.05)
