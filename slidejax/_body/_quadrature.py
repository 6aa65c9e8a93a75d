"""Triangle quadrature rules (paper App. B), precomputed once into reference node sets.

A rule is a set of barycentric coordinates `bary` (M, 3) and area fractions `frac` (M,)
with sum(frac) == 1, so that for any triangle with corners P (3, 2) and area A

    integral over the triangle of f  ~=  sum_i A * frac_i * f(bary_i @ P).

Keeping the rule in barycentric form makes the node cloud a linear (hence traceable and
differentiable) function of the vertex positions.
"""

from __future__ import annotations

import functools
import itertools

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


# Dunavant's (1985) symmetric rule of degree 8: 16 nodes with positive weights, where the
# collapsed rule of the same degree (order 5) has 25. Orbits of barycentric points: the
# centroid, three (1 - 2a, a, a) and one (a, b, 1 - a - b) with all six permutations; the
# digits, Newton-refined on the moment equations, integrate every monomial of degree <= 8 to
# 1e-16 (tests/test_grid_speed.py checks it).
_DEGREE8_CENTROID = 0.14431560767776386
_DEGREE8_S21 = (
    (0.45929258829270864, 0.09509163426729944),
    (0.170569307751744, 0.10321737053472245),
    (0.05054722831703189, 0.03245849762320036),
)
_DEGREE8_S111 = ((0.2631128296346876, 0.00839477740993379, 0.02723031417442824),)
SYMMETRIC = {5: "degree 8"}  # collapsed orders with a cheaper symmetric rule of their degree


@functools.cache
def symmetric_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    """The symmetric rule of the collapsed rule's degree 2 order - 2 (`SYMMETRIC`), as `collapsed_gauss`."""
    if order not in SYMMETRIC:
        raise ValueError(
            f"no symmetric triangle rule for order {order}; orders with one: {sorted(SYMMETRIC)}"
        )
    bary, frac = [np.full(3, 1.0 / 3.0)], [_DEGREE8_CENTROID]
    for a, w in _DEGREE8_S21:
        bary += [np.roll([1.0 - 2.0 * a, a, a], k) for k in range(3)]
        frac += [w] * 3
    for a, b, w in _DEGREE8_S111:
        bary += [np.array(p) for p in sorted(set(itertools.permutations((a, b, 1.0 - a - b))))]
        frac += [w] * 6
    return np.array(bary), np.array(frac)


@functools.cache
def triangle_rule(
    order: int, subdivisions: int = 1, symmetric: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Collapsed Gauss rule of `order` on each of the subdivisions**2 sub-triangles, or with
    `symmetric` the symmetric rule of the same degree where there is one (`SYMMETRIC`)."""
    bary, frac = symmetric_rule(order) if symmetric and order in SYMMETRIC else collapsed_gauss(order)
    sub = subdivision(subdivisions)  # (S, 3 corners, 3 bary)
    nodes = np.einsum("mc,scd->smd", bary, sub).reshape(-1, 3)
    fracs = np.broadcast_to(frac / len(sub), (len(sub), len(frac))).reshape(-1)
    return nodes, np.ascontiguousarray(fracs)
