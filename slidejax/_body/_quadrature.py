"""Triangle quadrature rules (paper App. B), precomputed once into reference node sets.

A rule is a set of barycentric coordinates `bary` (M, 3) and area fractions `frac` (M,)
with sum(frac) == 1, so that for any triangle with corners P (3, 2) and area A

    integral over the triangle of f  ~=  sum_i A * frac_i * f(bary_i @ P).

Keeping the rule in barycentric form makes the node cloud a linear (hence traceable and
differentiable) function of the vertex positions.
"""

from __future__ import annotations

import functools

import numpy as np


@functools.cache
def collapsed_gauss(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre rule on the standard triangle through the collapsed transform.

    Eq. (43) maps the triangle onto the standard triangle (-1,-1), (1,-1), (-1,1) in
    (xi, eta); eq. (46), eta = (1 - xi) z - 1, maps that onto the square [-1,1] x [0,1],
    whose Jacobian (1 - xi) enters the weights. `order` Gauss points in each direction
    (order**2 nodes) integrate polynomials of total degree 2*order - 2 exactly.
    """
    x, wx = np.polynomial.legendre.leggauss(order)  # xi on [-1, 1]
    zs, wz = np.polynomial.legendre.leggauss(order)
    z, wz = 0.5 * (zs + 1.0), 0.5 * wz  # z on [0, 1]
    xi, zz = np.meshgrid(x, z, indexing="ij")
    eta = (1.0 - xi) * zz - 1.0  # eq. (46)
    bary = np.stack([-(xi + eta) / 2, (1 + xi) / 2, (1 + eta) / 2], axis=-1)  # eq. (43)
    # dA = |J| d(xi) d(eta) = (A / 2) (1 - xi) d(xi) dz
    frac = np.outer(wx, wz) * (1.0 - xi) / 2.0
    return bary.reshape(-1, 3), frac.reshape(-1)


@functools.cache
def subdivision(k: int) -> np.ndarray:
    """Barycentric corners (k*k, 3, 3) of the k x k uniform split of a triangle."""
    tris = []

    def b(i, j):
        return np.array([(k - i - j) / k, i / k, j / k])

    for i in range(k):
        for j in range(k - i):
            tris.append([b(i, j), b(i + 1, j), b(i, j + 1)])  # upward
            if i + j < k - 1:
                tris.append([b(i + 1, j), b(i + 1, j + 1), b(i, j + 1)])  # downward
    return np.array(tris)


@functools.cache
def triangle_rule(order: int, subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Collapsed Gauss rule of `order` on each of the subdivisions**2 sub-triangles."""
    bary, frac = collapsed_gauss(order)
    sub = subdivision(subdivisions)  # (S, 3 corners, 3 bary)
    nodes = np.einsum("mc,scd->smd", bary, sub).reshape(-1, 3)
    fracs = np.broadcast_to(frac / len(sub), (len(sub), len(frac))).reshape(-1)
    return nodes, np.ascontiguousarray(fracs)
