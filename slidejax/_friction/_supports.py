"""Regularised Coulomb friction at discrete supports (`Body.points`)."""

from __future__ import annotations

import jax.numpy as jnp

from ._base import AbstractFriction
from ._common import safe_rsqrt, smoothed_square


class PointSupports(AbstractFriction):
    """Coulomb friction at discrete supports (feet) with given normal loads (`Body.points`).

    Foot i at r_i (body frame) carries N_i = m_i g, m_i = `node_mass`, and slides at
    v_i = v + w z x r_i. Exact Coulomb friction, -mu N_i v_i / |v_i|, jumps when the
    instantaneous centre of rotation crosses a foot, and a foot that should stick (the
    body pivoting about it) makes it chatter: an adaptive solver then grinds to a halt.
    So the law is regularised, v_i / sqrt(B + delta^2 exp(-B / delta^2)), B = |v_i|^2,
    like the smoothed node sum, with a velocity scale tied to the body's current speed,
    delta = smoothing * S, S = sqrt(|v|^2 + L^2 w^2), L^2 = I / m (the stop criterion's
    speed). A foot sliding faster than a few delta feels exact Coulomb friction (to
    e^-(B / delta^2)); a foot that would stick creeps instead, at a speed below about
    delta, which moves the final pose by O(smoothing) of the distance travelled while
    sticking. Because delta shrinks with S, the ODE's stiffness per unit of remaining speed
    is fixed, and a slide takes a bounded number of steps whatever its speed.

    **Arguments:**
    - `smoothing`: delta / S; > 0. Smaller is closer to exact stick-slip and costs steps
      in proportion to 1 / smoothing during a stick phase.
    """

    smoothing: float = 0.02

    def __check_init__(self):
        if not self.smoothing > 0:
            raise ValueError(
                f"PointSupports smoothing must be > 0 (got {self.smoothing}); exact Coulomb friction "
                "at a few points makes the adaptive ODE solver grind where a foot sticks"
            )

    @property
    def node_smoothing(self) -> float:
        return 0.0  # the scale is set per state in `body_frame`

    def needs_edges(self) -> bool:
        return False

    def body_frame(self, body, vb, w):
        s2 = vb[0] ** 2 + vb[1] ** 2 + (body.inertia / body.mass) * w**2
        return support_sum(body, vb, w, self.smoothing**2 * s2)


def support_sum(body, vb, w, delta2):
    """Body-frame friction of the supports, eqs. (1)-(7) as a sum over feet; times -mu g."""
    x, y = body.nodes[:, 0], body.nodes[:, 1]
    ux, uy = vb[0] - w * y, vb[1] + w * x  # eqs. (4)-(5)
    mw = body.node_mass * safe_rsqrt(smoothed_square(ux**2 + uy**2, delta2))
    k = -body.mu * body.g
    return k * jnp.stack([jnp.sum(mw * ux), jnp.sum(mw * uy)]), k * jnp.sum(mw * (x * uy - y * ux))
