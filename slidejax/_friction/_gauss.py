"""The paper's body-fixed Gauss node cloud (App. B): `GaussQuadrature` and its node sum."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._base import AbstractFriction
from ._common import safe_rsqrt, smoothed_square


class GaussQuadrature(AbstractFriction):
    """Fixed-order Gauss-Legendre on each triangle through the collapsed transform.

    **Arguments:**
    - `order`: Gauss points per direction on each (sub-)triangle (order**2 nodes).
    - `subdivisions`: each triangle is split into subdivisions**2 congruent ones first.
      Because v/|v| jumps at the instantaneous centre of rotation, accuracy is bought by
      more nodes, not a higher order (error ~ 1/N once the centre is inside the body).
    - `smoothing`: node i's unit velocity is v_i / sqrt(B + delta^2 exp(-B / delta^2)),
      B = |v_i|^2, delta = smoothing * h_i * |w|, h_i = sqrt(area owned by the node).
      This spreads each node's jump over about one node spacing of travel of the rotation
      centre, so adaptive ODE solvers do not grind as the centre sweeps across the cloud.
      Nodes farther than a few spacings from the centre are untouched (to e^-(B/delta^2)),
      and the change near the centre vanishes as the nodes are refined. 0: the plain sum.
    """

    order: int = 3
    subdivisions: int = 4
    smoothing: float = 1.0

    def __check_init__(self):
        if int(self.order) < 2:
            raise ValueError(f"GaussQuadrature order must be >= 2 (got {self.order})")
        if int(self.subdivisions) < 1:
            raise ValueError(f"GaussQuadrature subdivisions must be >= 1 (got {self.subdivisions})")
        if not self.smoothing >= 0:
            raise ValueError(f"GaussQuadrature smoothing must be >= 0 (got {self.smoothing})")

    @property
    def rule(self) -> tuple[int, int]:
        return int(self.order), int(self.subdivisions)

    @property
    def node_smoothing(self) -> float:
        return float(self.smoothing)

    @property
    def mass_from_cloud(self) -> bool:
        return True  # App. A: the cloud that gives the friction gives the mass properties

    def needs_edges(self) -> bool:
        return False

    def body_frame(self, body, vb: Float[Array, 2], w: Float[Array, ""]):
        return node_sum(body, vb, w)


def node_sum(body, vb, w, node_mass=None):
    """Body-frame friction from the node cloud, eqs. (1)-(7); result already times -mu g.

    `node_mass` (..., N), default the body's: other loads on the same nodes (the tilted
    pressure's, `_load_transfer`), each row one force (..., 2) and torque (...)."""
    x, y = body.nodes[:, 0], body.nodes[:, 1]
    ux = vb[0] - w * y  # eq. (4) in the body frame
    uy = vb[1] + w * x  # eq. (5)
    speed2 = ux**2 + uy**2
    if body.friction.node_smoothing:  # static; without smoothing its exponential is e^-inf = 0
        speed2 = smoothed_square(speed2, body.node_smoothing2 * w**2)
    inv = safe_rsqrt(speed2)  # eq. (7)
    mw = (body.node_mass if node_mass is None else node_mass) * inv
    fx, fy = jnp.sum(mw * ux, axis=-1), jnp.sum(mw * uy, axis=-1)
    t = jnp.sum(mw * (x * uy - y * ux), axis=-1)  # eq. (6): r x v_i
    k = -body.mu * body.g
    return k * jnp.stack([fx, fy], axis=-1), k * t
