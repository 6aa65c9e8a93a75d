"""Load transfer, continued: the one-pass friction of the tilted pressure against the
three-pass one and an independent fine cloud; the lift bound against the exact margin;
plan_strike and sensitivity on a thick body against re-simulation and central differences."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RECTANGLE, RHO, TRIANGLE, UNEVEN, G

import slidejax as sj
from slidejax._friction._load_transfer import lift_bound, lift_margin, tilt
from slidejax._friction._tilted import channel_friction, separate_channels

_tilt = eqx.filter_jit(jax.vmap(tilt, in_axes=(None, 0, 0)))


def _batched(fn):
    return eqx.filter_jit(jax.vmap(fn, in_axes=(None, 0, 0)))


def _states():
    """(v_b, w) stacked, with the instantaneous centre at 0, 0.3, 0.8, 1.2, 2.5, 3 and 20
    times 0.1 m from the COM (inside, near the boundary, outside, beyond the far switch),
    and a pure translation."""
    rng = np.random.default_rng(4)
    vbs, ws = [], []
    for c_over in (0.0, 0.3, 0.8, 1.2, 2.5, 3.0, 20.0):
        phi, w = rng.uniform(0, 2 * np.pi), rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 8.0)
        c = 0.1 * c_over * np.array([np.cos(phi), np.sin(phi)])
        vbs.append(w * np.array([c[1], -c[0]]))  # v_b = -w z x c: the point c is at rest
        ws.append(w)
    vbs.append(np.array([0.4, -0.3]))
    ws.append(0.0)
    return jnp.asarray(np.array(vbs)), jnp.asarray(np.array(ws))


def _gaps(body, a, b):
    """Per state: largest force difference over mu m g, torque difference over mu m g R."""
    scale = float(body.mu * body.mass * body.g)
    force = np.max(np.abs(np.asarray(a[0] - b[0])), axis=tuple(range(1, a[0].ndim)))
    torque = np.max(np.abs(np.asarray(a[1] - b[1])), axis=tuple(range(1, a[1].ndim)))
    return np.maximum(force / scale, torque / (scale * float(body.radius)))


@pytest.mark.parametrize("shape", ["triangle", "uneven"])
def test_one_pass_matches_three_passes_and_a_fine_cloud(shape):
    """The fused fan (closed-form radial moments of rho (r . e)) against the three-pass
    reference (rho x, rho y fanned as density functions), to 1e-12 of mu m g. With the centre
    2-3 radii out, the reference's density-function fan is ~1e-9 off; there the integrand
    is smooth over the body, and a 24-point, 8 x 8-subdivided Gauss cloud is the independent
    reference instead, again to 1e-12. Triangle: forward-mode tangents in (v_b, w) against
    the three-pass ones where the centre is inside or near, to 1e-9."""
    fine_rule = sj.GaussQuadrature(order=24, subdivisions=8, smoothing=0.0)
    if shape == "triangle":
        body = sj.Body.polygon(TRIANGLE, RHO, MU, G, com_height=0.01)
        fine = sj.Body.polygon(TRIANGLE, RHO, MU, G, friction=fine_rule, com_height=0.01)
    else:
        body = sj.Body.regions(UNEVEN, MU, G, com_height=0.01)
        fine = sj.Body.regions(UNEVEN, MU, G, friction=fine_rule, com_height=0.01)
    vb, w = _states()
    c_over_radius = np.asarray(jnp.linalg.norm(vb, axis=1) / jnp.maximum(jnp.abs(w), 1e-300)) / float(
        body.radius
    )
    outside = (c_over_radius > 2.0) & (c_over_radius < 8.0)
    assert outside.any() and (~outside).sum() >= 5  # both references are used
    fused = _batched(channel_friction)(body, vb, w)
    assert np.all(_gaps(body, fused, _batched(separate_channels)(body, vb, w))[~outside] < 1e-12)
    assert np.all(_gaps(body, fused, _batched(channel_friction)(fine, vb, w))[outside] < 1e-12)
    if shape == "triangle":
        near = c_over_radius < 2.0
        jac = [
            _batched(jax.jacfwd(lambda b, v, w, f=f: f(b, v, w), argnums=(1, 2)))(body, vb[near], w[near])
            for f in (channel_friction, separate_channels)
        ]
        for part in range(2):  # d/d v_b, d/d w
            got = (jac[0][0][part], jac[0][1][part])
            ref = (jac[1][0][part], jac[1][1][part])
            assert np.all(_gaps(body, got, ref) < 1e-9)


def test_lift_bound_is_below_the_exact_margin():
    """lift_bound <= lift_margin(tilt) at every state, on the triangle at a height where the
    bound is comfortable (10 mm: the lift event then skips the tilt) and where it is not
    (60 mm: the event computes the exact margin); fast straight slides bring the exact
    margin within half the bound's slack of it, so the bound is not vacuous."""
    rng = np.random.default_rng(5)
    phi = np.linspace(0, 2 * np.pi, 13)[:-1]
    vb = np.concatenate([rng.normal(size=(12, 2)), np.stack([np.cos(phi), np.sin(phi)], 1)])
    w = np.concatenate([6 * rng.normal(size=12), np.zeros(12)])
    for h in (0.01, 0.06):
        body = sj.Body.polygon(TRIANGLE, RHO, MU, G, com_height=h)
        bound = float(lift_bound(body))
        k = _tilt(body, jnp.asarray(vb), jnp.asarray(w))[0]
        margins = np.array([float(lift_margin(body, kk)) for kk in k])
        assert (bound > 0.01) == (h == 0.01)
        assert margins.min() >= bound - 1e-12
        assert margins.min() - bound < 0.5 * (1 - bound)


@pytest.fixture(scope="module")
def thick_rectangle():
    """The smoothed two-point cloud: cheap to compile, smooth tangents (test_sensitivity)."""
    return sj.Body.polygon(RECTANGLE, RHO, MU, G, friction=sj.GaussQuadrature(2, 1), com_height=0.01)


START = np.array([0.3, -0.2, 0.4])


def _rest_pose(body, v):
    """A plain simulation's rest pose (`sensitivity` runs one: both tests share its compile)."""
    return np.asarray(sj.sensitivity(body, v, START).final_pose)


def test_strike_on_a_thick_body_lands(thick_rectangle):
    """plan_strike with com_height: the strike's impulse and contact point, turned into a
    velocity by hand (P / m, (c x P) / I) and simulated on the same thick body, land within
    the plan's tolerance of the goal; the planar body misses that goal by millimetres."""
    body, goal = thick_rectangle, np.array([0.7, 0.1, 1.0])
    sp = sj.plan_strike(body, goal, START, striker_friction=0.3)
    assert bool(sp.feasible), sp.reason
    p = np.asarray(sp.strike.impulse)
    r = np.asarray(sp.strike.point_world) - START[:2]
    v = np.concatenate([p / float(body.mass), [(r[0] * p[1] - r[1] * p[0]) / float(body.inertia)]])
    miss = np.abs(_rest_pose(body, v) - goal)
    assert np.max(miss) < 2e-6, miss  # Tolerance(): 1e-6 m and rad, plus the landing check
    planar = _rest_pose(body.replace(com_height=0.0), v)  # load transfer on, h = 0: planar values
    assert np.linalg.norm(planar[:2] - goal[:2]) > 5e-4


def test_sensitivity_on_a_thick_body_matches_central_differences(thick_rectangle):
    """sensitivity on the thick body against central differences of its own re-simulated
    rest poses in the velocity and in mu, to 1e-6 (entries O(1); integration tolerance
    1e-9 over 2h); the planar body's Jacobian is farther from them than 1e-3."""
    body, h_v, h_mu = thick_rectangle, 1e-4, 1e-5
    v = np.array([0.6, 0.5, 4.0])
    s = sj.sensitivity(body, v, START)
    fd_v = np.stack(
        [(_rest_pose(body, v + h_v * e) - _rest_pose(body, v - h_v * e)) / (2 * h_v) for e in np.eye(3)], 1
    )
    up, down = (_rest_pose(body.replace(mu=MU + d), v) for d in (h_mu, -h_mu))
    np.testing.assert_allclose(s.d_pose_d_velocity, fd_v, rtol=0, atol=1e-6)
    np.testing.assert_allclose(s.d_pose_d_mu, (up - down) / (2 * h_mu), rtol=0, atol=1e-6)
    flat = sj.sensitivity(body.replace(com_height=0.0), v, START)
    assert np.max(np.abs(np.asarray(flat.d_pose_d_velocity) - fd_v)) > 1e-3
