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
the centred rule fans a density function (exact for the linear factor on constant
pieces), the node sums weigh their nodes. h = 0 gives k = 0 exactly, so F and T are the
untilted ones to the bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._centred import CentredRule
from ._gauss import GaussQuadrature
from ._supports import PointSupports

# Strategies whose friction is a sum or rule over the pressure, so that a linear factor
# on the density is a density they integrate (`EdgeIntegrals` is closed-form for constant
# density only; a `LimitSurface` has no pressure).
TILTING = (CentredRule, GaussQuadrature, PointSupports)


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


def tilt_response(body, vb, w) -> tuple[Float[Array, "2 2"], Float[Array, " 2"]]:
    """Friction of the densities rho x and rho y (body frame): R (2, 2) with the force of
    rho x in column 0 and of rho y in column 1, and the torques (2,). Already times -mu g."""
    forces, torques = jax.vmap(lambda e: body.friction.body_frame(_weighted(body, e), vb, w))(jnp.eye(2))
    return forces.T, torques


def second_moment(body) -> Float[Array, "2 2"]:
    """J = int rho r r^T dA about the COM, from the body's node cloud (exact to degree 2 for
    constant pieces; the feet themselves for `Body.points`)."""
    r = body.nodes
    return jnp.einsum("n,ni,nj->ij", body.node_mass, r, r)


def tilt(body, vb, w):
    """The tilt k (body frame, 1/m) from the moment balance above, and the tilted friction.

    **Returns:** (k (2,), F (2,), T): F and T body-frame, as `AbstractFriction.body_frame`'s.
    """
    f0, t0 = body.friction.body_frame(body, vb, w)
    resp, t_resp = tilt_response(body, vb, w)
    h = body.com_height
    k = jnp.linalg.solve(body.g * second_moment(body) + h * resp, -h * f0)
    return k, f0 + resp @ k, t0 + t_resp @ k


def lift_margin(body, k: Float[Array, 2]) -> Float[Array, ""]:
    """min over the contact's corners of 1 + k . r: the pressure factor, linear, is least at
    a corner of the support; below 0 an edge lifts (the body tips or hops)."""
    feet = isinstance(body.friction, PointSupports) or not body.outlines
    corners = body.nodes if feet else jnp.concatenate(body.outlines)
    return jnp.min(1.0 + corners @ k)
