"""Linear solves of the small systems a plan meets (3 x 3 Jacobians, 2 x 2 tilts), unrolled.

`jnp.linalg.solve` lowers to LAPACK calls, and an executable that holds one can only run
after jax has registered its LAPACK kernels, which imports SciPy (0.7 s of a fresh
process that loads a plan from the disk cache, `_compiled._aot`). These are the same
partial-pivoting Gaussian elimination written as elementwise operations: no LAPACK, and
under `vmap` a batch of them vectorises instead of calling a kernel per row.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

MAX_ORDER = 8  # the elimination is unrolled: meant for small systems only


def solve(a: Float[Array, "n n"], b: Float[Array, "n ..."]) -> Float[Array, "n ..."]:
    """x with a @ x = b, for a small square `a` (n <= `MAX_ORDER`) and `b` of shape (n,) or
    (n, k). A singular `a` gives non-finite entries, as `jnp.linalg.solve` does."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    n = a.shape[-1]
    if a.shape != (n, n) or b.shape[:1] != (n,) or b.ndim > 2 or n > MAX_ORDER:
        raise ValueError(
            f"solve takes a small square (n, n) matrix and (n,) or (n, k); got {a.shape}, {b.shape}"
        )
    vector = b.ndim == 1
    m = jnp.concatenate([a, b[:, None] if vector else b], axis=1).astype(jnp.result_type(a, b))
    rows = jnp.arange(n)
    for k in range(n - 1):
        # the largest pivot of column k at or below the diagonal, swapped onto row k
        p = k + jnp.argmax(jnp.abs(m[k:, k]))
        swap = jnp.where(rows == k, p, jnp.where(rows == p, k, rows))
        m = m[swap]
        factors = m[k + 1 :, k] / m[k, k]
        m = m.at[k + 1 :].add(-factors[:, None] * m[k])
    x = [jnp.zeros(m.shape[1] - n, m.dtype)] * n
    for i in reversed(range(n)):
        known = sum((m[i, j] * x[j] for j in range(i + 1, n)), jnp.zeros_like(x[0]))
        x[i] = (m[i, n:] - known) / m[i, i]
    out = jnp.stack(x)
    return out[:, 0] if vector else out


def inv(a: Float[Array, "n n"]) -> Float[Array, "n n"]:
    """The inverse of a small square matrix (`solve` against the identity)."""
    a = jnp.asarray(a)
    return solve(a, jnp.eye(a.shape[-1], dtype=a.dtype))
