"""The body's outer boundary, where a striker can touch it: the union outline of its regions.

A body made of density regions is bounded by the union of their outlines: an edge two
regions share (in opposite directions) is interior and drops out; what is left forms closed
loops with the material on the left (counter-clockwise outside, clockwise around holes,
which a striker can reach from above). Built once, in NumPy, from concrete outlines; the
result is a `Boundary` of arrays that the traced strike code indexes.

Numbering, used by `Strike.feature`: the loops are concatenated; edge i runs from vertex i
(`Boundary.starts[i]`) to the next vertex of its loop (`Boundary.ends[i]`), and vertex i is
the start of edge i. For a single polygon that is its counter-clockwise vertex order
(`body.outlines[0]`).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def union_loops(outlines, tol: float = 1e-9) -> list[np.ndarray]:
    """Vertex loops (k, 2) of the union of non-overlapping CCW polygons.

    Edges are split where another outline's vertex lies on them (T-junctions), pieces met
    in both directions are interior and removed, and collinear neighbours are merged.
    """
    polys = [np.asarray(o, dtype=np.float64) for o in outlines]
    allv = np.concatenate(polys)
    scale = float(np.max(np.abs(allv - allv.mean(axis=0)))) or 1.0
    eps = tol * scale
    pieces = []
    for p in polys:
        for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
            e = b - a
            ee = float(e @ e)
            t = ((allv - a) @ e) / ee
            off = np.abs(_cross(e, allv - a)) / np.sqrt(ee)
            inner = np.sort(np.unique(t[(off <= eps) & (t > eps) & (t < 1 - eps)]))
            knots = np.concatenate([[0.0], inner, [1.0]])
            pts = a + knots[:, None] * e
            pieces += [(pts[k], pts[k + 1]) for k in range(len(pts) - 1)]
    starts = np.array([p[0] for p in pieces])
    ends = np.array([p[1] for p in pieces])
    # A piece is interior when some other piece runs over the same two points backwards.
    twin = (np.linalg.norm(starts[:, None] - ends[None], axis=-1) <= eps) & (
        np.linalg.norm(ends[:, None] - starts[None], axis=-1) <= eps
    )
    keep = ~np.any(twin, axis=1)
    starts, ends = starts[keep], ends[keep]
    unused = set(range(len(starts)))
    loops = []
    while unused:
        first = min(unused)
        loop, k = [first], first
        unused.discard(first)
        while True:
            nxt = [j for j in unused if np.linalg.norm(starts[j] - ends[k]) <= eps]
            if not nxt:
                break
            d_in = ends[k] - starts[k]
            # At a pinch point take the sharpest right turn, which keeps the loops simple.
            k = min(
                nxt, key=lambda j: np.arctan2(_cross(d_in, ends[j] - starts[j]), d_in @ (ends[j] - starts[j]))
            )
            loop.append(k)
            unused.discard(k)
        loops.append(_merge_collinear(starts[loop], eps))
    return loops


def _merge_collinear(v: np.ndarray, eps: float) -> np.ndarray:
    keep = []
    n = len(v)
    for i in range(n):
        a, b, c = v[i - 1], v[i], v[(i + 1) % n]
        e1, e2 = b - a, c - b
        straight = abs(_cross(e1, e2)) <= eps * (np.linalg.norm(e1) + np.linalg.norm(e2)) and e1 @ e2 > 0
        if not straight:
            keep.append(i)
    return v[keep]


class Boundary(eqx.Module):
    """Boundary loops as edge arrays (body frame), plus the periodic parametrisation used to
    search over strikes (`segments`).

    **Fields:** `starts`, `ends` (E, 2) edge endpoints; `prev`, `next` (E,) neighbouring
    edges in the same loop; `loop` (E,) loop index; `turn` (E,) the signed angle the inward
    normal turns through at vertex i (> 0 convex, < 0 reflex). The parametrisation walks each loop as
    alternating arcs: at vertex i the contact point rests while the normal turns from edge
    prev[i]'s to edge i's (an arc of length `vertex_weight` per radian), then along edge i.
    `seg_*` (S,) hold the arcs: position a -> b, normal angle phi -> phi + dphi, the
    arc's start `seg_s` and length `seg_len` along its loop, and `seg_feature` (S, 2).
    `loop_length` (K,) is each loop's total.
    """

    starts: Float[Array, "e 2"]
    ends: Float[Array, "e 2"]
    prev: Int[Array, " e"]
    next: Int[Array, " e"]
    loop: Int[Array, " e"]
    turn: Float[Array, " e"]
    seg_a: Float[Array, "s 2"]
    seg_b: Float[Array, "s 2"]
    seg_phi: Float[Array, " s"]
    seg_dphi: Float[Array, " s"]
    seg_s: Float[Array, " s"]
    seg_len: Float[Array, " s"]
    seg_loop: Int[Array, " s"]
    seg_feature: Int[Array, "s 2"]
    loop_length: Float[Array, " k"]

    @property
    def loops(self) -> list[np.ndarray]:
        """The vertex loops, as NumPy arrays (k, 2)."""
        loop = np.asarray(self.loop)
        return [np.asarray(self.starts)[loop == k] for k in range(int(loop.max()) + 1)]


def normal_angle(e) -> np.ndarray:
    """Angle of the inward normal (-e_y, e_x) of edges e, material on the left."""
    return np.arctan2(e[..., 0], -e[..., 1])


def build_boundary(outlines, vertex_weight: float | None = None) -> Boundary:
    """The union boundary of concrete body-frame outlines (see the module docstring)."""
    loops = union_loops([np.asarray(o) for o in outlines])
    starts = np.concatenate(loops)
    ends = np.concatenate([np.roll(lp, -1, axis=0) for lp in loops])
    sizes = [len(lp) for lp in loops]
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    loop = np.concatenate([np.full(n, k) for k, n in enumerate(sizes)])
    local = np.concatenate([np.arange(n) for n in sizes])
    size = np.asarray(sizes)[loop]
    prev = offset[loop] + (local - 1) % size
    nxt = offset[loop] + (local + 1) % size
    e = ends - starts
    phi = normal_angle(e)
    turn = np.angle(np.exp(1j * (phi - phi[prev])))  # signed, in (-pi, pi]
    if vertex_weight is None:
        # A vertex sweeps as much of the loop's parameter per radian as a quarter of the
        # mean edge: enough for a search step to cross it, not so much that it dominates.
        vertex_weight = 0.25 * float(np.mean(np.linalg.norm(e, axis=-1)))
    seg = {k: [] for k in ("a", "b", "phi", "dphi", "len", "loop", "feature")}
    for i in range(len(starts)):
        arcs = []
        if abs(turn[i]) > 1e-12:
            arcs.append((starts[i], starts[i], phi[prev[i]], turn[i], vertex_weight * abs(turn[i]), (1, i)))
        arcs.append((starts[i], ends[i], phi[i], 0.0, float(np.linalg.norm(e[i])), (0, i)))
        for a, b, ph, dph, ln, feat in arcs:
            for key, val in zip(seg, (a, b, ph, dph, ln, loop[i], feat), strict=True):
                seg[key].append(val)
    seg_len = np.array(seg["len"])
    seg_loop = np.array(seg["loop"])
    seg_s = np.zeros_like(seg_len)
    loop_length = np.zeros(len(loops))
    for k in range(len(loops)):
        idx = np.flatnonzero(seg_loop == k)
        seg_s[idx] = np.concatenate([[0.0], np.cumsum(seg_len[idx])[:-1]])
        loop_length[k] = seg_len[idx].sum()
    return Boundary(
        starts=jnp.asarray(starts),
        ends=jnp.asarray(ends),
        prev=jnp.asarray(prev),
        next=jnp.asarray(nxt),
        loop=jnp.asarray(loop),
        turn=jnp.asarray(turn),
        seg_a=jnp.asarray(np.array(seg["a"])),
        seg_b=jnp.asarray(np.array(seg["b"])),
        seg_phi=jnp.asarray(np.array(seg["phi"])),
        seg_dphi=jnp.asarray(np.array(seg["dphi"])),
        seg_s=jnp.asarray(seg_s),
        seg_len=jnp.asarray(seg_len),
        seg_loop=jnp.asarray(seg_loop),
        seg_feature=jnp.asarray(np.array(seg["feature"])),
        loop_length=jnp.asarray(loop_length),
    )


def boundary_at(boundary: Boundary, loop, s):
    """Contact point, inward-normal angle, feature and cone at parameter s (period 1) of a loop.

    The cone is its axis angle and geometric half-width: the normal and 0 on an edge, the
    bisector and half the turn at a vertex (widen it by the striker's friction angle).

    Continuous in s (the point rests at a vertex while its normal turns), so a least-squares
    search over s never meets a jump.
    """
    sigma = jnp.mod(s, 1.0) * boundary.loop_length[loop]
    # Arcs of other loops are pushed out of reach so that the search stays on this loop.
    key = jnp.where(boundary.seg_loop == loop, boundary.seg_s, jnp.inf)
    j = jnp.argmax(jnp.where(key <= sigma, key, -jnp.inf))
    f = jnp.clip((sigma - boundary.seg_s[j]) / boundary.seg_len[j], 0.0, 1.0)
    point = boundary.seg_a[j] + f * (boundary.seg_b[j] - boundary.seg_a[j])
    phi = boundary.seg_phi[j] + f * boundary.seg_dphi[j]
    axis = boundary.seg_phi[j] + 0.5 * boundary.seg_dphi[j]
    return point, phi, boundary.seg_feature[j], axis, 0.5 * jnp.abs(boundary.seg_dphi[j])
