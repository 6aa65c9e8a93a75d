"""Coulomb friction spread over the contact area: force and torque, paper eqs. (1)-(7).

Two interchangeable strategies, chosen per body with `friction=`:

- `GaussQuadrature`: the paper's App. B. A static node cloud (positions, masses) is built
  once with the body; one evaluation is a single vectorised reduction over it.
- `EdgeIntegrals`: exact friction for piecewise-constant density, from closed-form edge
  integrals (divergence theorem about the instantaneous centre of rotation).

Both work in the body frame; `friction` rotates in and out of the world frame.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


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


class GaussQuadrature(eqx.Module):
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

    def needs_edges(self) -> bool:
        return False

    def body_frame(self, body, vb: Float[Array, 2], w: Float[Array, ""]):
        return node_sum(body, vb, w)


def node_sum(body, vb, w):
    """Body-frame friction from the node cloud, eqs. (1)-(7); result already times -mu g."""
    x, y = body.nodes[:, 0], body.nodes[:, 1]
    ux = vb[0] - w * y  # eq. (4) in the body frame
    uy = vb[1] + w * x  # eq. (5)
    inv = safe_rsqrt(smoothed_square(ux**2 + uy**2, body.node_smoothing2 * w**2))  # eq. (7)
    mw = body.node_mass * inv
    fx, fy = jnp.sum(mw * ux), jnp.sum(mw * uy)
    t = jnp.sum(mw * (x * uy - y * ux))  # eq. (6): r x v_i
    k = -body.mu * body.g
    return k * jnp.stack([fx, fy]), k * t


class EdgeIntegrals(eqx.Module):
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

    def body_frame(self, body, vb, w):
        speed2 = vb[0] ** 2 + vb[1] ** 2
        far = speed2 >= (self.switch * body.radius * w) ** 2
        w_safe = jnp.where(far, 1.0, w)
        c = jnp.stack([-vb[1], vb[0]]) / w_safe  # v_b + w z x (r - c) = 0 at r = c
        grad_int, dist_int = _edge_integrals(body.edges, body.edge_density, c)
        sign = jnp.sign(w_safe)
        k = -body.mu * body.g
        f_edge = k * sign * jnp.stack([-grad_int[1], grad_int[0]])
        t_edge = k * sign * (dist_int + jnp.dot(c, grad_int))
        f_gauss, t_gauss = node_sum(body, vb, w)
        return jnp.where(far, f_gauss, f_edge), jnp.where(far, t_gauss, t_edge)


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


class PointSupports(eqx.Module):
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


def friction(body, velocity, theta) -> Float[Array, 3]:
    """World-frame friction force and torque about the COM: (F_X, F_Y, T), eqs. (1)-(3).

    **Arguments:**
    - `body`: a `Body`.
    - `velocity`: world-frame (Xd, Yd, w) of the COM and the spin.
    - `theta`: orientation of the body frame.
    """
    velocity = jnp.asarray(velocity)
    cth, sth = jnp.cos(theta), jnp.sin(theta)
    vx, vy, w = velocity[0], velocity[1], velocity[2]
    vb = jnp.stack([cth * vx + sth * vy, -sth * vx + cth * vy])
    fb, t = body.friction.body_frame(body, vb, w)
    return jnp.stack([cth * fb[0] - sth * fb[1], sth * fb[0] + cth * fb[1], t])
