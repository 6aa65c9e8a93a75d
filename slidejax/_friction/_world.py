"""World-frame friction: rotate the velocity into the body frame, ask the strategy, rotate back."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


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
