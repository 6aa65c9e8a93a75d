"""Strike planning: the impulse and contact point that give a planned velocity, feasibility
in the striker's friction cone, and the nearest feasible strike through the simulator."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import L_SHAPE, MU, RHO, G

import slidejax as sj
from slidejax._body._boundary import build_boundary, union_loops

START = np.array([0.3, -0.2, 0.4])
# Known strikes on the rectangle's left edge (body frame x = -0.1, inward normal +x), 0.02 m
# above the COM: one along the normal, one 10 degrees off it.
CONTACT = np.array([-0.1, 0.02])
SPEED = 0.9


def rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def velocity_of(body, point_b, angle_b, speed, start=START):
    """World velocity of an impulse m*speed at body point point_b, direction angle_b (body)."""
    u = np.array([np.cos(angle_b), np.sin(angle_b)])
    p_b = float(body.mass) * speed * u
    w = (point_b[0] * p_b[1] - point_b[1] * p_b[0]) / float(body.inertia)
    return np.concatenate([rot(start[2]) @ p_b / float(body.mass), [w]])


def check_reproduces(body, strike, velocity, start):
    """P / m and (c x P) / I from the strike's world point and impulse, in NumPy."""
    p = np.asarray(strike.impulse)
    r = np.asarray(strike.point_world) - start[:2]
    got = np.concatenate([p / float(body.mass), [(r[0] * p[1] - r[1] * p[0]) / float(body.inertia)]])
    scale = max(np.linalg.norm(velocity[:2]), np.sqrt(float(body.inertia / body.mass)) * abs(velocity[2]))
    np.testing.assert_allclose(got, velocity, rtol=0, atol=1e-12 * scale)


def edge_distance(outline, q):
    a, b = outline, np.roll(outline, -1, axis=0)
    t = np.clip(np.sum((q - a) * (b - a), axis=1) / np.sum((b - a) ** 2, axis=1), 0, 1)
    return np.min(np.linalg.norm(a + t[:, None] * (b - a) - q, axis=1))


@pytest.fixture(scope="module")
def rect():
    return sj.Body.rectangle(0.2, 0.1, RHO, MU, G)


@pytest.fixture(scope="module")
def sim(rect):
    return eqx.filter_jit(jax.vmap(lambda v: sj.simulate(rect, v, jnp.asarray(START))))


@pytest.fixture(scope="module")
def goals(rect, sim):
    vs = np.stack([velocity_of(rect, CONTACT, 0.0, SPEED), velocity_of(rect, CONTACT, np.radians(10), SPEED)])
    return vs, np.asarray(sim(jnp.asarray(vs)).final_pose)


# ------------------------------------------------------------------ the union boundary
def test_union_loops():
    halves = [[(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)], [(0.1, 0), (0.2, 0), (0.2, 0.1), (0.1, 0.1)]]
    (loop,) = union_loops([np.array(h, float) for h in halves])
    assert sorted(map(tuple, np.round(loop, 12))) == [(0, 0), (0, 0.1), (0.2, 0), (0.2, 0.1)]
    # A T-junction: one big square beside two small ones; the shared edge splits.
    t = [[(0, 0), (1, 0), (1, 2), (0, 2)], [(1, 0), (2, 0), (2, 1), (1, 1)], [(1, 1), (2, 1), (2, 2), (1, 2)]]
    (loop,) = union_loops([np.array(p, float) for p in t])
    d1, d2 = loop[2] - loop[0], loop[3] - loop[1]
    assert len(loop) == 4 and np.isclose(abs(d1[0] * d2[1] - d1[1] * d2[0]) / 2, 4.0)
    # An annulus as Body.annulus builds it: trapezoids between two 64-gons.
    t = 2 * np.pi * np.arange(64) / 64
    ring_o, ring_i = 0.07 * np.stack([np.cos(t), np.sin(t)], 1), 0.03 * np.stack([np.cos(t), np.sin(t)], 1)
    nxt = np.roll(np.arange(64), -1)
    trapezoids = [np.array([ring_i[k], ring_o[k], ring_o[nxt[k]], ring_i[nxt[k]]]) for k in range(64)]
    outer, inner = build_boundary(trapezoids).loops
    area = [
        0.5 * np.sum(lp[:, 0] * np.roll(lp[:, 1], -1) - np.roll(lp[:, 0], -1) * lp[:, 1])
        for lp in (outer, inner)
    ]
    assert len(outer) == len(inner) == 64 and area[0] > 0 > area[1]  # material on the left of both
    np.testing.assert_allclose(np.linalg.norm(outer, axis=1), 0.07)
    np.testing.assert_allclose(np.linalg.norm(inner, axis=1), 0.03)


# --------------------------------------------------- strikes of given velocities (no ODE)
@pytest.fixture(scope="module", params=["rectangle", "L"])
def strikes_of_random_velocities(request, rect):
    """400 random velocities struck on a body by a frictionless and a mu_s = 0.4 striker."""
    body = rect if request.param == "rectangle" else sj.Body.polygon(L_SHAPE, RHO, MU, G)
    boundary = sj.strike_boundary(body)
    vs = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (400, 3))) * np.array([1.0, 1.0, 8.0])
    vs[0] = (0.0, 0.0, 5.0)  # a pure spin
    start = np.array([0.1, 0.2, -0.7])
    batch = jax.jit(jax.vmap(lambda v, mu: sj.strike_for_velocity(body, boundary, v, start, mu), (0, None)))
    return body, boundary, vs, start, {mu: batch(vs, mu) for mu in (0.0, 0.4)}


@pytest.mark.parametrize("mu_s", [0.0, 0.4])
def test_strike_geometry(mu_s, strikes_of_random_velocities):
    """Random velocities: every strike with a contact reproduces the velocity, lies on the
    boundary, pushes inward, and has the widest margin of all edge crossings (brute force);
    the line misses the body exactly when |d| exceeds the body's extent across u."""
    body, boundary, vs, start, by_mu = strikes_of_random_velocities
    strikes = jax.tree_util.tree_map(np.asarray, by_mu[mu_s])
    outline = np.asarray(body.outlines[0])
    edges = np.stack([np.asarray(boundary.starts), np.asarray(boundary.ends)], axis=1)
    status = np.asarray(strikes.status)
    assert status[0] == sj.StrikeStatus.PURE_SPIN and not bool(strikes.feasible[0])
    m, inertia, alpha = float(body.mass), float(body.inertia), np.arctan(mu_s)
    seen = set()
    for k in range(1, len(vs)):
        s = jax.tree_util.tree_map(lambda x: x[k], strikes)
        vb = rot(start[2]).T @ vs[k, :2]
        u = vb / np.linalg.norm(vb)
        d = inertia * vs[k, 2] / (m * np.linalg.norm(vb))
        proj = outline[:, 0] * u[1] - outline[:, 1] * u[0]
        seen.add(int(status[k]))
        if not proj.min() <= d <= proj.max():
            assert status[k] == sj.StrikeStatus.OUT_OF_REACH
            continue
        assert status[k] in (sj.StrikeStatus.FEASIBLE, sj.StrikeStatus.OUTSIDE_CONE)
        check_reproduces(body, s, vs[k], start)
        assert edge_distance(outline, np.asarray(s.point)) < 1e-12
        # Brute force over the edges crossed away from vertices: margin = alpha - angle(u, n_in).
        best = -np.inf
        for a, b in zip(outline, np.roll(outline, -1, axis=0), strict=True):
            e = b - a
            den = e[0] * u[1] - e[1] * u[0]
            t = (d - (a[0] * u[1] - a[1] * u[0])) / den if den != 0 else -1
            n_in = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            if 1e-6 < t * np.linalg.norm(e) and (1 - t) * np.linalg.norm(e) > 1e-6 and u @ n_in > 0:
                best = max(best, alpha - np.arccos(np.clip(u @ n_in, -1, 1)))
        assert float(s.margin) >= best - 1e-12
        assert bool(s.feasible) == (float(s.margin) >= -1e-6)
        if int(s.feature[0]) == 0:  # an edge: the margin is alpha minus the angle to its normal
            e = edges[int(s.feature[1]), 1] - edges[int(s.feature[1]), 0]
            n_in = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            np.testing.assert_allclose(
                float(s.margin), alpha - np.arccos(np.clip(u @ n_in, -1, 1)), atol=1e-12
            )
    assert {int(sj.StrikeStatus.OUT_OF_REACH), int(sj.StrikeStatus.OUTSIDE_CONE)} <= seen
    assert (int(sj.StrikeStatus.FEASIBLE) in seen) == (mu_s > 0)


def test_vertex_cone(rect):
    """Along the diagonal through the COM the line meets two corners: a frictionless striker
    can push at a corner anywhere within the corner's normal cone (here 26.6 deg off its
    bisector, inside the 45 deg half-width)."""
    v = np.array([0.2, 0.1, 0.0]) * 5
    s = sj.strike_for_velocity(rect, sj.strike_boundary(rect), v, np.zeros(3), 0.0)
    assert bool(s.feasible) and s.feature_name == ("vertex", 0)
    np.testing.assert_allclose(np.asarray(s.point), [-0.1, -0.05], atol=1e-15)
    np.testing.assert_allclose(float(s.margin), np.pi / 4 - abs(np.arctan2(1, 2) - np.pi / 4), atol=1e-12)
    # Drawn with the body at a pose: the arrow ends at the posed contact, along the posed impulse.
    from matplotlib.figure import Figure

    from slidejax import plot

    ax = Figure().add_subplot()
    pose = np.array([1.0, 2.0, np.pi / 2])
    plot.draw_strike(ax, rect, s, pose, length=0.1)
    (arrow,) = ax.texts
    np.testing.assert_allclose(arrow.xy, [1.05, 1.9], atol=1e-12)  # (-0.1, -0.05) turned by 90 deg
    shaft = np.subtract(arrow.xy, arrow.xyann)
    np.testing.assert_allclose(shaft, 0.1 * np.array([-1, 2]) / np.sqrt(5), atol=1e-12)
    with pytest.raises(ValueError, match="no contact point"):
        plot.draw_strike(ax, rect, sj.strike_for_velocity(rect, sj.strike_boundary(rect), (0.0, 0.0, 5.0)))


# ------------------------------------------------------------------ through the planner
def test_plan_strike_exact(rect, goals):
    """A goal made by a known strike 10 deg off the normal: a striker with mu_s = 0.3
    (cone 16.7 deg) finds that strike back; a frictionless one misses the cone by 10 deg."""
    vs, poses = goals
    sp = sj.plan_strike(rect, poses[1], START, striker_friction=0.3, guess=1.1 * vs[1])
    assert bool(sp.plan.converged) and bool(sp.feasible), sp.reason
    assert sp.strike.feature_name == ("edge", 3) and sp.reason.startswith("feasible")
    check_reproduces(rect, sp.strike, np.asarray(sp.plan.velocity), START)
    np.testing.assert_allclose(np.asarray(sp.strike.point), CONTACT, atol=1e-5)
    np.testing.assert_allclose(float(sp.strike.angle), np.radians(10), atol=1e-5)
    np.testing.assert_allclose(float(sp.strike.magnitude), float(rect.mass) * SPEED, rtol=1e-5)
    assert float(sp.pose_error) <= 1e-6
    sp0 = sj.plan_strike(rect, poses[1], START, striker_friction=0.0, guess=1.1 * vs[1])
    assert not bool(sp0.feasible) and int(sp0.strike.status) == sj.StrikeStatus.OUTSIDE_CONE
    np.testing.assert_allclose(float(sp0.strike.margin), -np.radians(10), atol=1e-5)
    assert "widest margin -10 deg" in sp0.reason and "striker_friction >= 0.176" in sp0.reason
    assert np.isinf(float(sp0.pose_error))


@pytest.mark.parametrize(
    "goal, guess, status, words",
    [
        ((0.0, 0.0, 1.0), (0.0, 0.0, 10.0), sj.StrikeStatus.PURE_SPIN, "pure spin"),
        (
            (0.05, 0.0, 3.0),
            (0.3, 0.0, 20.0),
            sj.StrikeStatus.OUT_OF_REACH,
            "spin too high for this shape: |d| =",
        ),
    ],
)
def test_plan_strike_infeasible(rect, goal, guess, status, words):
    sp = sj.plan_strike(rect, goal, striker_friction=0.0, guess=guess)
    assert bool(sp.plan.converged)
    assert int(sp.strike.status) == status and not bool(sp.feasible)
    assert words in sp.reason


def test_nearest_reaches_reachable_goal(rect, goals):
    vs, poses = goals
    sp = sj.plan_strike(rect, poses[0], START, nearest=True, starts=4, guess=1.1 * vs[0])
    assert bool(sp.feasible) and float(sp.pose_error) < 1e-6, sp.reason
    np.testing.assert_allclose(np.asarray(sp.strike.point), CONTACT, atol=1e-6)
    check_reproduces(rect, sp.strike, np.asarray(sp.velocity), START)
    assert abs(float(sp.strike.angle)) < 1e-12  # frictionless: along the normal by construction


def test_nearest_unreachable_goal(rect, sim):
    """Much spin, little travel: no frictionless strike gets there. The nearest one lands
    where the simulator says, inside the cone, with a clearly positive error."""
    goal = np.array([0.6, -0.1, 3.0])
    sp = sj.plan_strike(
        rect, goal, START, nearest=True, starts=4, search_iterations=20, guess=(1.0, 0.0, 20.0)
    )
    assert bool(sp.feasible) and float(sp.pose_error) > 1e-2
    assert float(sp.strike.margin) >= 0
    landed = np.asarray(sim(jnp.stack([sp.velocity, sp.velocity])).final_pose[0])
    np.testing.assert_allclose(landed, np.asarray(sp.final_pose), atol=1e-9)
    np.testing.assert_allclose(float(sp.pose_error), np.max(np.abs(landed - goal)), atol=1e-9)
    check_reproduces(rect, sp.strike, np.asarray(sp.velocity), START)


def test_bad_input(rect):
    for kwargs, match in [
        (dict(striker_friction=-0.1), "striker_friction must be a finite number >= 0"),
        (dict(striker_friction=float("nan")), "striker_friction"),
        (dict(starts=0, nearest=True), "starts and search_iterations must be >= 1"),
        (dict(angle_tol=-1.0), "angle_tol"),
    ]:
        with pytest.raises(ValueError, match=match):
            sj.plan_strike(rect, (0.5, 0.1, 0.2), **kwargs)
