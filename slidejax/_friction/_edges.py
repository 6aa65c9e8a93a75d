"""Exact friction for piecewise-constant density from closed-form edge integrals."""

from __future__ import annotations

import jax.numpy as jnp

from ._about_centre import about_centre
from ._base import AbstractFriction
from ._common import safe_sqrt


class EdgeIntegrals(AbstractFriction):
    """Exact friction for piecewise-constant density (regions of constant rho).

    About the instantaneous centre c the unit velocity is sign(w) z x grad|r - c|, so by
    the divergence theorem the force is sign(w) z x (boundary integral of |r - c| n ds),
    and the torque uses  integral of |r - c| dA = (1/3) boundary integral of
    |r - c| (r - c).n ds. Each edge contributes a closed form. When c is far outside
    (`switch` body radii, i.e. near pure translation) those terms cancel badly, and the
    smooth integrand is left to a Gauss rule of `fallback_order` instead.
    """

    switch: float = 20.0
    fallback_order: int = 6

    @property
    def rule(self) -> tuple[int, int]:
        return int(self.fallback_order), 1

    @property
    def node_smoothing(self) -> float:
        return 0.0  # the Gauss branch only runs with c far outside the body

    def needs_edges(self) -> bool:
        return True

    def accepts_density_function(self) -> bool:
        return False

    def body_frame(self, body, vb, w):
        return about_centre(
            body, vb, w, self.switch, lambda c: _edge_integrals(body.edges, body.edge_density, c)
        )


def _edge_integrals(edges, density, c):
    """sum_e rho_e n_e L_e and (1/3) sum_e rho_e h_e L_e, L_e = int_e |r - c| ds.

    With s along the edge and h the signed distance of c from its line,
    int sqrt(s^2 + h^2) ds = (s R + h^2 asinh(s / |h|)) / 2, R = sqrt(s^2 + h^2).
    """
    a, b = edges[:, 0, :] - c, edges[:, 1, :] - c
    d = b - a
    length = jnp.sqrt(jnp.sum(d**2, axis=-1))
    t = d / length[:, None]
    n = jnp.stack([t[:, 1], -t[:, 0]], axis=-1)  # outward for counter-clockwise edges
    x1 = jnp.sum(a * t, axis=-1)
    x2 = x1 + length
    h = jnp.sum(a * n, axis=-1)
    h2 = h**2
    r1, r2 = safe_sqrt(x1**2 + h2), safe_sqrt(x2**2 + h2)
    ah = jnp.abs(h)
    pos = ah > 0
    ah_safe = jnp.where(pos, ah, 1.0)
    log_term = jnp.where(pos, h2 * (jnp.arcsinh(x2 / ah_safe) - jnp.arcsinh(x1 / ah_safe)), 0.0)
    line = 0.5 * (x2 * r2 - x1 * r1 + log_term)
    grad_int = jnp.sum((density * line)[:, None] * n, axis=0)
    dist_int = jnp.sum(density * h * line) / 3.0
    return grad_int, dist_int
