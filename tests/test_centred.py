"""CentredRule (the default friction): accuracy against EdgeIntegrals and an independent adaptive
reference (scipy `quad` in polar coordinates about c), and derivatives against central differences.

Errors are relative to mu g m for the force and to mu g m L (L = sqrt(I/m)) for the torque.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from centred_reference import polar_integrals
from conftest import L_SHAPE, MU, PENTAGON, RHO, TRIANGLE, UNEVEN, G

import slidejax as sj


def smooth_rho(x, y, np=jnp):
    """A polynomial times a trigonometric factor (as-given coordinates), the issue's example."""
    return 200.0 * (1.0 + 3.0 * x + 2.0 * y**2 + 0.5 * np.sin(20.0 * x))


def make(kind, friction=None):
    if kind == "triangle":
        return sj.Body.polygon(TRIANGLE, RHO, MU, G, friction)
    if kind == "uneven":
        return sj.Body.regions(UNEVEN, MU, G, friction)
    if kind == "L":
        return sj.Body.polygon(L_SHAPE, RHO, MU, G, friction)
    return sj.Body.polygon(PENTAGON, smooth_rho, MU, G, friction)


def velocity_about(c, w, theta=0.0):
    """World-frame velocity at orientation theta whose instantaneous centre is c (body frame)."""
    vb = np.array([w * c[1], -w * c[0]])
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return np.array([*(rot @ vb), w])


def errors(body, a, b):
    """max relative force and torque error between friction rows a and b."""
    fs = float(body.mu * body.g * body.mass)
    ts = fs * float(body.radius_of_gyration)
    return max(np.abs(a[..., :2] - b[..., :2]).max() / fs, np.abs(a[..., 2] - b[..., 2]).max() / ts)


def centres(body, rng, n=12):
    """Instantaneous centres (body frame) by where they sit: inside, 1e-12..1e-2 radii from an
    edge line (both sides), exactly on edge lines (inside and beyond the edge), on the
    vertices, outside (1-6 radii) and beyond the switch."""
    edges = np.asarray(body.edges)
    r = float(body.radius)
    com_box = np.concatenate([np.asarray(o) for o in body.outlines])
    lo, hi = com_box.min(0), com_box.max(0)
    k = rng.integers(len(edges), size=n)
    d = edges[k, 1] - edges[k, 0]
    nrm = np.stack([d[:, 1], -d[:, 0]], 1) / np.linalg.norm(d, axis=1)[:, None]
    s = rng.uniform(-0.3, 1.3, n)[:, None]
    h = 10.0 ** rng.uniform(-12, -2, n)[:, None] * r * rng.choice([-1.0, 1.0], (n, 1))
    ang = rng.uniform(0, 2 * np.pi, n)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    return {
        "inside": rng.uniform(lo, hi, (n, 2)),  # the box: mostly inside, some outside
        "near-edge": edges[k, 0] + s * d + h * nrm,
        "on-edge": edges[k, 0] + s * d,
        "vertex": edges[:, 0],
        "outside": rng.uniform(1.0, 6.0, (n, 1)) * r * ring,
        "beyond-switch": rng.uniform(8.5, 40.0, (n, 1)) * r * ring,
    }


@pytest.fixture(scope="module")
def friction_rows():
    """friction(body, v, theta) vmapped, compiled once per body."""
    return jax.jit(jax.vmap(sj.friction, in_axes=(None, 0, 0)))


@pytest.mark.parametrize("kind", ["triangle", "uneven", "L"])
def test_constant_density_matches_edge_integrals(kind, friction_rows):
    """Constant and piecewise-constant density: the default rule equals the closed form to 1e-10,
    with c inside, 1e-12..1e-2 radii from an edge line, on edge lines and vertices, outside."""
    body, exact = make(kind), make(kind, sj.EdgeIntegrals(fallback_order=8))
    assert isinstance(body.friction, sj.CentredRule)  # the default
    rng = np.random.default_rng(3)
    groups = centres(body, rng)
    cs = np.concatenate(list(groups.values()))  # one call (one compile) for all
    w = rng.choice([-1.0, 1.0], len(cs)) * rng.uniform(0.5, 8.0, len(cs))
    th = rng.uniform(-3, 3, len(cs))
    v = jnp.asarray(np.stack([velocity_about(c, wi, t) for c, wi, t in zip(cs, w, th)]))
    a, b = np.asarray(friction_rows(body, v, th)), np.asarray(friction_rows(exact, v, th))
    assert np.all(np.isfinite(a))
    start = 0
    for where, group in groups.items():
        rows = slice(start, start + len(group))
        assert errors(body, a[rows], b[rows]) <= 1e-10, where
        start += len(group)


def _reference(body, c, rho=None):
    """(F_b, T) from the scipy polar reference: F = -mu g sign(w) z x G, T = -mu g (D + c.G), w > 0."""
    regions = [(np.asarray(o), float(d)) for o, d in zip(body.outlines, body.region_density)]
    com = np.asarray(body.com)
    f = None if rho is None else (lambda x, y: rho(x + com[0], y + com[1], np))
    g, d = polar_integrals(regions, np.asarray(c, dtype=float), f)
    k = -float(body.mu * body.g)
    return np.array([-k * g[1], k * g[0], k * (d + np.dot(c, g))])


def _reference_centres(body):
    o = np.asarray(body.outlines[0])
    e0 = o[1] - o[0]
    n0 = np.array([e0[1], -e0[0]]) / np.linalg.norm(e0)
    return {
        "inside": 0.3 * o[0] + 0.3 * o[1] + 0.4 * o[2],
        "edge-1e-12-outside": o[0] + 0.4 * e0 + 1e-12 * float(body.radius) * n0,
        "edge-1e-2-inside": o[0] + 0.6 * e0 - 1e-2 * float(body.radius) * n0,
        "on-edge": o[0] + 0.3 * e0,
        "vertex": o[1],
        "outside": -1.6 * float(body.radius) * o[2] / np.linalg.norm(o[2]),
        "beyond-switch": 3.0 * float(body.radius) * o[0] / np.linalg.norm(o[0]),
    }


@pytest.mark.parametrize("kind, tol", [("triangle", 1e-10), ("uneven", 1e-10), ("smooth", 1e-7)])
def test_matches_adaptive_polar_reference(kind, tol, friction_rows):
    """Against scipy quad in polar coordinates about c: 1e-10 for constant and piecewise-constant
    density, 1e-7 for the smooth rho (polynomial x sin), c inside, near and on an edge, on a
    vertex, outside near the body (the fan) and farther (the body-fixed cloud)."""
    body = make(kind)
    cs = _reference_centres(body)
    if kind == "uneven":
        cs["on-interface"] = np.array([0.1, 0.04]) - np.asarray(body.com)  # on the shared edge
    if kind != "smooth":
        cs.pop("beyond-switch")  # the cloud is exact there for constant pieces (first test)
    v = jnp.asarray(np.stack([velocity_about(c, 3.0) for c in cs.values()]))
    ours = np.asarray(friction_rows(body, v, jnp.zeros(len(cs))))
    for (where, c), row in zip(cs.items(), ours):
        ref = _reference(body, c, smooth_rho if kind == "smooth" else None)
        assert errors(body, row, ref) <= tol, where


def test_switch_is_continuous(friction_rows):
    """Across |c| = switch radii the fan and the body-fixed cloud agree (the jump, measured in
    benchmarks/friction_accuracy.py, is ~1e-13 for constant pieces and ~1e-11 for the smooth rho)."""
    for kind, tol in (("triangle", 1e-11), ("smooth", 1e-9)):
        body = make(kind)
        rule = body.friction
        switch = rule.switch if kind == "triangle" else rule.smooth_switch
        ang = np.linspace(0, 2 * np.pi, 9)[:-1]
        ring = np.stack([np.cos(ang), np.sin(ang)], 1) * switch * float(body.radius)
        v_in = np.stack([velocity_about(c * (1 - 1e-12), 2.0) for c in ring])
        v_out = np.stack([velocity_about(c * (1 + 1e-12), 2.0) for c in ring])
        a = np.asarray(friction_rows(body, jnp.asarray(v_in), jnp.zeros(8)))
        b = np.asarray(friction_rows(body, jnp.asarray(v_out), jnp.zeros(8)))
        assert errors(body, a, b) <= tol, kind
