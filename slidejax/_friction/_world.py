"""World-frame friction: rotate the velocity into the body frame, ask the strategy, rotate back."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._frames import rotate, unrotate


def friction(body, velocity, theta) -> Float[Array, 3]:
    """World-frame friction force and torque about the COM: (F_X, F_Y, T), eqs. (1)-(3).

    **Arguments:**
    - `body`: a `Body`.
    - `velocity`: world-frame (Xd, Yd, w) of the COM and the spin.
    - `theta`: orientation of the body frame.
    """
    velocity = jnp.asarray(velocity)
    fb, t = body.friction.body_frame(body, unrotate(velocity[:2], theta), velocity[2])
    f = rotate(fb, theta)
    return jnp.stack([f[0], f[1], t])
