"""What `identify` compares: observed poses of each trial, rest poses or whole trajectories.

A trial is an initial velocity and start pose with what was observed of the slide: either
only the pose where the body came to rest, or poses at given times (motion capture at
100 Hz, video frames), the rest pose being the special case of one observation after the
stop. Trials may have different numbers of samples: they are padded to one length with a
mask, so that all trials share one compiled, vmapped simulation.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._dynamics._simulate import SolverSettings, simulate
from .._frames import rotate


class Observations(eqx.Module):
    """Observed poses of K trials, padded to n samples each.

    **Fields:** `times` (K, n) or None for rest poses; `poses` (K, n, 3) (n = 1 for rest
    poses); `mask` (K, n), 1.0 where a sample was observed, 0.0 in the padding.
    """

    times: Float[Array, "k n"] | None
    poses: Float[Array, "k n 3"]
    mask: Float[Array, "k n"]

    @property
    def count(self) -> int:
        """Number of observed poses (the loss is the mean over them)."""
        return int(np.sum(np.asarray(self.mask)))


def observations(value, k: int, name: str = "observations") -> Observations:
    """Parse rest poses (K, 3) or a sequence of K (times (n_k,), poses (n_k, 3)) pairs."""
    arr = _as_rest_poses(value)
    if arr is not None:
        if arr.shape != (k, 3):
            raise ValueError(f"{name} must have shape ({k}, 3) like velocities, got shape {arr.shape}")
        _check_finite(name, arr)
        return Observations(None, jnp.asarray(arr[:, None, :]), jnp.ones((k, 1)))
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != k:
        raise ValueError(
            f"{name} must be ({k}, 3) rest poses or {k} (times, poses) pairs, one per velocity; "
            f"got {value!r:.80}"
        )
    ts, ps = [], []
    for i, trial in enumerate(value):
        try:
            t, p = trial
            t, p = np.asarray(t, dtype=np.float64), np.asarray(p, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{i}] must be a (times (n,), poses (n, 3)) pair") from None
        if t.ndim != 1 or len(t) == 0 or p.shape != (len(t), 3):
            raise ValueError(
                f"{name}[{i}]: times (n,), n >= 1, and poses (n, 3); got {t.shape} and {p.shape}"
            )
        _check_finite(f"{name}[{i}]", t)
        _check_finite(f"{name}[{i}]", p)
        if t[0] < 0 or np.any(np.diff(t) < 0):
            raise ValueError(f"{name}[{i}] times must be >= 0 and non-decreasing (s since the start)")
        ts.append(t)
        ps.append(p)
    n = max(len(t) for t in ts)
    times = np.stack([np.pad(t, (0, n - len(t)), mode="edge") for t in ts])
    poses = np.stack([np.pad(p, ((0, n - len(p)), (0, 0)), mode="edge") for p in ps])
    mask = np.stack([np.arange(n) < len(t) for t in ts]).astype(np.float64)
    return Observations(jnp.asarray(times), jnp.asarray(poses), jnp.asarray(mask))


def _as_rest_poses(value):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return arr if arr.ndim == 2 else None


def _check_finite(name, arr):
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf); drop or repair those trials")


def com_frame(offset, start, velocity):
    """Start pose and velocity of a reference point -> the COM's (what `simulate` takes).

    `offset` is the COM minus the reference point, in the body's orientation-free frame
    (the as-given frame axes): zero for the COM frame, `body.com` for the as-given origin.
    """
    c = rotate(offset, start[2])
    spin = velocity[2] * jnp.stack([-c[1], c[0]])  # w z x c
    return start.at[:2].add(c), velocity.at[:2].add(spin)


def reference_pose(offset, pose):
    """COM pose -> pose of the reference point: point = COM - R(theta) offset."""
    return pose.at[:2].add(-rotate(offset, pose[2]))


def predict(body, velocities, starts, times, as_given, settings: SolverSettings, adjoint):
    """Poses (K, n, 3) at the observation times (n = 1: the rest pose) and statuses (K,).

    `as_given` 1.0: poses of the as-given frame, 0.0: of the COM. The frame is a traced
    number, not a static switch, so both frames share one compilation.
    """
    offset = as_given * body.com

    def one(v, s, ts):
        s, v = com_frame(offset, s, v)
        traj = simulate(body, v, s, ts=ts, settings=settings, adjoint=adjoint)
        if ts is None:
            poses = traj.final_pose[None]
        else:
            assert traj.states is not None  # recorded at `ts`
            poses = traj.states[:, :3]
        return jax.vmap(lambda p: reference_pose(offset, p))(poses), traj.status

    if times is None:
        return jax.vmap(lambda v, s: one(v, s, None))(velocities, starts)
    return jax.vmap(one)(velocities, starts, times)
