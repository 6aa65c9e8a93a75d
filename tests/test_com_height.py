"""Load transfer (`com_height`): the tilted pressure against closed forms, an independent
NumPy quadrature and finite differences; h = 0 leaves the paper's model untouched."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RECTANGLE, RHO, TRIANGLE, G
from helpers import central_difference

import slidejax as sj
from slidejax._friction._load_transfer import lift_margin, second_moment, tilt
from slidejax._status import SimulationStatus

_tilt = eqx.filter_jit(tilt)
_untilted = eqx.filter_jit(lambda body, vb, w: body.friction.body_frame(body, vb, w))


@pytest.fixture(scope="module")
def thick_triangle():
    return sj.Body.polygon(TRIANGLE, RHO, MU, G, com_height=0.01)


def test_translation_keeps_the_total_force(thick_triangle):
    """Pure translation: every point slides along v, so the tilt moves the pressure but the
    force stays -mu m g v/|v| (int rho r dA = 0 about the COM); the moment balance holds."""
    b = thick_triangle
    for phi in np.linspace(0.3, 5.9, 4):
        v = 0.7 * jnp.array([np.cos(phi), np.sin(phi)])
        k, f, _ = _tilt(b, v, jnp.array(0.0))
        mg = float(b.mu * b.mass * b.g)
        np.testing.assert_allclose(np.asarray(f), -mg * np.asarray(v) / 0.7, rtol=0, atol=1e-12 * mg)
        assert float(jnp.dot(k, v)) > 0  # braking loads the front
        balance = b.g * second_moment(b) @ k + b.com_height * f  # int p r dA = -h F
        np.testing.assert_allclose(np.asarray(balance), 0.0, atol=1e-13 * mg)
        # the total load stays m g: int rho (1 + k . r) dA = m
        assert abs(float(jnp.sum(b.node_mass * (1 + b.nodes @ k)) - b.mass)) < 1e-13 * float(b.mass)


@pytest.fixture(scope="module")
def thick_rectangle():
    return sj.Body.polygon(RECTANGLE, RHO, MU, G, com_height=0.01)


def test_rectangle_closed_form(thick_rectangle):
    """An a x b rectangle sliding along x: J_xx = m a^2 / 12 and no tilt response (pure
    translation), so g (m a^2/12) k_x = h mu m g: k = (12 mu h / a^2, 0), and the rear edge
    carries 1 - 6 mu h / a of the static pressure (the middle-third rule)."""
    b, (a, w), h = thick_rectangle, (0.2, 0.1), 0.01
    for v, side, ex in (((0.5, 0.0), a, (1.0, 0.0)), ((0.0, -0.3), w, (0.0, -1.0))):
        k, _, _ = _tilt(b, jnp.array(v), jnp.array(0.0))
        np.testing.assert_allclose(
            np.asarray(k), 12 * MU * h / side**2 * np.array(ex), rtol=1e-12, atol=1e-14
        )
        assert float(lift_margin(b, k)) == pytest.approx(1 - 6 * MU * h / side, rel=1e-12)


def test_translation_decelerates_at_mu_g_and_lifting_is_reported():
    """Through the ODE: stop time and distance of mu g deceleration. The node-sum strategy
    integrates the tilt exactly here too, and compiles in a fraction of the centred rule's time."""
    thick = sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=sj.GaussQuadrature(2, 1), com_height=0.01)
    v = 0.8
    tr = sj.simulate(thick, (v, 0.0, 0.0))
    assert tr.status == SimulationStatus.STOPPED
    np.testing.assert_allclose(float(tr.stop_time), (v - 1e-4) / (MU * G), rtol=1e-9)
    np.testing.assert_allclose(float(tr.final_pose[0]), (v**2 - 1e-8) / (2 * MU * G), rtol=1e-9)
    # Past h = a / (6 mu) the rear edge would lift at once: the slide is reported, not extrapolated.
    tall = thick.replace(com_height=1.05 * 0.2 / (6 * MU))
    lifted = sj.simulate(tall, (v, 0.0, 0.0))
    assert lifted.status == SimulationStatus.LIFTS and "tip or hop" in lifted.message


def _disk_reference(radius, q, h, n_r=160, n_t=320):
    """k, F, T of a round disk (m = 1 per pi R^2, spin 1, v = q R along x) by a polar
    Gauss x midpoint rule, tilt solved from the moment balance: independent of slidejax."""
    x, wr = np.polynomial.legendre.leggauss(n_r)
    r = 0.5 * radius * (x + 1)
    t = (np.arange(n_t) + 0.5) * 2 * np.pi / n_t
    rr, tt = np.meshgrid(r, t, indexing="ij")
    px, py = rr * np.cos(tt), rr * np.sin(tt)
    da = (0.5 * radius * wr)[:, None] * rr * (2 * np.pi / n_t) * RHO
    ux, uy = q * radius - py, px
    n = np.hypot(ux, uy)
    fx, fy = -MU * G * ux / n * da, -MU * G * uy / n * da
    tq = px * fy - py * fx
    f0, t0 = np.array([fx.sum(), fy.sum()]), tq.sum()
    resp = np.array([[(fx * px).sum(), (fx * py).sum()], [(fy * px).sum(), (fy * py).sum()]])
    t_resp = np.array([(tq * px).sum(), (tq * py).sum()])
    j = np.array([[(da * px * px).sum(), (da * px * py).sum()], [(da * px * py).sum(), (da * py * py).sum()]])
    k = np.linalg.solve(G * j + h * resp, -h * f0)
    return k, f0 + resp @ k, t0 + t_resp @ k, da.sum(), (da * rr**2).sum()


def _terminal_ratio(rate_gap, lo=0.3, hi=1.2, iters=40):
    """The root of the spin-to-slide rate gap by bisection: v/(R w) where both fall alike."""
    low_sign = rate_gap(lo) > 0
    assert (rate_gap(hi) > 0) != low_sign  # a root in between
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if (rate_gap(mid) > 0) == low_sign else (lo, mid)
    return 0.5 * (lo + hi)


def test_disk_terminal_ratio_against_independent_quadrature():
    """v/(R w) of a sliding, spinning disk tends to the ratio at which dv/v = dw/w: 0.653 at
    h = 0 (the paper's planar disk). With a COM height, checked against `_disk_reference`."""
    radius, heights = 0.1, (0.0, 0.02, 0.04)
    disk = sj.Body.disk(radius, sides=64, density=RHO, mu=MU, g=G)
    ratios, refs = [], []
    for h in heights:
        body = disk.replace(com_height=h)

        def gap(q, body=body):
            _, f, t = _tilt(body, jnp.array([q * radius, 0.0]), jnp.array(1.0))
            return float(-f[0] / (body.mass * q * radius) - (-t / body.inertia))

        def gap_ref(q, h=h):
            _, f, t, m, inertia = _disk_reference(radius, q, h)
            return -f[0] / (m * q * radius) - (-t / inertia)

        ratios.append(_terminal_ratio(gap, iters=25))
        refs.append(_terminal_ratio(gap_ref, iters=25))
    assert ratios[0] == pytest.approx(0.653, abs=1e-3)
    # The 64-gon is not the round disk (area 1.6e-3 short); the quadrature's error is ~1e-5.
    np.testing.assert_allclose(ratios, refs, atol=1.5e-3)
    steps = np.diff(ratios)
    assert np.all(steps < 0) or np.all(steps > 0), ratios  # a monotone trend with h
    assert abs(ratios[-1] - ratios[0]) > 5e-3  # and a visible one at h = 0.4 R


def test_gradients_against_finite_differences(thick_triangle):
    """d(F, T)/d(com_height, mu) of the tilted friction at a mixed twist, at h = 1 cm and at
    h = 0 (load transfer on), against central differences. (The densities enter through
    the same node masses and edge densities as without a tilt.)"""
    v, w = jnp.array([0.4, -0.2]), jnp.array(3.0)

    def wrench(p):
        b = eqx.tree_at(lambda b: (b.com_height, b.mu), thick_triangle, (p[0], p[1]))
        _, f, t = tilt(b, v, w)
        return jnp.concatenate([f, t[None]])

    jac, value = jax.jit(jax.jacfwd(wrench)), jax.jit(wrench)
    for p in (jnp.array([0.01, MU]), jnp.array([0.0, MU])):
        fd = central_difference(value, p, h=1e-6, batched=False)
        np.testing.assert_allclose(np.asarray(jac(p)), np.asarray(fd), rtol=1e-6, atol=1e-8)
        assert float(jnp.max(jnp.abs(jac(p)[:, 0]))) > 1.0  # the height moves the wrench


@pytest.mark.parametrize("name", ["triangle", "rectangle", "pentagon", "uneven_rectangle"])
def test_height_zero_is_the_paper_model(name, request, thick_triangle, thick_rectangle):
    """At h = 0 a body is built without load transfer: the untilted code path, the paper's
    numbers to the bit. The tilted path, turned on by `replace(com_height=0.0)`, has k = 0
    exactly and the same wrench to rounding (one compiled program fuses differently)."""
    body = request.getfixturevalue(name)
    assert not body.load_transfer and float(body.com_height) == 0.0
    rebuilt = sj.Body.polygon(TRIANGLE, RHO, MU, G, com_height=0.0) if name == "triangle" else body
    assert bool(eqx.tree_equal(rebuilt, body))
    if name not in ("triangle", "rectangle"):
        return  # the tilted path's numbers below: two bodies, whose programs are compiled already
    on = body.replace(com_height=0.0)
    assert on.load_transfer
    for vb, w in (((0.5, 0.2), 0.0), ((0.1, -0.3), 4.0), ((0.0, 0.0), -2.0), ((1e-3, 0.0), 50.0)):
        f0, t0 = _untilted(body, jnp.array(vb), jnp.array(w))
        k, f, t = _tilt(on, jnp.array(vb), jnp.array(w))
        assert np.all(np.asarray(k) == 0.0)
        scale = float(body.mu * body.mass * body.g)
        np.testing.assert_allclose(np.asarray(f), np.asarray(f0), rtol=0, atol=1e-15 * scale)
        np.testing.assert_allclose(float(t), float(t0), rtol=0, atol=1e-15 * scale * float(body.radius))


def test_bad_com_height_and_body_files():
    from slidejax._cli._io import body_from_dict

    for bad in (-0.01, float("nan"), "thick"):
        with pytest.raises(ValueError, match="com_height"):
            sj.Body.polygon(TRIANGLE, com_height=bad)
    with pytest.raises(ValueError, match="tilted pressure"):
        sj.Body.polygon(TRIANGLE, friction=sj.EdgeIntegrals(), com_height=0.01)
    body = body_from_dict({"vertices": [list(p) for p in RECTANGLE], "mu": 0.5, "com_height": 0.005})
    assert body.load_transfer and float(body.com_height) == 0.005
