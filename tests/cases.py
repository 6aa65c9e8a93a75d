"""The bodies and goal distributions that certified landings are checked on (tests and
`benchmarks/landing_check.py`): a paper body, a non-convex body and a smooth rho(x, y) body;
the benchmark's goals, broad goals from random starts, and long slides with large turns."""

from pathlib import Path

import numpy as np

import slidejax as sj

EXAMPLES = Path(sj.__file__).parent / "examples"
L_SHAPE = [(0, 0), (0.2, 0), (0.2, 0.05), (0.05, 0.05), (0.05, 0.2), (0, 0.2)]
PENTAGON = [(0, 0), (0.2, 0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)]
BODIES = ("triangle", "L", "smooth")
SMOOTH = {"smooth"}
DISTRIBUTIONS = ("benchmark", "broad", "long")


def smooth_rho(x, y):
    return 200.0 * (1.0 + 3.0 * x + 2.0 * y**2)


def make_body(name):
    if name == "triangle":
        return sj.load_body(EXAMPLES / "triangle.toml")
    if name == "L":
        return sj.Body.polygon(L_SHAPE, 200.0, 0.5, 9.8)
    return sj.Body.polygon(PENTAGON, smooth_rho, 0.5, 9.8)


def make_goals(kind, n, rng):
    """(goals, starts), world poses (N, 3)."""
    a = rng.uniform(-np.pi, np.pi, n)
    if kind == "benchmark":
        d, turn, starts = rng.uniform(0.3, 3.0, n), rng.uniform(-3.0, 3.0, n), np.zeros((n, 3))
    else:
        lo, hi, tmax = (0.02, 5.0, 8.0) if kind == "broad" else (5.0, 20.0, 20.0)
        d, turn = np.exp(rng.uniform(np.log(lo), np.log(hi), n)), rng.uniform(-tmax, tmax, n)
        starts = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    goals = starts + np.column_stack([d * np.cos(a), d * np.sin(a), turn])
    return goals, starts
