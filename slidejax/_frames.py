"""Rigid motions of the plane: rotations, the start frame and the world frame.

The planning problem is invariant under rigid motions, so slides are solved from the origin
(the *start frame*: the world seen from the start pose) and moved back onto the start pose
(the *world frame*). A pose is (X, Y, theta), a velocity (Xd, Yd, w); only their first two
components rotate, and an angle difference is never wrapped.

Every function acts on the last axis and broadcasts over the leading ones, so one call
moves a single pose, or a batch of N against N starts (or against one). On numpy arrays
and Python numbers the arithmetic is numpy's (the batch engine's host bookkeeping, the
plots); on anything else, jax traced or not, it is `jax.numpy`'s.
"""

from __future__ import annotations

from types import ModuleType

import jax.numpy as jnp
import numpy as np


def array_namespace(*arrays) -> ModuleType:
    """numpy when every argument is a host value (no compilation), else jax.numpy."""
    host = (np.ndarray, np.generic, int, float)
    return np if all(isinstance(a, host) for a in arrays) else jnp


def rotation(theta):
    """The 2 x 2 matrix R(theta) of a counter-clockwise turn by theta (a scalar)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def rotate(vector, theta):
    """R(theta) v for vectors v (..., 2): from the frame turned by theta to the world.

    **Arguments:** `vector` (..., 2); `theta` (...) broadcasting against `vector[..., 0]`.
    """
    xp = array_namespace(vector, theta)
    c, s = xp.cos(theta), xp.sin(theta)
    x, y = vector[..., 0], vector[..., 1]
    return xp.stack([c * x - s * y, s * x + c * y], axis=-1)


def unrotate(vector, theta):
    """R(theta)^T v for vectors v (..., 2): a world vector in the frame turned by theta (a
    body's own frame when theta is its orientation)."""
    xp = array_namespace(vector, theta)
    c, s = xp.cos(theta), xp.sin(theta)
    x, y = vector[..., 0], vector[..., 1]
    return xp.stack([c * x + s * y, -s * x + c * y], axis=-1)


def to_start_frame(pose, start):
    """World poses (..., 3) seen from the start poses (..., 3): the start at the origin."""
    xp = array_namespace(pose, start)
    with np.errstate(invalid="ignore"):  # quiet as jax: the batch engine never plans non-finite rows
        d = unrotate(pose[..., :2] - start[..., :2], start[..., 2])
        return xp.concatenate([d, pose[..., 2:3] - start[..., 2:3]], axis=-1)


def to_world(pose, start):
    """Start-frame poses (..., 3), slides from the origin, moved onto the start poses: undoes
    `to_start_frame`."""
    xp = array_namespace(pose, start)
    return xp.concatenate(
        [start[..., :2] + rotate(pose[..., :2], start[..., 2]), start[..., 2:3] + pose[..., 2:3]], axis=-1
    )


def velocity_to_start_frame(velocity, start):
    """World velocities (..., 3) in the frames of the start poses (..., 3); the spin is unchanged."""
    xp = array_namespace(velocity, start)
    return xp.concatenate([unrotate(velocity[..., :2], start[..., 2]), velocity[..., 2:3]], axis=-1)


def velocity_to_world(velocity, start):
    """Start-frame velocities (..., 3) back in the world frame: undoes `velocity_to_start_frame`."""
    xp = array_namespace(velocity, start)
    return xp.concatenate([rotate(velocity[..., :2], start[..., 2]), velocity[..., 2:3]], axis=-1)
