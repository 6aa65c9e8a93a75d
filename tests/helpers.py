"""Test helpers: finite differences and closed-form polygon moments (no slidejax inside)."""

from __future__ import annotations

import numpy as np


def central_difference(f, x, h, batched=False):
    """Jacobian of `f` at `x` by central differences, d f / d x_j ~ (f(x+h_j) - f(x-h_j)) / 2h_j.

    `f` maps a 1-d float array to an array of any shape; `h` is a scalar or one step per
    component of `x`. With `batched=True`, `f` instead maps a stack (2n, n) of points to
    stacked values and is called once (so a jitted, vmapped `f` compiles once). Returns
    an array of shape f(x).shape + x.shape. Truncation error is O(h^2) f'''.
    """
    x = np.asarray(x, dtype=np.float64)
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), x.shape)
    steps = np.diag(h)
    points = np.concatenate([x + steps, x - steps])
    if batched:
        vals = np.asarray(f(points))
    else:
        vals = np.stack([np.asarray(f(p)) for p in points])
    n = x.size
    cols = (vals[:n] - vals[n:]) / (2.0 * h.reshape((n,) + (1,) * (vals.ndim - 1)))
    return np.moveaxis(cols, 0, -1)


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
    m = abs(a) * rho
    return m, np.array([cx, cy]), abs(ixx + iyy) * rho - m * (cx**2 + cy**2)


def regular_polygon(n, radius, center=(0.0, 0.0), phase=0.0):
    """Vertices of a regular n-gon of circumradius `radius`, counter-clockwise."""
    t = phase + 2 * np.pi * np.arange(n) / n
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=-1)


def half_annulus(r_in, r_out, segments, upper=True):
    """Non-convex polygon: the upper (or lower) half of an annulus, `segments` chords per half."""
    t = np.linspace(0.0, np.pi, segments + 1)
    outer = np.stack([r_out * np.cos(t), r_out * np.sin(t)], axis=-1)
    inner = np.stack([r_in * np.cos(t[::-1]), r_in * np.sin(t[::-1])], axis=-1)
    v = np.concatenate([outer, inner])
    return v if upper else v * [1.0, -1.0]
