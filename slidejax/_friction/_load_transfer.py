"""Load transfer: the contact pressure tilts when the centre of mass sits above the table.

A body of thickness has its COM at height h above the contact plane. Friction acts in
that plane, h below the COM, so its moment about the COM's horizontal axes must be met by
the normal pressure's first moment (quasi-static: the body neither pitches nor rolls).
With r the body-frame position in the plane from the COM's ground projection, pressure
p(r) and friction force density f(r), the horizontal moments about the COM vanish when

    int p r dA = -h int f dA = -h F.

The pressure is the static one with a linear tilt, p = rho g (1 + k . r): a rigid body on a
uniform elastic foundation (a hydroelastic half-space) for uniform density, and the same
relative tilt of each piece's load otherwise. Its total stays m g (int rho r dA = 0 about
the COM). Friction is linear in the pressure, so F = F0 + R k, with F0 the untilted force
and R's columns the friction of the densities rho x and rho y. Then

    g J k = -h (F0 + R k)   =>   (g J + h R) k = -h F0,      J = int rho r r^T dA,

a 2 x 2 system at every right-hand-side evaluation. Braking loads the front: moving along
+x, F0 points along -x, so k_x > 0 and the pressure rises ahead of the COM.

The friction of rho x is that of a smooth density, so each strategy keeps its own rule:
the centred rule fans it (in closed form for the linear factor on constant pieces), the
node sums weigh their nodes; `_tilted` computes F0 and R in one pass over the shared
geometry. h = 0 gives k = 0 exactly, so F and T are the untilted ones to the bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._centred import CentredRule
from ._gauss import GaussQuadrature
from ._supports import PointSupports
from ._tilted import channel_friction

# Strategies whose friction is a sum or rule over the pressure, so that a linear factor
# on the density is a density they integrate (`EdgeIntegrals` is closed-form for constant
# density only; a `LimitSurface` has no pressure).
TILTING = (CentredRule, GaussQuadrature, PointSupports)


def tilt_response(body, vb, w) -> tuple[Float[Array, "2 2"], Float[Array, " 2"]]:
    """Friction of the densities rho x and rho y (body frame): R (2, 2) with the force of
    rho x in column 0 and of rho y in column 1, and the torques (2,). Already times -mu g."""
    forces, torques = channel_friction(body, vb, w)
    return forces[1:].T, torques[1:]


def second_moment(body) -> Float[Array, "2 2"]:
    """J = int rho r r^T dA about the COM, from the body's node cloud (exact to degree 2 for
    constant pieces; the feet themselves for `Body.points`)."""
    r = body.nodes
    return jnp.einsum("n,ni,nj->ij", body.node_mass, r, r)


def tilt(body, vb, w):
    """The tilt k (body frame, 1/m) from the moment balance above, and the tilted friction.

    **Returns:** (k (2,), F (2,), T): F and T body-frame, as `AbstractFriction.body_frame`'s.
    """
    forces, torques = channel_friction(body, vb, w)  # one pass (`_tilted`)
    f0, t0, resp, t_resp = forces[0], torques[0], forces[1:].T, torques[1:]
    h = body.com_height
    k = _solve2(body.g * second_moment(body) + h * resp, -h * f0)
    return k, f0 + resp @ k, t0 + t_resp @ k


def _solve2(a: Float[Array, "2 2"], b: Float[Array, " 2"]) -> Float[Array, " 2"]:
    """a^-1 b by Cramer's rule: at every right-hand side, where LAPACK's call (and its
    pivoting) costs more than the arithmetic. a is g J + h R, J positive definite and h R
    a small perturbation of it (mu h against the radius of gyration), far from singular."""
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return jnp.stack([a[1, 1] * b[0] - a[0, 1] * b[1], a[0, 0] * b[1] - a[1, 0] * b[0]]) / det


def lift_margin(body, k: Float[Array, 2]) -> Float[Array, ""]:
    """min over the contact's corners of 1 + k . r: the pressure factor, linear, is least at
    a corner of the support; below 0 an edge lifts (the body tips or hops)."""
    return jnp.min(1.0 + _corners(body) @ k)


def lift_bound(body) -> Float[Array, ""]:
    """A lower bound of `lift_margin` over every motion: 1 - h mu m max_corners |J^-1 r|.

    The balance is g J k = -h F with F = F0 + R k the tilted friction, and while the pressure
    is nowhere negative |F| <= mu int p dA = mu m g. So k . r = -(h / g) (J^-1 r) . F >=
    -h mu m |J^-1 r| at each corner r, and where this bound is positive the margin cannot
    reach 0 (it starts above the bound and would have to pass it). For the paper's triangle
    at h = 10 mm and mu 0.5 it is about 0.7: no slide can lift an edge, whatever its speed.
    """
    corners = _corners(body)
    reach = jnp.linalg.norm(jax.vmap(lambda r: _solve2(second_moment(body), r))(corners), axis=1)
    return 1.0 - body.com_height * body.mu * body.mass * jnp.max(reach)


def _corners(body):
    feet = isinstance(body.friction, PointSupports) or not body.outlines
    return body.nodes if feet else jnp.concatenate(body.outlines)
