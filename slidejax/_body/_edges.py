"""The boundary edges the exact friction strategies integrate over, an edge two regions share taken once.

`CentredRule` fans the body about the instantaneous centre c into the signed triangles
(c, a, b) of every region's counter-clockwise edges (a, b), each weighted by its region's
density; `EdgeIntegrals` sums a closed form over the same edges. An edge that two regions
share appears in both outlines, in opposite directions, and its two triangles are the same
with opposite signs, (c, b, a) = -(c, a, b). So it is integrated once, as region i's edge,
with the weight rho_i - rho_j: exact, and a 3 x 3 grid has 24 edges to fan instead of 36
(an annulus of n trapezoids, 3 n instead of 4 n).

The pairing is found once, in NumPy, from the concrete outlines (`edge_layout`); the body
keeps it as an int array, so that `Body.replace` (traceable) gathers the edges and their
weights from the new outlines and densities (`body_edges`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

OUTSIDE = -1  # the "region" beyond an edge of the body's outer boundary


def edge_layout(outlines, tol: float = 1e-9) -> np.ndarray:
    """(E, 4) int rows (start, end, left, right): the edge runs from vertex `start` to vertex
    `end` of the concatenated outlines, region `left` is on its left (the outline it
    belongs to) and region `right` (or `OUTSIDE`) on its right.

    Edges are matched when one runs over the other's two end points backwards, to `tol`
    times the body's size; only whole shared edges are merged (a T-junction, where one
    region's edge is split by a neighbour's vertex, is left as two edges: still exact).
    """
    polys = [np.asarray(o, dtype=np.float64) for o in outlines]
    sizes = [len(p) for p in polys]
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    start = np.concatenate([off + np.arange(n) for off, n in zip(offset, sizes, strict=True)])
    end = np.concatenate([off + np.roll(np.arange(n), -1) for off, n in zip(offset, sizes, strict=True)])
    region = np.concatenate([np.full(n, k) for k, n in enumerate(sizes)])
    v = np.concatenate(polys)
    eps = tol * (float(np.max(np.abs(v - v.mean(axis=0)))) or 1.0)
    a, b = v[start], v[end]
    twin = (np.linalg.norm(a[:, None] - b[None], axis=-1) <= eps) & (
        np.linalg.norm(b[:, None] - a[None], axis=-1) <= eps
    )
    twin &= region[:, None] != region[None, :]
    right = np.full(len(start), OUTSIDE)
    keep = np.ones(len(start), dtype=bool)
    for e in range(len(start)):
        partners = np.flatnonzero(twin[e] & keep) if keep[e] else []
        if len(partners):
            right[e] = region[partners[0]]
            keep[partners[0]] = False
    return np.stack([start, end, region, right], axis=1)[keep]


def body_edges(
    outlines: tuple[Float[Array, "k 2"], ...],
    region_density: Float[Array, " r"],
    layout: Int[Array, "e 4"],
    needed: bool = True,
) -> tuple[Float[Array, "e 2 2"], Float[Array, " e"]]:
    """The edges (E, 2, 2) of `layout` on `outlines` (any frame) and their weights (E,),
    rho_left - rho_right (rho_outside = 0). Traceable in the outlines and the densities.
    `needed` False (a strategy that reads no edges, `needs_edges`): none, (0, 2, 2) and (0,)."""
    layout = layout if needed else layout[:0]
    v = jnp.concatenate(outlines)
    edges = jnp.stack([v[layout[:, 0]], v[layout[:, 1]]], axis=1)
    beyond = jnp.where(layout[:, 3] == OUTSIDE, 0.0, region_density[jnp.maximum(layout[:, 3], 0)])
    return edges, region_density[layout[:, 2]] - beyond
