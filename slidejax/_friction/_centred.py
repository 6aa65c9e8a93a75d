"""Exact friction for any density: Gauss quadrature laid out about the instantaneous centre.

About the instantaneous centre of rotation c the unit velocity of the point r is
sign(w) z x (r - c) / |r - c|, which jumps at c: a node cloud fixed to the body converges
only like 1/N once c is inside (paper App. B). Here the rule moves with c instead.

With q = r - c, the friction needs G = int rho q / |q| dA and D = int rho |q| dA:
F = -mu g sign(w) z x G and T = -mu g sign(w) (D + c . G) (eqs. 1-7, r x (z x q) = z (r . q)).
The body is the signed sum of the triangles (c, a, b) over its boundary edges (a, b), for c
anywhere (the winding-number identity `EdgeIntegrals` uses). Each triangle is collapsed at c
(Duffy): q = z p(s), p = a - c + s (b - a), dA = z L h dz ds, with L the edge length and h the
signed distance of c from the edge's line. The direction p / |p| does not depend on z, and
along the edge the substitution s = s0 + (h / L) sinh(t) (s0 the foot of the perpendicular)
gives |p| = h cosh t and dA = h^2 z cosh(t) dz dt, so that the integrands are entire in t:

    G = sum_e h_e int int rho z p(t) dz dt,     D = sum_e h_e int int rho z^2 |p(t)|^2 dz dt.

Fixed-order Gauss-Legendre in t (`along`) and, for a density function, in z (`radial`)
does the rest; for constant density per region the radial moments are exact (1/2 and 1/3).
A triangle that collapses (c on or within `_H_FLOOR` L of the edge's line) still has a
derivative in c (its area grows like h): there the along-edge rule is Gauss in s split at
the foot instead (`_along_edge`), which gives the value and the derivative at h = 0.

Far from the body (near pure translation) the triangles grow and cancel; there the smooth
integrand goes to the body-fixed Gauss cloud (`node_sum`), as in `EdgeIntegrals`.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._about_centre import about_centre
from ._base import AbstractFriction
from ._common import safe_sqrt

_H_FLOOR = 1e-8  # |h| / L below which an edge's triangle collapses (`_along_edge`)


@functools.cache
def _gauss01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


class CentredRule(AbstractFriction):
    """Gauss quadrature about the instantaneous centre: exact friction for any density.

    The default strategy of `Body.polygon`, `Body.regions` and the shapes built on them.
    It serves constant density, piecewise-constant regions (each fanned with its own rho)
    and smooth density functions `rho(x, y)` / `rho(x, y, params)`, evaluated at nodes that
    move with the instantaneous centre. No smoothing: the result is smooth in c. When c
    is outside the body, the fan's triangles reach from c to the body, so a density function
    is also evaluated there (up to `smooth_switch` body radii from the COM, as-given frame):
    it must be finite and smooth on that region too, not only on the polygon (the signed
    triangles cancel outside the body, whatever rho is there).

    **Arguments:**
    - `along`: Gauss points in t along each boundary edge (>= 2). 20 gives the force and
      torque of constant pieces to ~1e-14 of mu g m (torque over L = sqrt(I/m)) for c
      anywhere inside, on or near the boundary, and their derivatives in c to 1e-10 (16:
      values 1e-13 but torque derivatives 1e-6 with c 1e-8 L from an edge's line; 12:
      values 1e-9: the torque's cosh^2 integrand is the harder one).
    - `radial`: Gauss points in z from c to each edge, used only for a density function
      (constant pieces have exact radial moments). For rho = 200 (1 + 3x + 2y^2 + 0.5 sin 20x)
      on the paper's 0.2 m triangle and pentagon, 10 (with `along` 16 or more) gives ~1e-12 inside
      and 1e-12 at the switch (8: 1e-9 and 6e-9); a rho that varies faster along the rays
      from c (up to `smooth_switch` radii long) needs more, about two per extra oscillation.
    - `switch`, `smooth_switch`: |c| / body radius beyond which the body-fixed cloud takes
      over, for constant pieces and for a density function. The fan's triangles grow with
      |c| and cancel (constant pieces lose ~(|c| / radius)^2 ulps), and along rays that long
      a density function needs ever more radial points; the cloud's error instead falls
      with |c|. Where they cross (benchmarks/friction_accuracy.py) both are ~1e-12.
    - `far_order`, `far_subdivisions`: the body-fixed cloud used beyond the switch for
      constant pieces, evaluated at every step, near or far: the collapsed-Gauss rule of
      that order, or for order 5 the symmetric rule of the same degree 8 (16 nodes per
      triangle instead of 25, `_quadrature.SYMMETRIC`). It is within 8e-13 of a converged
      cloud from 10 radii on for the paper's triangle and pentagon (the collapsed order 5
      is there from 8; order 4: 7e-10 at 8), and far below on bodies of many small
      triangles (a 3 x 3 grid: 6e-16).
    - `smooth_far_order`, `smooth_far_subdivisions`: the cloud for a density function,
      beyond `smooth_switch`.
    """

    along: int = 20
    radial: int = 10
    switch: float = 10.0
    smooth_switch: float = 2.0
    far_order: int = 5
    far_subdivisions: int = 1
    smooth_far_order: int = 6
    smooth_far_subdivisions: int = 2

    def __check_init__(self):
        orders = ("along", "far_order", "smooth_far_order")
        for name in ("radial", "far_subdivisions", "smooth_far_subdivisions") + orders:
            value, least = getattr(self, name), 2 if name in orders else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"CentredRule {name} must be an integer >= {least} (got {value!r})")
        for name in ("switch", "smooth_switch"):
            if not getattr(self, name) > 1:
                raise ValueError(
                    f"CentredRule {name} must be > 1 body radius (got {getattr(self, name)}): the fan "
                    "is the exact rule wherever the centre is near or inside the body"
                )

    @property
    def rule(self) -> tuple[int, int]:
        return int(self.far_order), int(self.far_subdivisions)

    def node_rule(self, smooth: bool) -> tuple[int, ...]:
        if smooth:
            return int(self.smooth_far_order), int(self.smooth_far_subdivisions)
        return int(self.far_order), int(self.far_subdivisions), True  # symmetric where tabulated

    def needs_edges(self) -> bool:
        return True

    def body_frame(self, body, vb: Float[Array, 2], w: Float[Array, ""]):
        switch = self.switch if body.density_fn is None else self.smooth_switch
        return about_centre(
            body, vb, w, switch, lambda c: fan_integrals(body, c, int(self.along), int(self.radial))
        )


def fan_integrals(body, c: Float[Array, 2], along: int, radial: int):
    """G = int rho (r - c)/|r - c| dA and D = int rho |r - c| dA by the fan about c.

    **Arguments:** `body` (its `edges`, `edge_density` and, if any, density function),
    `c` the body-frame centre, `along` and `radial` the Gauss orders.

    **Returns:** (G (2,), D).
    """
    t, n, x1, x2, h, low, l_safe = edge_frames(body, c)
    if body.density_fn is None:
        # Constant per region: the radial moments are 1/2 and 1/3 and only the along-edge sums
        # of each edge are needed, sum_j alpha_j, beta_j, gamma_j (see `_along_edge`).
        a_sum, b_sum, c_sum = _constant_edge_sums(x1, x2, h, low, l_safe, along)
        hr = h * body.edge_density
        g_int = (0.5 * hr * a_sum) @ t + (0.5 * hr * b_sum) @ n
        return g_int, jnp.sum(hr * c_sum) / 3.0
    sigma, alpha, beta, gamma = _along_edge(x1, x2, h, low, l_safe, along)
    p = sigma[..., None] * t[:, None, :] + h[:, None, None] * n[:, None, :]  # (E, along, 2): r - c at z = 1
    zs, wz = _gauss01(radial)
    r = c + zs[None, None, :, None] * p[:, :, None, :] + body.com  # (E, along, radial, 2), as given
    rho = _density(body, r[..., 0], r[..., 1]) * body.edge_density[:, None, None]
    m1 = jnp.sum(rho * (wz * zs), axis=-1)  # int rho z dz
    m2 = jnp.sum(rho * (wz * zs**2), axis=-1)  # int rho z^2 dz
    hm1 = h[:, None] * m1
    g_int = jnp.sum(hm1 * alpha, axis=1) @ t + jnp.sum(hm1 * beta, axis=1) @ n
    d_int = jnp.sum(h[:, None] * m2 * gamma)
    return g_int, d_int


def edge_frames(body, c: Float[Array, 2]):
    """Each boundary edge seen from c: unit tangent t and outward normal n (E, 2), the ends
    x1, x2 along t from the foot of c, the signed distance h of c from the edge's line, the
    collapsing edges `low` and the lengths (1 for padded edges)."""
    a = body.edges[:, 0, :] - c
    d = body.edges[:, 1, :] - body.edges[:, 0, :]
    length = safe_sqrt(jnp.sum(d**2, axis=-1))
    l_safe = jnp.where(length > 0, length, 1.0)  # padded edges have no length and no density
    t = d / l_safe[:, None]
    n = jnp.stack([t[:, 1], -t[:, 0]], axis=-1)  # outward for counter-clockwise edges
    x1 = jnp.sum(a * t, axis=-1)
    h = jnp.sum(a * n, axis=-1)
    x2 = x1 + length
    low = jnp.abs(h) < _H_FLOOR * l_safe
    return t, n, x1, x2, h, low, l_safe


def _sinh_rule(x1, x2, h, low, along: int):
    """sigma_j = |h| sinh t_j at the Gauss points t_j of [asinh(x1/|h|), asinh(x2/|h|)], the
    weights W_j and the interval length (E,).

    sinh(t_j) = (E_j - 1/E_j) / 2 with E_j = exp(t_j), and the exponentials come in pairs:
    Gauss-Legendre nodes are symmetric, x and 1 - x, so exp(tau1 + span x) = e1 exp(span x)
    and exp(tau1 + span (1 - x)) = e2 / exp(span x), where e1 = exp(tau1) and e2 = exp(tau2)
    are algebraic in x/|h|. Half the nodes need one exponential each, instead of every node
    a sinh (the transcendental functions were 60 % of the rule's cost). sigma_j keeps an
    absolute error of ulps of |h| cosh t_j, which is all its uses need.
    """
    ah = jnp.where(low, 1.0, jnp.abs(h))  # keeps the unused branch finite
    e1, e2 = _exp_asinh(x1 / ah), _exp_asinh(x2 / ah)
    span = jnp.log(e2 / e1)
    xs, ws = _gauss01(along)
    half = (along + 1) // 2  # the nodes x <= 1/2, the middle one included when `along` is odd
    e = jnp.exp(span[:, None] * xs[:half])
    big = jnp.concatenate([e1[:, None] * e, (e2[:, None] / e[:, : along // 2])[:, ::-1]], axis=1)
    return ah[:, None] * 0.5 * (big - 1.0 / big), span[:, None] * ws, span


def _exp_asinh(q):
    """exp(asinh q) = q + sqrt(1 + q^2), as 1 / (|q| + sqrt(1 + q^2)) for q < 0: no
    cancellation, and both branches finite (so are their derivatives, for the `where`)."""
    grow = jnp.abs(q) + jnp.sqrt(1.0 + q * q)
    return jnp.where(q >= 0, grow, 1.0 / grow)


def _grazing_span(x1, x2, h):
    """int dsigma / |p| = asinh(x2/|h|) - asinh(x1/|h|), and 0 at h = 0 (where it is multiplied by h^2)."""
    hs = jnp.where(h == 0, 1.0, jnp.abs(h))
    # log(exp(asinh(q2)) / exp(asinh(q1))): a log and two square roots, a fifth of two arcsinh.
    return jnp.where(h == 0, 0.0, jnp.log(_exp_asinh(x2 / hs) / _exp_asinh(x1 / hs)))


def _constant_edge_sums(x1, x2, h, low, l_safe, along: int):
    """Per edge: sum_j alpha_j, sum_j beta_j, sum_j gamma_j of `_along_edge`. Only sum W sigma
    and sum W sigma^2 need the nodes; the low edges' Gauss sums in sigma are exact here."""
    s_reg, wt, span = _sinh_rule(x1, x2, h, low, along)
    s0 = jnp.clip(0.0, x1, x2)
    a_low = (x2 - s0) - (s0 - x1)  # int sign(sigma) dsigma
    c_low = 0.5 * (x2 * jnp.abs(x2) - x1 * jnp.abs(x1))  # int |sigma| dsigma
    a_sum = jnp.where(low, a_low, jnp.sum(wt * s_reg, axis=1))
    b_sum = jnp.where(low, h * _grazing_span(x1, x2, h) * (x2 - x1) / l_safe, h * span)
    c_sum = jnp.where(low, c_low, jnp.sum(wt * s_reg**2, axis=1) + h**2 * span)
    return a_sum, b_sum, c_sum


def _along_edge(x1, x2, h, low, l_safe, along: int):
    """Along-edge nodes sigma (from the foot of c) and weights, (E, along) each, such that

        G_e = h sum_j m1_j (alpha_j t + beta_j n),    D_e = h sum_j m2_j gamma_j,

    m1, m2 the radial moments int rho z dz, int rho z^2 dz at node j. Regular edges: Gauss
    in t with sigma = |h| sinh t, so alpha = W sigma, beta = W h, gamma = W (sigma^2 + h^2).
    Edges with |h| below the floor (c on or within 1e-8 L of the edge's line): the sinh range
    is too long for the cosh^2 of D and its derivative in h, which is all that is left of a
    collapsing triangle; there p / |p| -> sign(sigma) t, so Gauss in sigma split at the
    foot gives the O(h) terms and the normal one, h^2 int m1 / |p| dsigma, is taken with the
    edge's mean m1 (error O(h^2 log h) of m1's variation, below 1e-15 of mu g m).
    """
    s_reg, wt, _ = _sinh_rule(x1, x2, h, low, along)
    # Low edges: Gauss on [x1, s0] and [s0, x2], s0 the foot clipped to the edge.
    half = along // 2
    (xa, wa), (xb, wb) = _gauss01(half), _gauss01(along - half)
    s0 = jnp.clip(0.0, x1, x2)
    s_low = jnp.concatenate([x1[:, None] + (s0 - x1)[:, None] * xa, s0[:, None] + (x2 - s0)[:, None] * xb], 1)
    w_low = jnp.concatenate([(s0 - x1)[:, None] * wa, (x2 - s0)[:, None] * wb], 1)
    span = _grazing_span(x1, x2, h)
    lw = low[:, None]
    sigma = jnp.where(lw, s_low, s_reg)
    alpha = jnp.where(lw, w_low * jnp.sign(s_low), wt * s_reg)
    beta = jnp.where(lw, w_low * (h * span / l_safe)[:, None], wt * h[:, None])
    gamma = jnp.where(lw, w_low * jnp.abs(s_low), wt * (s_reg**2 + h[:, None] ** 2))
    return sigma, alpha, beta, gamma


def _density(body, x, y):
    if body.density_params is None:
        rho = body.density_fn(x, y)
    else:
        rho = body.density_fn(x, y, body.density_params)
    return jnp.broadcast_to(jnp.asarray(rho, dtype=x.dtype), x.shape)
