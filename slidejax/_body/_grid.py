"""Heterogeneous bodies as a grid of cells of constant density (`Body.grid`).

A lab that identifies the mass distribution of an unknown object (Song & Boularias 2020)
describes it as nx x ny cells, each of one density. Here each cell, clipped to the outline,
becomes one region of `Body.regions`, so the cells' densities are `Body.region_density`
and stay traceable: `body.replace(region_density=rho)` with rho of shape (n_cells,).
"""

from __future__ import annotations

import numpy as np

import slidejax._body._geometry as geo


def grid_cells(outline_or_size, nx: int, ny: int) -> tuple[list[np.ndarray], np.ndarray]:
    """The non-empty cells of an nx x ny grid over a rectangle or a polygon's bounding box.

    **Arguments:**
    - `outline_or_size`: `(w, h)` for the rectangle [0, w] x [0, h] (the paper's frame), or
      (n, 2) polygon vertices (as-given frame), convex or not.
    - `nx`, `ny`: cells along x and along y.

    **Returns:** (cells, index): the cell polygons, counter-clockwise, clipped to the
    outline, and their (row, column) = (y index, x index) as an (n_cells, 2) int array.
    Row 0 is at the bottom (smallest y); cells are listed row by row.
    """
    for name, n in (("nx", nx), ("ny", ny)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"{name} must be an integer >= 1 (cells along that axis), got {n!r}")
    outline = _outline(outline_or_size)
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    xs, ys = np.linspace(lo[0], hi[0], nx + 1), np.linspace(lo[1], hi[1], ny + 1)
    cells, index = [], []
    tiny = 1e-9 * abs(geo.signed_area(outline))
    for i in range(ny):
        for j in range(nx):
            box = np.array([[xs[j], ys[i]], [xs[j + 1], ys[i]], [xs[j + 1], ys[i + 1]], [xs[j], ys[i + 1]]])
            piece = _tidy(geo._clip(outline, box))
            if len(piece) >= 3 and abs(geo.signed_area(piece)) > tiny:
                cells.append(piece)
                index.append((i, j))
    return cells, np.array(index, dtype=np.int64).reshape(-1, 2)


def grid(cls, outline_or_size, nx, ny, densities=200.0, mu=0.5, g=9.81, friction=None):
    """`Body.grid`: cells of constant density as regions (see `grid_cells`).

    **Arguments:** `densities`: one number, or an (ny, nx) array (row 0 at the bottom, like
    `grid_cells`'s index); the entries of cells outside the outline are ignored.
    """
    cells, index = grid_cells(outline_or_size, nx, ny)
    rho = np.asarray(densities, dtype=np.float64)
    if rho.ndim == 0:
        rho = np.full((ny, nx), float(rho))
    if rho.shape != (ny, nx):
        raise ValueError(
            f"densities must be a number or an (ny, nx) = ({ny}, {nx}) array, got shape {rho.shape}"
        )
    return cls.regions([(c, rho[i, j]) for c, (i, j) in zip(cells, index)], mu, g, friction)


def _outline(outline_or_size) -> np.ndarray:
    arr = np.asarray(outline_or_size, dtype=np.float64) if _numeric(outline_or_size) else None
    if arr is not None and arr.shape == (2,):
        w, h = float(arr[0]), float(arr[1])
        if not (np.isfinite(w) and np.isfinite(h) and w > 0 and h > 0):
            raise ValueError(f"a grid's (w, h) must be finite and > 0 (in m), got {outline_or_size!r}")
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    v = geo.validate_polygon(geo.as_vertices(outline_or_size, "grid outline"), "grid outline")
    return v if geo.signed_area(v) > 0 else v[::-1]


def _numeric(x) -> bool:
    try:
        np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return True


def _tidy(piece: np.ndarray) -> np.ndarray:
    """Drop repeated and collinear vertices that clipping leaves on the cell's edges."""
    if len(piece) < 3:
        return piece
    scale = max(np.abs(piece).max(), 1e-300)
    step = np.linalg.norm(piece - np.roll(piece, 1, axis=0), axis=1)
    piece = piece[step > 1e-12 * scale]
    changed = True
    while changed and len(piece) >= 3:
        n = len(piece)
        cross = [geo._cross(piece[k - 1], piece[k], piece[(k + 1) % n]) for k in range(n)]
        keep = np.abs(cross) > 1e-14 * scale**2
        changed = not keep.all()
        piece = piece[keep] if keep.any() else piece[:0]
    return piece
