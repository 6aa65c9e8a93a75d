"""Independent adaptive reference for friction: scipy `quad` in polar coordinates about c.

G = int rho (r - c)/|r - c| dA and D = int rho |r - c| dA are summed over the signed
triangles (c, a, b) of the boundary edges (the winding-number identity), each integrated in
polar coordinates about c: angle phi between the directions of a and b, radius from 0 to the
edge, R(phi) = h / cos(phi - phi_n). There the integrands are smooth in r, and in phi they
peak within about |h| / L of the span's ends when c is near the edge's line: geometric break
points resolve that. No slidejax inside: plain NumPy and SciPy (adaptive Gauss-Kronrod).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.integrate import IntegrationWarning, quad


def polar_integrals(regions, c, rho=None, eps=1e-13):
    """(G (2,), D) over `regions` = [(vertices (n, 2) counter-clockwise, density), ...].

    `rho(x, y)` multiplies each region's density when given (same coordinates as c).
    """
    with warnings.catch_warnings():  # roundoff warnings at eps ~ 1e-13 are expected
        warnings.simplefilter("ignore", IntegrationWarning)
        g, d = np.zeros(2), 0.0
        for verts, dens in regions:
            poly = np.asarray(verts, dtype=float)
            f = (lambda x, y, k=dens: k) if rho is None else (lambda x, y, k=dens: k * rho(x, y))
            for a, b in zip(poly, np.roll(poly, -1, axis=0)):
                ge, de = _triangle(np.asarray(c, dtype=float), a, b, f, eps)
                g, d = g + ge, d + de
        return g, d


def _triangle(c, a, b, f, eps):
    pa, pb = a - c, b - c
    t = (b - a) / np.linalg.norm(b - a)
    n = np.array([t[1], -t[0]])
    h = pa @ n
    if h == 0:
        return np.zeros(2), 0.0
    fa = np.arctan2(pa[1], pa[0])
    span = np.mod(np.arctan2(pb[1], pb[0]) - fa + np.pi, 2 * np.pi) - np.pi  # signed
    fn = np.arctan2(n[1], n[0])
    scale = abs(h) / max(np.linalg.norm(pa), np.linalg.norm(pb))
    near = scale * 10.0 ** np.arange(0, 8) / abs(span)
    near = near[near < 0.5]
    points = sorted(set(np.concatenate([near, 1 - near]).tolist()))
    foot = (np.mod(fn - fa + np.pi, 2 * np.pi) - np.pi) / span
    if 0 < foot < 1:
        points.append(foot)

    def radial(phi, k):
        e = np.array([np.cos(phi), np.sin(phi)])
        top = h / np.cos(phi - fn)
        return quad(lambda r: f(*(c + r * e)) * r ** (k + 1), 0.0, top, epsabs=0, epsrel=eps)[0]

    out = []
    for k, weight in ((0, np.cos), (0, np.sin), (1, lambda p: 1.0)):
        def outer(u, k=k, weight=weight):
            phi = fa + u * span
            return radial(phi, k) * weight(phi) * span

        out.append(quad(outer, 0.0, 1.0, points=sorted(points), epsabs=0, epsrel=eps, limit=400)[0])
    return np.array(out[:2]), out[2]
