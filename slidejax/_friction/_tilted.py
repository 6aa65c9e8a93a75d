"""Friction of the three pressures load transfer needs, rho, rho x and rho y, in one pass.

The tilt's moment balance (`_load_transfer`) needs the friction of the static pressure rho
and its responses to the tilt, the friction of the densities rho x and rho y (body frame,
COM at the origin). All three are integrals over the same geometry with the same unit
velocities, so one pass shares it and only adds weights:

- the body-fixed node cloud (`GaussQuadrature`, and `CentredRule`'s far field): the node
  masses m_i, m_i x_i and m_i y_i against the same v_i / |v_i|;
- `CentredRule` with constant density per region: the fan about the instantaneous centre c.
  On the triangle (c, a, b) the point is r = c + z p, with p = sigma t + h n on the edge
  (`_centred`), so the density rho (r . e) = rho (c . e + z p . e) has the radial moments
  int rho (r . e) z dz = rho (c . e / 2 + p . e / 3) and int rho (r . e) z^2 dz =
  rho (c . e / 3 + p . e / 4), exact. Then, with the along-edge weights of `_along_edge`,

      G_e = (c . e) G + (1/3) sum_edges h rho sum_j (p_j . e) (alpha_j t + beta_j n),
      D_e = (c . e) D + (1/4) sum_edges h rho sum_j (p_j . e) gamma_j,

  which need, per edge, the sums of alpha, beta, gamma and of sigma times each: the
  sinh rule's moments sum W sigma^k, k <= 3 (and the split rule's closed forms on the
  collapsing edges). The same numbers as fanning the densities rho x and rho y as density
  functions, to rounding, at the cost of a few more sums per edge.

Other strategies (a density function, `PointSupports`) evaluate the three one after another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._about_centre import about_centre
from ._centred import CentredRule, _constant_edge_sums, _sinh_rule, edge_frames
from ._gauss import GaussQuadrature, node_sum


def channel_friction(body, vb, w) -> tuple[Float[Array, "3 2"], Float[Array, " 3"]]:
    """Body-frame friction of the pressures rho, rho x and rho y: forces (3, 2) and torques
    (3,), a row each, already times -mu g."""
    fr = body.friction
    loads = body.node_mass * jnp.concatenate([jnp.ones_like(body.nodes[:, 0])[None], body.nodes.T])
    if isinstance(fr, CentredRule) and body.density_fn is None:
        along = int(fr.along)
        return about_centre(body, vb, w, fr.switch, lambda c: fan_channels(body, c, along), loads)
    if isinstance(fr, GaussQuadrature):
        return node_sum(body, vb, w, loads)
    return separate_channels(body, vb, w)


def separate_channels(body, vb, w) -> tuple[Float[Array, "3 2"], Float[Array, " 3"]]:
    """`channel_friction` one density after another: the strategy's own `body_frame` of rho,
    then of rho x and rho y as density functions (and weighted node masses)."""
    fr = body.friction
    f0, t0 = fr.body_frame(body, vb, w)
    forces, torques = jax.vmap(lambda e: fr.body_frame(_weighted(body, e), vb, w))(jnp.eye(2))
    return jnp.concatenate([f0[None], forces]), jnp.concatenate([t0[None], torques])


def fan_channels(body, c: Float[Array, 2], along: int):
    """G (3, 2) and D (3,) of `_centred.fan_integrals` for the densities rho, rho x, rho y,
    rho constant per region (see the module's docstring)."""
    t, n, x1, x2, h, low, l_safe = edge_frames(body, c)
    a0, b0, c0, a1, b1, c1 = _moment_sums(x1, x2, h, low, l_safe, along)
    hr = (h * body.edge_density)[:, None]
    # Sums over the edges as broadcasts, not small matrix products: XLA fuses them into one
    # loop (a batched 3 x 2 dot is a kernel call of its own, slower than the arithmetic).
    g_int = jnp.sum(hr * (0.5 * a0[:, None] * t + 0.5 * b0[:, None] * n), axis=0)
    d_int = jnp.sum(hr[:, 0] * c0) / 3.0
    # row i: sum_edges h rho [t_i (sigma alpha t + sigma beta n) + h n_i (alpha t + beta n)]
    along_t = hr * (a1[:, None] * t + b1[:, None] * n)  # (E, 2)
    along_n = hr * h[:, None] * (a0[:, None] * t + b0[:, None] * n)
    lin = jnp.sum(t[:, :, None] * along_t[:, None, :] + n[:, :, None] * along_n[:, None, :], axis=0)
    g_lin = c[:, None] * g_int[None, :] + lin / 3.0
    d_lin = c * d_int + jnp.sum(hr * (c1[:, None] * t + h[:, None] * c0[:, None] * n), axis=0) / 4.0
    return jnp.concatenate([g_int[None], g_lin]), jnp.concatenate([d_int[None], d_lin])


def _moment_sums(x1, x2, h, low, l_safe, along: int):
    """Per edge: the sums of alpha, beta, gamma (`_constant_edge_sums`) and of sigma alpha,
    sigma beta, sigma gamma (`_centred._along_edge`'s weights). Regular edges: alpha = W sigma,
    beta = W h, gamma = W (sigma^2 + h^2); collapsing ones: Gauss in sigma split at the foot,
    exact for these piecewise polynomials."""
    a_sum, b_sum, c_sum = _constant_edge_sums(x1, x2, h, low, l_safe, along)
    s_reg, wt, _ = _sinh_rule(x1, x2, h, low, along)  # the same nodes: XLA computes them once
    s1, s2, s3 = (jnp.sum(wt * s_reg**k, axis=1) for k in (1, 2, 3))
    a1 = jnp.where(low, c_sum, s2)  # low: int |sigma| dsigma
    b1 = jnp.where(low, 0.5 * (x1 + x2) * b_sum, h * s1)  # low: beta is constant along the edge
    c1 = jnp.where(low, (x2**2 * jnp.abs(x2) - x1**2 * jnp.abs(x1)) / 3.0, s3 + h**2 * s1)
    return a_sum, b_sum, c_sum, a1, b1, c1


class _Linear(eqx.Module):
    """rho(x, y) (r - com) . e: the density times the body-frame coordinate along e.

    A static field of the weighted body (hashable); `e`, the COM and the user's density
    parameters travel as `density_params`, so that the two directions vmap."""

    base: Callable | None = eqx.field(static=True)  # the body's own density function
    has_params: bool = eqx.field(static=True)

    def __call__(self, x, y, params):
        user, com, e = params
        rho = (x - com[0]) * e[0] + (y - com[1]) * e[1]
        if self.base is None:
            return rho
        return rho * (self.base(x, y, user) if self.has_params else self.base(x, y))


def _weighted(body, e: Float[Array, 2]):
    """The body with density rho (r . e): node masses and, for the centred rule, a density
    function. The centred rule's near-field switch stays where the body's own density puts
    it: the fan of a constant piece times a linear factor is exact out to `switch` radii."""
    node_mass = body.node_mass * (body.nodes @ e)
    friction = body.friction
    if isinstance(friction, CentredRule) and body.density_fn is None:
        friction = dataclasses.replace(friction, smooth_switch=friction.switch)
    fn = _Linear(body.density_fn, body.density_params is not None)
    params = (body.density_params, body.com, e)
    return dataclasses.replace(
        body, node_mass=node_mass, density_fn=fn, density_params=params, friction=friction
    )
