"""The cheaper exact friction of region bodies: shared edges fanned once, the symmetric far rule.

References: the fan of every region's own outline with its own density (the construction
before the edges were merged, and the definition: the body's integrals are the regions'
sums), the closed-form `EdgeIntegrals`, exact monomial moments and a converged body-fixed
cloud (GaussQuadrature of order 12 on 4 sub-triangles).
"""

from math import factorial
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import slidejax as sj
from slidejax._body._edges import OUTSIDE, edge_layout
from slidejax._body._quadrature import triangle_rule
from slidejax._friction._centred import fan_integrals
from slidejax._friction._edges import _edge_integrals
from slidejax._friction._gauss import node_sum

RHO = 200.0 * (1.0 + 0.3 * np.arange(9).reshape(3, 3) / 8.0)


@pytest.fixture(scope="module")
def bodies():
    t_junction = [  # the top two squares' shared vertex splits the bottom region's top edge
        ([(0.0, 0.0), (0.2, 0.0), (0.2, 0.1), (0.0, 0.1)], 100.0),
        ([(0.0, 0.1), (0.1, 0.1), (0.1, 0.2), (0.0, 0.2)], 300.0),
        ([(0.1, 0.1), (0.2, 0.1), (0.2, 0.2), (0.1, 0.2)], 250.0),
    ]
    return {
        "grid": sj.Body.grid((0.2, 0.1), 3, 3, RHO, 0.5, 9.8),
        "annulus": sj.Body.annulus(0.05, 0.1, 8),
        "t_junction": sj.Body.regions(t_junction, 0.5, 9.8),
    }


def per_region(body, density=None):
    """Every region's own counter-clockwise edges with its density (body frame)."""
    rho = body.region_density if density is None else density
    edges = jnp.concatenate([jnp.stack([o, jnp.roll(o, -1, axis=0)], axis=1) for o in body.outlines])
    weight = jnp.concatenate([jnp.full(len(o), rho[k]) for k, o in enumerate(body.outlines)])
    return edges, weight


def edge_body(edges, weight):
    """What `fan_integrals` reads of a body of constant pieces."""
    return SimpleNamespace(edges=edges, edge_density=weight, density_fn=None)


def centres(body, rng, n=24):
    """Centres inside, near the grid lines (1e-9 radii off them) and outside (up to 4 radii)."""
    r = float(body.radius)
    c = rng.uniform(-1.2, 1.2, (n, 2)) * r
    k = rng.integers(body.edges.shape[0], size=n // 3)
    a, b = np.asarray(body.edges[k, 0]), np.asarray(body.edges[k, 1])
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    c[: n // 3] = a + rng.uniform(0.1, 0.9, (n // 3, 1)) * (b - a) + 1e-9 * r * np.c_[d[:, 1], -d[:, 0]]
    ang = rng.uniform(0, 2 * np.pi, n // 3)
    c[-(n // 3) :] = rng.uniform(1.5, 4.0, (n // 3, 1)) * r * np.c_[np.cos(ang), np.sin(ang)]
    return jnp.asarray(c)


@jax.jit
def integrals(edges, weight, c):
    """The fan's (G, D) rows at centres c, and their derivatives in c."""

    def f(x):
        g, d = fan_integrals(edge_body(edges, weight), x, 20, 10)
        return jnp.concatenate([g, d[None]])

    return jax.vmap(f)(c), jax.vmap(jax.jacfwd(f))(c)


@pytest.mark.parametrize("name, edges", [("grid", 24), ("annulus", 24), ("t_junction", 11)])
def test_shared_edges_fanned_once_agree_with_each_region_fanned(bodies, name, edges):
    body = bodies[name]
    assert body.edges.shape[0] == edges  # 36, 32 and 12 edges per region
    c = centres(body, np.random.default_rng(3))
    (val, jac), (ref_val, ref_jac) = (
        integrals(body.edges, body.edge_density, c),
        integrals(*per_region(body), c),
    )
    m, r = float(body.mass), float(body.radius)
    scale = np.array([m, m, m * r])  # G ~ m, D ~ m |c|
    np.testing.assert_allclose(val / scale, ref_val / scale, rtol=0, atol=1e-13)
    np.testing.assert_allclose(jac / (m / r), ref_jac / (m / r), rtol=0, atol=1e-12)
    # The closed form on the merged edges is the same integral.
    closed = jax.jit(jax.vmap(_edge_integrals, in_axes=(None, None, 0)))(body.edges, body.edge_density, c)
    np.testing.assert_allclose(val / scale, np.c_[closed[0], closed[1]] / scale, rtol=0, atol=1e-12)


def test_merged_edge_weights_are_density_differences_and_differentiate(bodies):
    body = bodies["grid"]
    layout = np.asarray(body.edge_layout)
    inner = layout[:, 3] != OUTSIDE
    assert inner.sum() == 12 and (~inner).sum() == 12
    rho = np.asarray(body.region_density)
    beyond = np.where(inner, rho[np.maximum(layout[:, 3], 0)], 0.0)
    np.testing.assert_allclose(np.asarray(body.edge_density), rho[layout[:, 2]] - beyond, rtol=1e-15)
    # The integrals are linear in the densities: d/d rho_k is the fan of region k alone, unit density.
    c = jnp.array([0.013, -0.021])

    def merged(r):
        b = body.replace(region_density=r)
        g, d = fan_integrals(b, c + body.com - b.com, 20, 10)  # the same as-given centre
        return jnp.concatenate([g, d[None]])

    @jax.jit
    @jax.vmap
    def alone(unit):
        g, d = fan_integrals(edge_body(*per_region(body, unit)), c, 20, 10)
        return jnp.concatenate([g, d[None]])

    jac = jax.jit(jax.jacrev(merged))(body.region_density)
    np.testing.assert_allclose(jac, alone(jnp.eye(9)).T, rtol=0, atol=1e-14)


def test_edge_layout_of_separate_and_reversed_outlines():
    square = np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    apart = edge_layout([square, square + 2.0])
    assert len(apart) == 8 and np.all(apart[:, 3] == OUTSIDE)
    touching = edge_layout([square, square + [1.0, 0.0]])
    assert len(touching) == 7
    (row,) = touching[touching[:, 3] != OUTSIDE]
    assert tuple(row[2:]) == (0, 1)  # the first square's right edge, the second square beyond


def test_symmetric_degree8_rule_is_exact_and_positive():
    bary, frac = triangle_rule(5, 1, True)
    assert len(frac) == 16 and np.all(frac > 0) and np.all(bary > 0)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    x, y = bary[:, 1], bary[:, 2]
    for p in range(9):
        for q in range(9 - p):
            exact = 2.0 * factorial(p) * factorial(q) / factorial(p + q + 2)  # mean over the triangle
            assert abs(np.sum(frac * x**p * y**q) - exact) < 2e-16, (p, q)
    assert len(triangle_rule(5, 1)[1]) == 25  # GaussQuadrature's cloud stays the collapsed rule


@pytest.mark.parametrize("shape", ["triangle", "pentagon"])
def test_far_cloud_meets_a_converged_cloud_at_the_switch(shape):
    a = np.pi / 6
    vertices = {
        "triangle": [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(a), 0.17 * np.sin(a))],
        "pentagon": [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)],
    }[shape]
    body = sj.Body.polygon(vertices, 200.0, 0.5, 9.8)
    ref = body.with_friction(sj.GaussQuadrature(order=12, subdivisions=2, smoothing=0.0))
    assert body.nodes.shape[0] == 16 * (len(vertices) - 2)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    switch = body.friction.switch * float(body.radius)
    c = np.c_[np.cos(ang), np.sin(ang)] * switch * 1.0000001  # just beyond: the cloud's side
    vb = jnp.asarray(np.c_[c[:, 1], -c[:, 0]])

    @jax.jit
    def rows(body, ref):
        def one(v):
            w = jnp.ones(())
            out = (body.friction.body_frame(body, v, w), node_sum(ref, v, w))
            out += (sj.CentredRule(switch=1e9).body_frame(body, v, w),)  # the fan's side of the switch
            return [jnp.r_[f, t] for f, t in out]

        return jax.vmap(one)(vb)

    got, want, fan = rows(body, ref)
    force, torque = float(body.mu * body.g * body.mass), float(body.mu * body.g * body.mass)
    torque *= float(body.radius_of_gyration)
    for other in (want, fan):
        assert np.abs(got[:, :2] - other[:, :2]).max() / force < 1.5e-12
        assert np.abs(got[:, 2] - other[:, 2]).max() / torque < 1.5e-12
