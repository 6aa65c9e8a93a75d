"""Shared fixtures: the bodies of the paper's Sec. 5 (Li & Payandeh), built once per module."""

import os
import pathlib
import tempfile

# Equinox's runtime checks compile to host callbacks, which JAX never writes to its
# persistent cache; every solve here runs with throw=False, so NaN mode changes no result.
os.environ.setdefault("EQX_ON_ERROR", "nan")
# The suite is dominated by XLA compiling diffrax loops. XLA's classic CPU emitters (the
# library's own `_aot.CPU_OPTIONS`, used for most of its executables) compile them ~30 %
# faster than the MLIR fusion emitters, for code about as fast (forward-mode Jacobians ~25 %
# slower); the arithmetic is the same (no fast-math either way). Two workers share two
# cores, so Eigen's intra-op threads only contend (single-threaded Eigen: ~13 % less CPU).
# The tests run their programs for a fraction of their compile time, so they compile at
# XLA's optimisation level 0: 12-16 % less CPU over the tests (measured over the whole
# suite). It changes code generation only (no fast-math): rounding, as between any two
# builds. Most notebooks find programs the tests compiled in JAX's cache (below), whose keys
# read `XLA_FLAGS`, so their kernels compile at level 0 too; the notebooks whose fits and
# gradient loops run longer than they compile get the default level (`_with_notebook_flags`:
# 25-35 % less CPU for those three). Workers and CLI subprocesses inherit the flags.
_TEST_ONLY_FLAGS = ("--xla_backend_optimization_level=0",)
_RUN_BOUND_NOTEBOOKS = {
    "04_system_identification.ipynb",
    "06_limit_surfaces_and_identification.ipynb",
    "07_batch_gradients.ipynb",
}
for _flag in (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_multi_thread_eigen=false",
    *_TEST_ONLY_FLAGS,
):
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()
# Many tests build the same compiled programs through different closures, the two xdist
# workers build the same ones twice, and the notebooks' kernels build what other kernels
# built: JAX's persistent cache lets them share the work, small programs included. It is one
# folder for all of them: the environment carries it to child processes (notebook kernels,
# `plan_batch` workers; the CLI subprocess tests take it out: they test the library's own
# executable cache), and with XLA's GPU-only side caches off a program's key does not depend
# on the folder's path.
_CACHE = os.environ.get("SLIDEJAX_TEST_CACHE", str(pathlib.Path(__file__).parent.parent / ".jax_cache"))
os.makedirs(_CACHE, mode=0o700, exist_ok=True)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES"] = "none"
# The library keeps compiled executables in the user's cache by default: keep the tests' own,
# one folder for the session (the xdist workers inherit it from the controller). Its `jax`
# subfolder, where `slidejax.cli.configure_cache` (notebook 01) points JAX's cache, is the
# tests' cache.
if "SLIDEJAX_CACHE_DIR" not in os.environ:
    os.environ["SLIDEJAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="slidejax-tests-")
    os.symlink(os.path.abspath(_CACHE), os.path.join(os.environ["SLIDEJAX_CACHE_DIR"], "jax"))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_enable_xla_caches", "none")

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


# ------------------------------------------------------------------ scheduling on two workers
# `--dist loadgroup` (pyproject.toml): each group runs on one worker, its modules in the order
# listed, so that what they compile in common is traced and compiled once (a module is a group
# of its own unless listed), and a notebook runs after the tests whose compiled programs its
# kernel finds in the shared JAX cache. Groups are handed out heaviest first (rough CPU
# seconds on a fresh cache; only the order matters), so that the two workers finish together.
GROUPS = {
    # plan(): Newton at the defaults and Broyden at plan_batch's settings; the triangle's lanes
    "plans": [
        "test_batch.py",
        "test_certify.py",
        "test_planner.py",
        "test_robust.py",
        "05_robust_planning.ipynb",
    ],
    # the command line's shape-bucketed planner and slides, as the paper's examples use them
    "examples": ["test_cli.py", "test_reproduce.py", "01_reproduce_paper.ipynb"],
    # identify's evaluations and the limit-surface fits of notebooks 04 and 06
    "identify": [
        "test_identify.py",
        "test_limit_surface.py",
        "04_system_identification.ipynb",
        "06_limit_surfaces_and_identification.ipynb",
    ],
}
COST = {
    "plans": 270,
    # a cluster of two worker processes (their CPU is not the module's), a killed worker's
    # shards rerun: long in wall time, so early, while the other worker has work
    "test_dask.py": 150,
    "examples": 120,
    "identify": 110,
    "test_solvers.py": 55,
    "test_com_height.py": 38,
    "test_com_height_more.py": 60,
    "07_batch_gradients.ipynb": 60,
    "test_batch_gradients.py": 40,
    "08_thick_bodies.ipynb": 33,
    "test_dynamics.py": 45,
    "test_centred_planning.py": 40,
    "test_friction.py": 30,
    "test_centred_gradients.py": 28,
    "03_batch_planning.ipynb": 27,
    "test_strike.py": 26,
    "test_centred_simulate.py": 21,
    "test_points.py": 14,
    "test_residuals.py": 13,
    "test_centred.py": 9,
    "test_limit_ratios.py": 9,
}
_GROUP_OF = {
    module: (group, rank) for group, modules in GROUPS.items() for rank, module in enumerate(modules)
}


def pytest_collection_modifyitems(config, items):
    def place(item):
        module = item.path.name
        group, rank = _GROUP_OF.get(module, (module, 0))
        return group, rank

    order = {item.nodeid: i for i, item in enumerate(items)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(place(item)[0]))
        if item.path.name in _RUN_BOUND_NOTEBOOKS:
            item.runtest = _with_notebook_flags(item.runtest)

    def key(item):
        group, rank = place(item)
        return -COST.get(group, 0), group, rank, order[item.nodeid]

    items.sort(key=key)


def _with_notebook_flags(runtest):
    """The notebook's kernel starts with XLA's default optimisation level (see the flags
    above). A notebook lies outside this folder, out of reach of this file's run-time hooks."""

    def run():
        saved = os.environ["XLA_FLAGS"]
        os.environ["XLA_FLAGS"] = " ".join(f for f in saved.split() if f not in _TEST_ONLY_FLAGS)
        try:
            runtest()
        finally:
            os.environ["XLA_FLAGS"] = saved

    return run
