"""Warm starts for a batch: plan a spread-out share of the goals first, then start every
other goal from its nearest solved neighbour.

A solved neighbour (goal g_n, velocity v_n, Jacobian J_n = d(final pose)/d(velocity) at
v_n, all start frame) predicts v = v_n + J_n^-1 (g - g_n): one Newton step from the
neighbour's solution, taken with no simulation, and the first-order term of the implicit
function v*(g), whose derivative dv*/dg is J^-1. Broyden (`initial_jacobian="given"`)
also starts from J_n instead of a finite-difference or model Jacobian.

Waves: the first `first` goals (a fixed, deterministic spread: a seeded permutation) are
planned from the automatic guess; each later wave, `growth` times larger, is warm-started
from every goal solved before it, so neighbours grow closer wave by wave.
"""

from __future__ import annotations

import numpy as np


def waves(rows: np.ndarray, first: int, growth: float, seed: int = 0) -> list[np.ndarray]:
    """Split `rows` into waves: `first` rows, then growing by `growth` (the last takes the rest)."""
    order = rows[np.random.default_rng(seed).permutation(rows.size)]
    at = min(max(1, int(first)), order.size)
    out = [order[:at]]
    while at < order.size:
        # each wave as large as everything solved before it times (growth - 1)
        size = max(1, int(np.ceil(at * (growth - 1.0)))) if growth > 1 else order.size
        out.append(order[at : at + size])
        at += size
    return out


def nearest(points: np.ndarray, anchors: np.ndarray, length: float, block: int = 2048) -> np.ndarray:
    """Index of the nearest anchor for each point; the angle is weighed as `length` metres."""
    w = np.array([1.0, 1.0, length])
    p, a = points * w, anchors * w
    out = np.empty(points.shape[0], np.int64)
    a2 = np.sum(a**2, axis=1)
    for i in range(0, p.shape[0], block):
        q = p[i : i + block]
        d2 = a2[None, :] - 2.0 * q @ a.T
        out[i : i + block] = np.argmin(d2, axis=1)
    return out


def predict(goal_local, anchor_goal, anchor_velocity, anchor_jacobian):
    """(velocities, Jacobians): one Newton step from each neighbour's solution, start frame.

    A step that is not finite, or longer than the neighbour's velocity itself (the
    neighbour is too far for a linear prediction), falls back to the neighbour's velocity.
    """
    dg = goal_local - anchor_goal
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(anchor_jacobian)
        usable = np.isfinite(cond) & (cond < 1e12)
        jac = np.where(usable[:, None, None], anchor_jacobian, np.eye(3))
        step = np.linalg.solve(jac, dg[:, :, None])[:, :, 0]
        step[~usable] = np.nan
    size = np.linalg.norm(step, axis=1)
    bad = ~np.isfinite(size) | (size > np.linalg.norm(anchor_velocity, axis=1))
    step[bad] = 0.0
    return anchor_velocity + step, anchor_jacobian
