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
A triangle that collapses (c on the edge's line, h = 0) still has a derivative in c (its
area grows like h): it is evaluated at |h| = `_H_FLOOR` L and scaled by h / that, which
keeps both the value and the derivative right to O(_H_FLOOR).

Far from the body (near pure translation) the triangles grow and cancel; there the smooth
integrand goes to the body-fixed Gauss cloud (`node_sum`), as in `EdgeIntegrals`.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._base import AbstractFriction
from ._common import safe_sqrt
from ._gauss import node_sum

_H_FLOOR = 1e-12  # |h| / L below which an edge's triangle is evaluated at that height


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
    move with the instantaneous centre. No smoothing: the result is smooth in c.

    **Arguments:**
    - `along`: Gauss points in t along each boundary edge. 16 gives the force and torque of
      constant pieces to ~1e-13 of mu g m (torque over L = sqrt(I/m)) for c anywhere inside,
      on or near the boundary (12: 1e-9, the torque's cosh^2 integrand is the harder one).
    - `radial`: Gauss points in z from c to each edge, used only for a density function
      (constant pieces have exact radial moments). For rho = 200 (1 + 3x + 2y^2 + 0.5 sin 20x)
      on the paper's 0.2 m triangle and pentagon, 10 (with `along` 16) gives ~1e-12 inside
      and 1e-12 at the switch (8: 1e-9 and 6e-9); a rho that varies faster along the rays
      from c (up to `smooth_switch` radii long) needs more, about two per extra oscillation.
    - `switch`, `smooth_switch`: |c| / body radius beyond which the body-fixed cloud takes
      over, for constant pieces and for a density function. The fan's triangles grow with
      |c| and cancel (constant pieces lose ~(|c| / radius)^2 ulps), and along rays that long
      a density function needs ever more radial points; the cloud's error instead falls
      with |c|. Where they cross (benchmarks/friction_accuracy.py) both are ~1e-12.
    - `far_order`, `far_subdivisions`, `smooth_far_subdivisions`: the body-fixed
      collapsed-Gauss cloud used beyond the switch (subdivisions for a density function).
    """

    along: int = 16
    radial: int = 10
    switch: float = 8.0
    smooth_switch: float = 2.0
    far_order: int = 6
    far_subdivisions: int = 1
    smooth_far_subdivisions: int = 2

    def __check_init__(self):
        for name in ("along", "radial", "far_order", "far_subdivisions", "smooth_far_subdivisions"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"CentredRule {name} must be an integer >= 1 (got {value!r})")
        if int(self.far_order) < 2:
            raise ValueError(f"CentredRule far_order must be >= 2 (got {self.far_order})")
        for name in ("switch", "smooth_switch"):
            if not getattr(self, name) > 1:
                raise ValueError(
                    f"CentredRule {name} must be > 1 body radius (got {getattr(self, name)}): the fan "
                    "is the exact rule wherever the centre is near or inside the body"
                )

    @property
    def rule(self) -> tuple[int, int]:
        return int(self.far_order), int(self.far_subdivisions)

    def node_rule(self, smooth: bool) -> tuple[int, int]:
        return int(self.far_order), int(self.smooth_far_subdivisions if smooth else self.far_subdivisions)

    def needs_edges(self) -> bool:
        return True

    def body_frame(self, body, vb: Float[Array, 2], w: Float[Array, ""]):
        speed2 = vb[0] ** 2 + vb[1] ** 2
        switch = self.switch if body.density_fn is None else self.smooth_switch
        far = speed2 >= (switch * body.radius * w) ** 2
        w_safe = jnp.where(far, 1.0, w)
        c = jnp.stack([-vb[1], vb[0]]) / w_safe  # v_b + w z x (r - c) = 0 at r = c
        g_int, d_int = fan_integrals(body, c, int(self.along), int(self.radial))
        sign = jnp.sign(w_safe)
        k = -body.mu * body.g
        f_fan = k * sign * jnp.stack([-g_int[1], g_int[0]])
        t_fan = k * sign * (d_int + jnp.dot(c, g_int))
        f_far, t_far = node_sum(body, vb, w)
        return jnp.where(far, f_far, f_fan), jnp.where(far, t_far, t_fan)


def fan_integrals(body, c: Float[Array, 2], along: int, radial: int):
    """G = int rho (r - c)/|r - c| dA and D = int rho |r - c| dA by the fan about c.

    **Arguments:** `body` (its `edges`, `edge_density` and, if any, density function),
    `c` the body-frame centre, `along` and `radial` the Gauss orders.

    **Returns:** (G (2,), D).
    """
    a = body.edges[:, 0, :] - c
    d = body.edges[:, 1, :] - body.edges[:, 0, :]
    length = safe_sqrt(jnp.sum(d**2, axis=-1))
    l_safe = jnp.where(length > 0, length, 1.0)  # padded edges have no length and no density
    t = d / l_safe[:, None]
    n = jnp.stack([t[:, 1], -t[:, 0]], axis=-1)  # outward for counter-clockwise edges
    x1 = jnp.sum(a * t, axis=-1)
    h = jnp.sum(a * n, axis=-1)
    floor = _H_FLOOR * l_safe
    low = jnp.abs(h) < floor
    hd = jnp.where(low, jnp.where(h < 0, -floor, floor), h)  # the height the rule is laid out at
    scale = jnp.where(low, h / floor * jnp.where(h < 0, -1.0, 1.0), 1.0)
    ah = jnp.abs(hd)
    tau1 = jnp.arcsinh(x1 / ah)
    tau2 = jnp.arcsinh((x1 + length) / ah)
    xs, ws = _gauss01(along)
    tau = tau1[:, None] + (tau2 - tau1)[:, None] * xs[None, :]  # (E, along)
    wt = (tau2 - tau1)[:, None] * ws[None, :]
    sigma = ah[:, None] * jnp.sinh(tau)  # along-edge coordinate from the foot of c
    p = sigma[..., None] * t[:, None, :] + hd[:, None, None] * n[:, None, :]  # (E, along, 2)
    if body.density_fn is None:
        m1 = 0.5 * body.edge_density[:, None]
        m2 = body.edge_density[:, None] / 3.0
    else:
        zs, wz = _gauss01(radial)
        r = c + zs[None, None, :, None] * p[:, :, None, :] + body.com  # (E, along, radial, 2), as given
        rho = _density(body, r[..., 0], r[..., 1]) * body.edge_density[:, None, None]
        m1 = jnp.sum(rho * (wz * zs), axis=-1)  # int rho z dz
        m2 = jnp.sum(rho * (wz * zs**2), axis=-1)  # int rho z^2 dz
    weight = (scale * hd)[:, None] * wt
    g_int = jnp.sum((weight * m1)[..., None] * p, axis=(0, 1))
    d_int = jnp.sum(weight * m2 * (sigma**2 + hd[:, None] ** 2))
    return g_int, d_int


def _density(body, x, y):
    if body.density_params is None:
        rho = body.density_fn(x, y)
    else:
        rho = body.density_fn(x, y, body.density_params)
    return jnp.broadcast_to(jnp.asarray(rho, dtype=x.dtype), x.shape)
