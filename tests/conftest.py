"""Shared fixtures: the bodies of the paper's Sec. 5 (Li & Payandeh), built once per module."""

import os
import pathlib
import tempfile

# Equinox's runtime checks compile to host callbacks, which JAX never writes to its
# persistent cache; every solve here runs with throw=False, so NaN mode changes no result.
os.environ.setdefault("EQX_ON_ERROR", "nan")
# The library keeps compiled executables in the user's cache by default: keep the tests' own.
os.environ.setdefault("SLIDEJAX_CACHE_DIR", tempfile.mkdtemp(prefix="slidejax-tests-"))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# Many tests build the same compiled programs through different closures (and the xdist
# workers build the same ones twice): JAX's persistent cache lets them share the work.
_CACHE = os.environ.get("SLIDEJAX_TEST_CACHE", str(pathlib.Path(__file__).parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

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
