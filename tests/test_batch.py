"""plan_batch: the same answers as `plan` goal by goal, row isolation, one compile per chunk size.

Compilation dominates the runtime, so the file compiles the batched planner three times:
once for the triangle (shared by most tests), once for a batch of bodies, and once in the
worker processes. `plan` for single goals shares its compilation with test_planner.py.
"""

import jax
import numpy as np
import pytest

import slidejax as sj
from slidejax import _batch

NAN = np.nan
# Row 3 has a NaN goal and row 5 an infinite start; chunk_size 4 splits the 7 rows into
# [0, 4) and [4, 7) plus one padding row, so both bad rows share a chunk with good ones.
GOALS = np.array(
    [
        [1.5, 2.0, 1.0],
        [0.6, -0.4, 0.5],
        [-0.8, 0.3, -1.2],
        [NAN, 0.0, 0.0],
        [0.4, 0.9, 2.0],
        [1.0, 1.0, 0.0],
        [1.2, -1.0, 0.3],
    ]
)
STARTS = np.zeros((7, 3))
STARTS[2] = (0.2, -0.1, 0.3)
STARTS[5] = (np.inf, 0.0, 0.0)
BAD = [3, 5]
FLOATS = ["velocity", "stop_time", "residual", "final_pose", "history", "iterates"]
INTS = ["converged", "iterations", "ode_solves", "status"]


@pytest.fixture(scope="module")
def batch(triangle):
    calls = []
    traces = _batch._TRACES["chunk"]
    out = sj.plan_batch(triangle, GOALS, STARTS, chunk_size=4, on_chunk=lambda s, p: calls.append((s, p)))
    return out, calls, _batch._TRACES["chunk"] - traces


def row(plan, i):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], plan)


def assert_same_plan(a, b, atol=1e-10):
    """Equal to `atol` in m, rad, m/s and s; `history` is in units of the 1e-6 tolerance."""
    for name in FLOATS:
        tol = atol / 1e-6 if name == "history" else atol
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=tol, err_msg=name)
    for name in INTS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("i", [0, 2, 4, 6])
def test_rows_equal_single_plans(triangle, batch, i):
    """Rows 2 and 4 sit next to the bad rows 3 and 5 in their chunks: no spill-over."""
    single = sj.plan(triangle, GOALS[i], STARTS[i])
    assert bool(single.converged)
    assert_same_plan(row(batch[0], i), single)


def test_nonfinite_rows_are_marked(batch):
    out = batch[0]
    status = np.asarray(out.status)
    assert status[BAD].tolist() == [sj.PlanStatus.NONFINITE] * 2
    assert np.all(np.isnan(np.asarray(out.velocity)[BAD]))
    assert not np.any(np.asarray(out.converged)[BAD])
    good = np.setdiff1d(np.arange(7), BAD)
    assert np.all(status[good] == sj.PlanStatus.CONVERGED)
    # each landed within tolerance of its own goal, re-simulated from its own start
    err = np.abs(np.asarray(out.final_pose)[good] - GOALS[good])
    assert np.all(err <= 1e-6)


def test_chunks_in_order_and_one_compile_for_any_n(triangle, batch):
    out, calls, traces = batch
    assert traces == 1
    assert [s for s, _ in calls] == [0, 4]
    assert [np.shape(p.velocity) for _, p in calls] == [(4, 3), (3, 3)]
    for name in FLOATS + INTS:
        assert np.shape(getattr(out, name))[0] == 7
        whole = np.concatenate([np.asarray(getattr(p, name)) for _, p in calls])
        np.testing.assert_array_equal(whole, np.asarray(getattr(out, name)))
    before = _batch._TRACES["chunk"]
    again = sj.plan_batch(triangle, GOALS[[6, 1]], chunk_size=4)  # another N, padded to 4
    assert _batch._TRACES["chunk"] == before
    assert_same_plan(again, row(out, [6, 1]), atol=1e-12)


def test_all_rows_nonfinite_needs_no_solve(triangle):
    out = sj.plan_batch(triangle, np.full((3, 3), np.inf), max_iterations=5)
    assert np.all(np.asarray(out.status) == sj.PlanStatus.NONFINITE)
    assert np.shape(out.history) == (3, 6) and np.shape(out.iterates) == (3, 6, 3)
    empty = sj.plan_batch(triangle, np.zeros((0, 3)))
    assert np.shape(empty.velocity) == (0, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(goals=[1.0, 2.0, 0.0]), "single goal"),
        (dict(goals=np.zeros((4, 2))), r"\(N, 3\)"),
        (dict(goals="far"), r"\(N, 3\)"),
        (dict(goals=np.zeros((4, 3)), starts=np.zeros((3, 3))), r"\(4, 3\), like goals"),
        (dict(goals=np.zeros((4, 3)), chunk_size=0), "chunk_size"),
        (dict(goals=np.zeros((4, 3)), workers=0), "workers"),
        (dict(goals=np.zeros((4, 3)), workers=2, devices=jax.devices()), "not both"),
        (dict(goals=np.zeros((4, 3)), devices=["gpu0"]), "jax devices"),
        (dict(goals=np.zeros((4, 3)), method="secant"), "method"),
        (dict(goals=np.zeros((4, 3)), on_chunk=3), "on_chunk"),
    ],
)
def test_bad_input_raises(triangle, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sj.plan_batch(triangle, **kwargs)


def test_bad_bodies_raise(triangle, pentagon):
    with pytest.raises(ValueError, match="slidejax.Body"):
        sj.plan_batch("triangle", np.zeros((2, 3)))
    three = sj.stack_bodies([triangle] * 3)
    with pytest.raises(ValueError, match="leading axis of length N = 2"):
        sj.plan_batch(three, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="differs from body 0"):
        sj.stack_bodies([triangle, pentagon])


MUS = np.array([0.3, 0.5, 0.8, 0.5])
MU_GOALS = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.5, 2.0, 1.0]])


def test_batch_of_bodies_mu_vector_on_a_mesh(triangle):
    """A pure translation stays one (the torque of uniform sliding about the COM is 0) and
    stops after v^2 / (2 mu g): v = sqrt(2 mu g d). One device mesh runs the sharded path."""
    bodies = jax.vmap(lambda mu: triangle.replace(mu=mu))(MUS)
    stacked = sj.stack_bodies([triangle.replace(mu=m) for m in MUS])
    for a, b in zip(jax.tree_util.tree_leaves(bodies), jax.tree_util.tree_leaves(stacked)):
        np.testing.assert_allclose(a, b, rtol=1e-14)
    out = sj.plan_batch(bodies, MU_GOALS, chunk_size=4, devices=jax.devices()[:1])
    v = np.asarray(out.velocity)
    assert np.all(np.asarray(out.converged))
    want = np.sqrt(2 * MUS[:3] * float(triangle.g) * 1.0)
    np.testing.assert_allclose(v[:3, 0], want, rtol=1e-6)
    np.testing.assert_allclose(v[:3, 1:], 0.0, atol=1e-9)
    single = sj.plan(triangle.replace(mu=MUS[3]), MU_GOALS[3])
    assert_same_plan(row(out, 3), single)


def test_two_workers_match_one(triangle, batch, monkeypatch):
    """The helper process plans every chunk here (this process would otherwise race it)."""
    monkeypatch.setattr(_batch, "_PLAN_HERE", False)
    out = sj.plan_batch(triangle, GOALS[[0, 1, 2]], STARTS[[0, 1, 2]], chunk_size=2, workers=2)
    assert_same_plan(out, row(batch[0], [0, 1, 2]))
