"""Test helpers: finite differences and closed-form polygon moments (no slidejax inside)."""

from __future__ import annotations

import numpy as np


def central_difference(f, x, h):
    """Jacobian of `f` at `x` by central differences, d f / d x_j ~ (f(x+h_j) - f(x-h_j)) / 2h_j.

    `f` maps a 1-d float array to an array of any shape; `h` is a scalar or one step per
    component of `x`. Returns an array of shape f(x).shape + x.shape. Truncation error is
    O(h^2) times the third derivative.
    """
    x = np.asarray(x, dtype=np.float64)
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), x.shape)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h[j]
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2.0 * h[j]))
    return np.stack(cols, axis=-1)


def polygon_moments(vertices, rho=1.0):
    """Mass, centroid and polar moment about the centroid of a uniform simple polygon.

    Green's theorem on the vertex list (standard second-moment formulas), independent of
    any triangulation or quadrature. Either orientation.
    """
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = cr.sum() / 2.0
    cx = ((x + xn) * cr).sum() / (6.0 * a)
    cy = ((y + yn) * cr).sum() / (6.0 * a)
    ixx = ((y**2 + y * yn + yn**2) * cr).sum() / 12.0  # integral of y^2
    iyy = ((x**2 + x * xn + xn**2) * cr).sum() / 12.0  # integral of x^2
    j_origin = (ixx + iyy) * rho
    m = a * rho
    return abs(m), np.array([cx, cy]), abs(j_origin) - abs(m) * (cx**2 + cy**2)


def regular_polygon(n, radius, center=(0.0, 0.0), phase=0.0):
    """Vertices of a regular n-gon of circumradius `radius`, counter-clockwise."""
    t = phase + 2 * np.pi * np.arange(n) / n
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=-1)
