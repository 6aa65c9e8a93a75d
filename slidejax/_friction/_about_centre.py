"""Friction about the instantaneous centre of rotation, shared by the exact strategies."""

from __future__ import annotations

import jax.numpy as jnp

from ._gauss import node_sum


def about_centre(body, vb, w, switch, integrals, node_mass=None):
    """Friction from integrals about the instantaneous centre c, with a far-field fallback.

    `integrals(c)` returns G = int rho (r - c)/|r - c| dA and D = int rho |r - c| dA; then
    F = -mu g sign(w) z x G and T = -mu g sign(w) (D + c . G) (eqs. 1-7). Beyond `switch`
    body radii (near pure translation) those terms cancel, and the smooth integrand goes to
    the body-fixed node cloud instead. Shared by `EdgeIntegrals` and `CentredRule`.
    Several densities at once (`_load_transfer`): G (..., 2), D (...) and the cloud's
    `node_mass` (..., N) give F (..., 2) and T (...).
    """
    speed2 = vb[0] ** 2 + vb[1] ** 2
    far = speed2 >= (switch * body.radius * w) ** 2
    w_safe = jnp.where(far, 1.0, w)
    c = jnp.stack([-vb[1], vb[0]]) / w_safe  # v_b + w z x (r - c) = 0 at r = c
    g_int, d_int = integrals(c)
    sign = jnp.sign(w_safe)
    k = -body.mu * body.g
    f_near = k * sign * jnp.stack([-g_int[..., 1], g_int[..., 0]], axis=-1)
    t_near = k * sign * (d_int + g_int @ c)
    f_far, t_far = node_sum(body, vb, w, node_mass)
    return jnp.where(far, f_far, f_near), jnp.where(far, t_far, t_near)
