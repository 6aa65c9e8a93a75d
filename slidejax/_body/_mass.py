"""Node clouds and mass properties (App. A, eqs. 35-42), as traceable array code.

A node cloud is a triangle rule (`_quadrature.triangle_rule`) placed on every triangle of
the body's triangulation, each node carrying area * rho. The same code gives the friction
strategies' body-fixed clouds and, at a higher order, the mass properties of a density
function (`MASS_RULE`), so that those are exact whatever cloud the friction uses.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._quadrature import triangle_rule

# Gauss order 10 on each of 16 sub-triangles: degree 18 on pieces a quarter the size of the
# triangle, so rho(x, y) = 200 (1 + 3x + 2y^2 + 0.5 sin 20x) on the paper's 0.2 m bodies has
# mass, COM and inertia to 1e-15 relative (tests/test_body.py checks 1e-12 against scipy).
MASS_RULE = (10, 4)


def node_cloud(
    triangles: Float[Array, "t 3 2"],
    triangle_region: Int[Array, " t"],
    region_density: Float[Array, " r"],
    rule: tuple[int, ...],
    density_fn,
    density_params,
):
    """Nodes (as-given frame), their areas and their masses for `rule` (`triangle_rule`).

    **Arguments:** the body's triangles with the region of each, the regions' densities
    (a factor of the density function when there is one), `rule` = (order, subdivisions[, symmetric])
    and the density function with its parameters (None: constant per region).

    **Returns:** (nodes (N, 2), node_area (N,), node_mass (N,)).
    """
    bary, frac = triangle_rule(*rule)
    p = triangles
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * jnp.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])  # |J| of eq. (44) is area/2
    nodes = jnp.einsum("md,tdk->tmk", jnp.asarray(bary), p).reshape(-1, 2)
    node_area = (area[:, None] * jnp.asarray(frac)[None, :]).reshape(-1)
    rho = jnp.repeat(region_density[triangle_region], len(frac))
    if density_fn is not None:
        args = () if density_params is None else (density_params,)
        rho = rho * jnp.broadcast_to(density_fn(nodes[:, 0], nodes[:, 1], *args), rho.shape)
    return nodes, node_area, node_area * rho


def moments(nodes: Float[Array, "n 2"], node_mass: Float[Array, " n"]):
    """(mass, COM (2,), inertia about the COM) of point masses, eqs. (35)-(42)."""
    mass = jnp.sum(node_mass)  # eq. (35)
    com = jnp.sum(node_mass[:, None] * nodes, axis=0) / mass  # eqs. (36)-(38)
    inertia = jnp.sum(node_mass * jnp.sum((nodes - com) ** 2, axis=-1))  # eqs. (39)-(42)
    return mass, com, inertia
