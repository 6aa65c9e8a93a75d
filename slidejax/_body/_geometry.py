"""Plane geometry at the Python boundary: validating polygons and triangulating them.

Everything here runs once, in NumPy, when a body is built. It needs concrete numbers
(validation and triangulation make discrete choices), and hands back triangle *indices*
so that the traced code in `_body.py` can stay differentiable in the vertex positions.
"""

from __future__ import annotations

import jax
import jax.core
import numpy as np


def is_concrete(x) -> bool:
    """True when no leaf of `x` is a JAX tracer (so NumPy checks can run on it)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def check_positive(name: str, value, hint: str):
    """ValueError unless `value` is finite and > 0 (skipped for traced values)."""
    if not is_concrete(value):
        return
    v = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value}; {hint}")
    if not np.all(v > 0):
        raise ValueError(f"{name} must be > 0, got {value}; {hint}")


def as_vertices(vertices, what: str = "vertices") -> np.ndarray:
    """Return `vertices` as a float64 (n, 2) array, or raise ValueError saying why not."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be a sequence of (x, y) pairs of numbers: {e}") from None
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"{what} must have shape (n, 2), one (x, y) row per vertex; got {v.shape}")
    if v.shape[0] < 3:
        raise ValueError(f"{what}: a polygon needs at least 3 vertices, got {v.shape[0]}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} contain non-finite numbers (NaN or inf): give finite coordinates")
    return v


def signed_area(v: np.ndarray) -> float:
    """Shoelace formula: positive for counter-clockwise vertex order."""
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _cross(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def _segments_intersect(p1, p2, q1, q2, tol) -> bool:
    """Closed-segment intersection test, robust to touching and collinear overlap."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > tol and d2 < -tol) or (d1 < -tol and d2 > tol)) and (
        (d3 > tol and d4 < -tol) or (d3 < -tol and d4 > tol)
    ):
        return True

    def on_segment(a, b, p, d):
        return (
            abs(d) <= tol
            and min(a[0], b[0]) - tol <= p[0] <= max(a[0], b[0]) + tol
            and min(a[1], b[1]) - tol <= p[1] <= max(a[1], b[1]) + tol
        )

    return (
        on_segment(q1, q2, p1, d1)
        or on_segment(q1, q2, p2, d2)
        or on_segment(p1, p2, q1, d3)
        or on_segment(p1, p2, q2, d4)
    )


def validate_polygon(v: np.ndarray, what: str = "vertices") -> np.ndarray:
    """Check a simple polygon and return it counter-clockwise.

    Raises ValueError for repeated vertices, zero area or self-intersection.
    """
    n = len(v)
    scale = float(np.max(np.abs(v - v.mean(axis=0)))) or 1.0
    tol = 1e-12 * scale
    diff = v[:, None, :] - v[None, :, :]
    dist = np.sqrt(np.sum(diff**2, axis=-1))
    np.fill_diagonal(dist, np.inf)
    if np.any(dist <= tol):
        i, j = np.argwhere(dist <= tol)[0]
        raise ValueError(
            f"{what}: vertices {i} and {j} repeat the point {tuple(v[i])}; "
            "list each corner once and do not close the polygon by repeating the first vertex"
        )
    area = signed_area(v)
    cross_tol = 1e-12 * scale**2
    d = v - v[0]
    far = d[np.argmax(np.sum(d**2, axis=-1))]
    if np.all(np.abs(d[:, 0] * far[1] - d[:, 1] * far[0]) <= cross_tol):
        raise ValueError(f"{what}: the polygon has zero area (its vertices are collinear)")
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a vertex
            if _segments_intersect(v[i], v[(i + 1) % n], v[j], v[(j + 1) % n], cross_tol):
                raise ValueError(
                    f"{what}: the polygon is self-intersecting (edge {i}-{(i + 1) % n} "
                    f"crosses edge {j}-{(j + 1) % n}); give the vertices in boundary order"
                )
    if abs(area) <= 1e-12 * scale**2:
        raise ValueError(f"{what}: the polygon has zero area")
    return v if area > 0 else v[::-1].copy()


def _is_convex(v: np.ndarray) -> bool:
    c = _cross(np.roll(v, 1, axis=0), v, np.roll(v, -1, axis=0))
    return bool(np.all(c > 0))


def triangulate(v: np.ndarray) -> np.ndarray:
    """Triangle indices (n-2, 3), counter-clockwise, of a simple CCW polygon.

    A convex polygon is fanned from vertex 0 as in the paper's App. A; any other simple
    polygon is ear-clipped.
    """
    n = len(v)
    if _is_convex(v):
        return np.array([[0, k, k + 1] for k in range(1, n - 1)], dtype=np.int64)
    idx = list(range(n))
    tris = []
    scale = float(np.max(np.abs(v - v.mean(axis=0))))
    tol = 1e-14 * scale**2
    while len(idx) > 3:
        m = len(idx)
        pts = v[idx]
        prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
        convex = _cross(prev, pts, nxt) > tol
        for k in range(m):
            if not convex[k]:
                continue
            a, b, c = prev[k], pts[k], nxt[k]
            others = np.delete(pts, [(k - 1) % m, k, (k + 1) % m], axis=0)
            # An ear holds no other vertex, boundary included (reflex ones are the risk).
            inside = (
                (_cross(a, b, others) >= -tol)
                & (_cross(b, c, others) >= -tol)
                & (_cross(c, a, others) >= -tol)
            )
            if not np.any(inside):
                tris.append([idx[(k - 1) % m], idx[k], idx[(k + 1) % m]])
                del idx[k]
                break
        else:  # pragma: no cover - a validated simple polygon always has an ear
            raise ValueError("could not triangulate the polygon; is it simple?")
    tris.append(idx)
    return np.array(tris, dtype=np.int64)


def _clip(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of polygon `subject` inside the convex CCW `clip`."""
    out = subject
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        if len(out) == 0:
            break
        inp, out = out, []
        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            sp, sq = _cross(a, b, p), _cross(a, b, q)
            if sq >= 0:
                if sp < 0:
                    out.append(p + (q - p) * sp / (sp - sq))
                out.append(q)
            elif sp >= 0:
                out.append(p + (q - p) * sp / (sp - sq))
        out = np.array(out)
    return out


def overlap_area(tris_a: np.ndarray, tris_b: np.ndarray) -> float:
    """Area shared by two unions of disjoint CCW triangles, each of shape (k, 3, 2)."""
    total = 0.0
    for ta in tris_a:
        lo_a, hi_a = ta.min(axis=0), ta.max(axis=0)
        for tb in tris_b:
            if np.any(tb.max(axis=0) <= lo_a) or np.any(tb.min(axis=0) >= hi_a):
                continue
            piece = _clip(ta, tb)
            if len(piece) >= 3:
                total += abs(signed_area(piece))
    return total
