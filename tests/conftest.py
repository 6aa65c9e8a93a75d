"""Shared fixtures: the bodies of the paper's Sec. 5 (Li & Payandeh), built once per module."""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import slidejax as sj  # noqa: E402

MU = 0.5
G = 9.8
RHO = 200.0

ANGLE_A = np.pi / 6
TRIANGLE = [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(ANGLE_A), 0.17 * np.sin(ANGLE_A))]
RECTANGLE = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.1), (0.0, 0.1)]
PENTAGON = [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)]
UNEVEN = [
    ([(0.0, 0.0), (0.1, 0.0), (0.1, 0.1), (0.0, 0.1)], 100.0),
    ([(0.1, 0.0), (0.2, 0.0), (0.2, 0.1), (0.1, 0.1)], 200.0),
]
# A non-convex L: a 0.2 x 0.05 foot and a 0.05 x 0.15 upright on its left end.
L_SHAPE = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.05), (0.05, 0.05), (0.05, 0.2), (0.0, 0.2)]


@pytest.fixture(scope="module")
def triangle():
    return sj.Body.polygon(TRIANGLE, RHO, MU, G)


@pytest.fixture(scope="module")
def rectangle():
    return sj.Body.polygon(RECTANGLE, RHO, MU, G)


@pytest.fixture(scope="module")
def pentagon():
    return sj.Body.polygon(PENTAGON, RHO, MU, G)


@pytest.fixture(scope="module")
def uneven_rectangle():
    return sj.Body.regions(UNEVEN, MU, G)
