"""Bodies on discrete supports (Body.points): statics, the regularised Coulomb law at the
feet, closed-form sliding, and bounded work through stick-slip."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import slidejax as sj

MU, G = 0.5, 9.81
TRIPOD = np.array([(0.0, 0.0), (0.3, 0.0), (0.1, 0.25)])
LOADS = np.array([0.3, 0.3, 0.4])
MASS, INERTIA = 2.0, 0.03
TRANSLATION = (0.8, -0.3, 0.0)
SPINS = [(0.5, 0.2, 8.0), (0.2, -0.1, -15.0)]  # rotation-heavy: the centre of rotation meets feet
GOAL = (0.3, 0.1, 2.0)
GUESS = (1.3, 0.35, 12.7)  # rough; the plan converges from it


@pytest.fixture(scope="module")
def tripod():
    return sj.Body.points(TRIPOD, LOADS, MASS, INERTIA, MU, G)


@pytest.fixture(scope="module")
def runs(tripod):
    """One plan, then one batched simulation of the plan and the test velocities."""
    p = sj.plan(tripod, GOAL, guess=GUESS)
    sim = eqx.filter_jit(jax.vmap(lambda v: sj.simulate(tripod, v)))
    vs = jnp.array([TRANSLATION, *SPINS, p.velocity])
    return p, sim(vs)


def test_statics(tripod):
    """COM = load-weighted centroid; loads from a COM are its barycentric coordinates."""
    np.testing.assert_allclose(np.asarray(tripod.com), LOADS @ TRIPOD, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(tripod.node_mass), MASS * LOADS, rtol=1e-15)
    np.testing.assert_allclose(float(tripod.inertia), INERTIA)
    com = np.array([0.12, 0.08])
    b = sj.Body.points(TRIPOD, com=com, mass=MASS)
    bary = np.linalg.solve(np.vstack([TRIPOD.T, np.ones(3)]), np.append(com, 1.0))
    np.testing.assert_allclose(np.asarray(b.node_mass) / MASS, bary, rtol=1e-12)
    # Default inertia: the mass lumped at the feet.
    np.testing.assert_allclose(
        float(b.inertia), MASS * bary @ np.sum((TRIPOD - com) ** 2, axis=1), rtol=1e-12
    )
    # Default outline: the supports' hull; equal loads without com or loads.
    np.testing.assert_allclose(float(tripod.area), 0.5 * 0.3 * 0.25, rtol=1e-12)
    chair = sj.Body.points([(0, 0), (0.4, 0), (0.4, 0.4), (0, 0.4)], mass=5.0, inertia=0.2)
    np.testing.assert_allclose(np.asarray(chair.com), [0.2, 0.2], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(chair.node_mass), 1.25, rtol=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(points=[(0, 0)], loads=[1.0]), "at least 2 supports"),
        (dict(points=[(0, 0), (0, 0), (1, 0)]), "same point"),
        (dict(points=TRIPOD, loads=[0.3, 0.3, 0.3]), "must sum to 1"),
        (dict(points=TRIPOD, loads=[5.886, 5.886, 7.848]), "divide them by m g"),
        (dict(points=TRIPOD, loads=[0.5, 0.6, -0.1]), "> 0"),
        (dict(points=TRIPOD, loads=[0.5, 0.5]), "one entry per support"),
        (dict(points=TRIPOD, loads=LOADS, com=(0.0, 0.0)), "load-weighted centroid"),
        (dict(points=TRIPOD, com=(0.5, 0.5)), "would tip"),
        (dict(points=[(0, 0), (1, 0), (1, 1), (0, 1)], com=(0.5, 0.5)), "statically indeterminate"),
        (dict(points=TRIPOD, mass=-1.0), "mass must be > 0"),
        (dict(points=TRIPOD, inertia=0.0), "inertia must be > 0"),
        (dict(points=TRIPOD, friction=sj.GaussQuadrature()), "PointSupports"),
        (dict(points=[[0, 0, 0], [1, 1, 1]]), "shape"),
    ],
)
def test_invalid(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sj.Body.points(**kwargs)
    with pytest.raises(ValueError, match="smoothing must be > 0"):
        sj.PointSupports(0.0)


def coulomb(points_b, node_mass, v, w, theta, skip=None):
    """Exact Coulomb sum over the feet, world frame (NumPy, independent of slidejax)."""
    c, s = np.cos(theta), np.sin(theta)
    r = points_b @ np.array([[c, s], [-s, c]])  # body -> world
    vi = np.asarray(v)[None, :] + w * np.stack([-r[:, 1], r[:, 0]], axis=1)
    f = np.zeros(3)
    for i in range(len(r)):
        if i == skip:
            continue
        fi = -MU * G * node_mass[i] * vi[i] / np.linalg.norm(vi[i])
        f += [fi[0], fi[1], r[i, 0] * fi[1] - r[i, 1] * fi[0]]
    return f


def test_friction_is_coulomb_away_from_sticking(tripod):
    """Feet sliding faster than a few smoothing * speed feel exact Coulomb friction; a foot at
    the centre of rotation feels none (its static force is what the others leave)."""
    nodes, nm = np.asarray(tripod.nodes), np.asarray(tripod.node_mass)
    fs = MU * G * MASS
    cases = [((0.4, -0.2), 3.0, 0.3, None), ((1.0, 0.5), -20.0, -1.2, None), ((0.3, 0.0), 0.0, 0.4, None)]
    for k, w in enumerate((5.0, -8.0)):  # rotation about foot k, world frame at theta
        th = 0.7
        c, s = np.cos(th), np.sin(th)
        rk = np.array([[c, -s], [s, c]]) @ nodes[k]
        cases.append(((w * rk[1], -w * rk[0]), w, th, k))
    for v, w, th, skip in cases:
        got = np.asarray(sj.friction(tripod, jnp.array([*v, w]), th))
        want = coulomb(nodes, nm, v, w, th, skip)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * fs)


def test_translation_closed_form(runs):
    """w = 0 stays 0 (sum m_i r_i = 0), and v stops after v^2/(2 mu g) in time v/(mu g)."""
    _, traj = runs
    v = np.array(TRANSLATION[:2])
    speed = np.linalg.norm(v)
    d = speed**2 / (2 * MU * G)
    stop_slack = sj.SolverSettings().stop_speed ** 2 / (2 * MU * G)  # the stop threshold's share
    np.testing.assert_allclose(
        np.asarray(traj.final_pose[0, :2]), d * v / speed, rtol=0, atol=stop_slack + 1e-9
    )
    assert abs(float(traj.final_pose[0, 2])) < 1e-12
    np.testing.assert_allclose(float(traj.stop_time[0]), speed / (MU * G), rtol=2e-4)


def test_stick_slip_in_bounded_steps(runs):
    """Rotation-heavy slides, where the centre of rotation sits on a foot for a while, stop
    cleanly in a few hundred steps (about 200 and 130 at the default smoothing 0.02; the count
    grows like 1 / smoothing: 2465 and 1199 at 0.001)."""
    _, traj = runs
    assert np.all(np.asarray(traj.status) == sj.SimulationStatus.STOPPED)
    assert np.all(np.asarray(traj.steps) < 500), np.asarray(traj.steps)


def test_plan_lands(runs):
    p, traj = runs
    assert bool(p.converged), p.message
    np.testing.assert_allclose(np.asarray(traj.final_pose[-1]), GOAL, rtol=0, atol=2e-6)
    assert int(traj.steps[-1]) < 500


def test_replace_and_strike(tripod):
    """replace(mu=) keeps the supports; point bodies strike like polygons (on their outline)."""
    b = tripod.replace(mu=0.3)
    assert float(b.mu) == 0.3 and np.allclose(b.node_mass, tripod.node_mass)
    with pytest.raises(ValueError, match="no density"):
        tripod.replace(region_density=[1.0])
    v = jnp.array([1.0, 0.3, 2.0])
    s = sj.strike_for_velocity(tripod, sj.strike_boundary(tripod), v, jnp.zeros(3), 1.0)
    assert bool(s.feasible)
    np.testing.assert_allclose(np.asarray(sj.strike_velocity(tripod, s)), v, rtol=1e-12)
    with pytest.raises(ValueError, match="no outline"):
        sj.strike_boundary(sj.Body.points([(0, 0), (0.2, 0)], mass=1.0))
