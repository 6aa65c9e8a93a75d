"""Numerical helpers shared by the friction strategies: safe roots and the smoothed square."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array


def safe_rsqrt(s: Array) -> Array:
    """1/sqrt(s) for s > 0 and 0 at s == 0, with finite gradients in both modes.

    The inner `where` keeps sqrt away from 0 so that reverse mode never forms 0 * inf.
    """
    pos = s > 0
    return jnp.where(pos, 1.0 / jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def safe_sqrt(s: Array) -> Array:
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def smoothed_square(b: Array, delta2: Array) -> Array:
    """B + delta^2 exp(-B / delta^2): equal to B = |v_i|^2 to within e^-(B/delta^2), never
    below delta^2, and smooth in v_i, so v_i / sqrt(.) has no jump at v_i = 0."""
    # Only where B < 40 delta^2 does the term matter (e^-40 ~ 4e-18). Masking both inputs
    # keeps B / delta^2 and its derivatives finite when the spin, hence delta, is tiny
    # (w ~ 1e-80 would otherwise give 0 * inf = NaN in the tangents).
    near = b < 40.0 * delta2
    d2 = jnp.where(near, delta2, 1.0)
    bb = jnp.where(near, b, 0.0)
    return b + jnp.where(near, d2 * jnp.exp(-bb / d2), 0.0)
