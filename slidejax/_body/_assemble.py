"""The arrays a body precomputes (node cloud, edges, mass properties; App. A, eqs. 35-42),
as traceable code, and the same code through a compiled executable kept on disk.

A new process that builds a body it built before loads the executable (`_compiled._aot`)
instead of tracing and compiling seven small programs (0.4-0.6 s of a cache-warm `plan`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._edges import body_edges
from ._mass import MASS_RULE, moments, node_cloud

# The array fields of a body that `assemble` computes; the region outlines come as a tuple.
FIELDS = (
    "mu",
    "g",
    "mass",
    "com",
    "inertia",
    "radius",
    "nodes",
    "node_mass",
    "node_smoothing2",
    "edges",
    "edge_density",
    "triangles",
    "triangle_region",
    "region_density",
    "edge_layout",
)


def assemble(
    *, triangles, triangle_region, region_density, outlines, mu, g, friction, density_fn, params, layout
) -> dict[str, Any]:
    """The body's arrays (`FIELDS` and `outlines`, in the body frame) from its triangles,
    their regions' densities (or `density_fn(x, y[, params])`), outlines and edge layout."""
    args = (triangles, triangle_region, region_density)
    rule = friction.node_rule(density_fn is not None)
    nodes, node_area, node_mass = node_cloud(*args, rule, density_fn, params)
    if density_fn is None or friction.mass_from_cloud:
        mass, com, inertia = moments(nodes, node_mass)  # exact for constant pieces
    else:
        mass, com, inertia = moments(*node_cloud(*args, MASS_RULE, density_fn, params)[::2])
    body_outlines = tuple(o - com for o in outlines)
    edges, edge_density = body_edges(body_outlines, region_density, layout, friction.needs_edges())
    radius = jnp.max(jnp.concatenate([jnp.sqrt(jnp.sum(o**2, axis=-1)) for o in body_outlines]))
    fields: dict[str, Any] = dict(
        mu=jnp.asarray(mu, dtype=mass.dtype),
        g=jnp.asarray(g, dtype=mass.dtype),
        mass=mass,
        com=com,
        inertia=inertia,
        radius=radius,
        nodes=nodes - com,
        node_mass=node_mass,
        node_smoothing2=friction.node_smoothing**2 * node_area,
        edges=edges,
        edge_density=edge_density,
        outlines=body_outlines,
        triangles=triangles,
        triangle_region=triangle_region,
        region_density=region_density,
        edge_layout=layout,
    )
    return fields


def assemble_compiled(
    *, triangles, triangle_region, region_density, outlines, mu, g, friction, layout
) -> dict[str, Any]:
    """`assemble` of concrete NumPy inputs with constant densities, through one executable
    per shape and friction strategy, loaded from the disk when compiled there before."""
    from .._compiled import _aot

    floats, ints = jax.dtypes.canonicalize_dtype(np.float64), jax.dtypes.canonicalize_dtype(np.int64)
    args = (
        np.asarray(triangles, floats),
        np.asarray(triangle_region, ints),
        np.asarray(region_density, floats),
        [np.asarray(o, floats) for o in outlines],
        np.asarray(mu, floats),
        np.asarray(g, floats),
        np.asarray(layout, ints),
    )
    names = tuple(f"outline{k}" for k in range(len(outlines)))
    inputs = ("triangles", "triangle_region", "region_density", "outlines", "mu", "g", "layout")

    def make():
        def fn(*arrays):
            given = dict(zip(inputs, arrays), outlines=tuple(arrays[3]))
            out = assemble(**given, friction=friction, density_fn=None, params=None)
            return {**{k: out[k] for k in FIELDS}, **dict(zip(names, out["outlines"]))}

        return fn

    run = _aot.compiled("assemble", make, args, FIELDS + names, _aot.describe(friction))
    out = run(*args)
    return {**{k: out[k] for k in FIELDS}, "outlines": tuple(out[k] for k in names)}
