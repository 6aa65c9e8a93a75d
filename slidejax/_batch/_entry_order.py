"""Which goals cost alike: the order in which a wave's goals enter the lanes.

A cycle of the lanes (`_lanes.py`) runs until its slowest lane's simulation has stopped, so
the lanes of one cycle should need about as many ODE steps each. That number is set mostly
by the goal: by its turn |theta| above all (correlation 0.91 with the steps of a plan's
simulations, paper triangle), then by the direction and length of its slide. A warm wave's
goals are predicted by a least-squares fit, on a few smooth features of the goal, of the
steps per simulation of the goals already solved (`fit`); the first wave's by |theta|.
Goals enter in descending order of prediction, longest first, so that a wave's last
cycles, when lanes run empty, hold the cheapest goals (longest processing time first).
Measured at N = 10,000 on two threads (same run as the order it replaced, the nearest
solved neighbour's total steps, ascending): lane utilisation 79 % -> 87 % (triangle) and
81 % -> 89 % (pentagon), 9 % fewer executed steps.

The order changes no answer: a lane's arithmetic does not depend on its neighbours.
"""

from __future__ import annotations

import numpy as np

_MIN_ROWS_PER_FEATURE = 4  # fewer solved goals than this per feature: |theta| alone


def features(goals_local: np.ndarray) -> np.ndarray:
    """(N, 12) smooth features of start-frame goals: turn, slide length and direction."""
    x, y, theta = goals_local[:, 0], goals_local[:, 1], goals_local[:, 2]
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    turn = np.abs(theta)
    return np.stack(
        [
            np.ones_like(r),
            turn,
            theta**2,
            turn**3,
            theta,
            r,
            np.sqrt(r),
            np.cos(phi),
            np.sin(phi),
            np.cos(2 * phi),
            np.sin(2 * phi),
            turn * np.sqrt(r),
        ],
        axis=1,
    )


def steps_per_simulation(steps: np.ndarray, skip: int) -> np.ndarray:
    """Mean ODE steps of each row's simulations after its first `skip` (the guess rounds;
    all of them where the row has no more), from `Plan.steps` rows (-1: none)."""
    later = steps[:, skip:]
    n_later = np.sum(later >= 0, axis=1)
    use_all = n_later == 0
    total = np.where(use_all, np.sum(np.maximum(steps, 0), axis=1), np.sum(np.maximum(later, 0), axis=1))
    count = np.where(use_all, np.sum(steps >= 0, axis=1), n_later)
    return total / np.maximum(count, 1)


def fit(goals_local: np.ndarray, steps: np.ndarray):
    """Least-squares coefficients of steps per simulation on `features`, or None where
    there are too few finite rows to fit them."""
    f = features(goals_local)
    ok = np.all(np.isfinite(f), axis=1) & np.isfinite(steps)
    if np.sum(ok) < _MIN_ROWS_PER_FEATURE * f.shape[1]:
        return None
    return np.linalg.lstsq(f[ok], steps[ok], rcond=None)[0]


def entry_order(goals_local: np.ndarray, model=None) -> np.ndarray:
    """Indices of `goals_local` in the order they should enter the lanes: descending
    predicted steps (by `model` from `fit`, or by |theta| where it is None); stable."""
    if model is None:
        predicted = np.abs(goals_local[:, 2])
    else:
        predicted = features(goals_local) @ model
    return np.argsort(-predicted, kind="stable")
