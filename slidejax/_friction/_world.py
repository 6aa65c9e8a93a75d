"""World-frame friction: rotate the velocity into the body frame, ask the strategy, rotate back."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._frames import rotate, unrotate
from ._load_transfer import tilt


def friction(body, velocity, theta) -> Float[Array, 3]:
    """World-frame friction force and torque about the COM: (F_X, F_Y, T), eqs. (1)-(3).

    With a `com_height` the pressure tilts with the friction (`_load_transfer`).

    **Arguments:**
    - `body`: a `Body`.
    - `velocity`: world-frame (Xd, Yd, w) of the COM and the spin.
    - `theta`: orientation of the body frame.
    """
    velocity = jnp.asarray(velocity)
    vb = unrotate(velocity[:2], theta)
    if body.load_transfer:  # static: a body built without com_height runs the paper's model
        _, fb, t = tilt(body, vb, velocity[2])
    else:
        fb, t = body.friction.body_frame(body, vb, velocity[2])
    f = rotate(fb, theta)
    return jnp.stack([f[0], f[1], t])
