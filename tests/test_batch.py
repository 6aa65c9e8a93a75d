"""plan_batch: the same answers as `plan` goal by goal, row isolation, one compile per chunk size,
threads, warm starts.

Compilation dominates the runtime: the continuous-batching lanes compile once for the
triangle (shared by most tests, every chunk size 4 or 2 sharing one program per size), the
chunked path once for a batch of bodies and once in the worker processes.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import slidejax as sj
from slidejax._batch import _api as _batch
from slidejax._batch import _lanes, _parallel, _warm
from slidejax._plan._guess import ROUNDS

NAN = np.nan
# Row 3 has a NaN goal and row 5 an infinite start; they are never planned, and the good
# rows around them go through the same lanes.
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


SETTINGS = _batch.BATCH_SETTINGS  # plan_batch's default ODE settings
METHOD = _batch.BATCH_METHOD


def single(body, goal, start=(0.0, 0.0, 0.0), method=METHOD, **kw):
    """`plan` with plan_batch's defaults."""
    return sj.plan(body, goal, start, method, settings=SETTINGS, **kw)


@pytest.fixture(scope="module")
def batch(triangle):
    calls = []
    traces = _lanes.TRACES["lanes"]
    out = sj.plan_batch(
        triangle, GOALS, STARTS, chunk_size=2, threads=1, on_chunk=lambda s, p: calls.append((s, p))
    )
    return out, calls, _lanes.TRACES["lanes"] - traces


def row(plan, i):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], plan)


def assert_same_plan(a, b, atol=1e-10):
    """Equal to `atol` in m, rad, m/s and s; `history` is in units of the 1e-6 tolerance.
    The certifying simulation's step choices follow the last bits of the arithmetic, which
    differ between compilations: where it stops (`final_pose`, `stop_time`) agrees to 1e-8,
    well within its error estimate, and `residual`, the miss plus that estimate (a bound on
    the landing error), is within the tolerance for both wherever either converged."""
    checked = {"final_pose": 1e-8, "stop_time": 1e-8}
    for name in FLOATS:
        if name == "residual":
            both = np.stack(np.broadcast_arrays(getattr(a, name), getattr(b, name)))
            assert np.all((both <= 1e-6) | ~np.asarray(a.converged)), both
            continue
        tol = atol / 1e-6 if name == "history" else max(atol, checked.get(name, 0.0))
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=tol, err_msg=name)
    for name in INTS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("i", [0, 2, 4, 6])
def test_rows_equal_single_plans(triangle, batch, i):
    """Rows 2 and 4 sit next to the bad rows 3 and 5: no spill-over."""
    one = single(triangle, GOALS[i], STARTS[i])
    assert bool(one.converged)
    assert_same_plan(row(batch[0], i), one)


def test_newton_rows_equal_single_plans_through_both_pools(triangle):
    """Newton's lanes move between a Jacobian pool (2 lanes) and a value pool (1 lane) for
    their guess rounds and value trials, waiting held when the other pool is full; every
    row is still `plan`'s, counts included."""
    good = [0, 1, 2, 4, 6]
    out = sj.plan_batch(triangle, GOALS[good], STARTS[good], method="newton", chunk_size=2, threads=1)
    by_value = 0
    for k, i in enumerate(good):
        one = single(triangle, GOALS[i], STARTS[i], method="newton")
        assert bool(one.converged)
        # the iterates before convergence, where the Newton step amplifies rounding, to 1e-9
        assert_same_plan(row(out, k), one, atol=1e-9)
        np.testing.assert_allclose(np.asarray(out.velocity)[k], one.velocity, rtol=0, atol=1e-10)
        # ROUNDS guess rounds (1 problem each), then iterations + 1 evaluations: 1 + 3
        # problems in full, 1 by value; then the certifying check, 1 to 3 simulations
        full_cost = ROUNDS + 4 * (int(one.iterations) + 1)
        by_value += -(-(full_cost - int(one.ode_solves)) // 3)
    assert by_value > 0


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
    assert [s for s, _ in calls] == [0, 2, 4, 6]
    assert [np.shape(p.velocity) for _, p in calls] == [(2, 3), (2, 3), (2, 3), (1, 3)]
    for name in FLOATS + INTS:
        assert np.shape(getattr(out, name))[0] == 7
        whole = np.concatenate([np.asarray(getattr(p, name)) for _, p in calls])
        np.testing.assert_array_equal(whole, np.asarray(getattr(out, name)))
    before = _lanes.TRACES["lanes"]
    again = sj.plan_batch(triangle, GOALS[[6, 1, 0]], chunk_size=2)  # another N, 2 lanes again
    assert _lanes.TRACES["lanes"] == before
    assert_same_plan(again, row(out, [6, 1, 0]), atol=1e-12)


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
        (dict(goals=np.zeros((4, 3)), threads=0), "threads"),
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
    assert_same_plan(row(out, 3), single(triangle.replace(mu=MUS[3]), MU_GOALS[3]))


def test_two_workers_match_one(triangle, batch, monkeypatch):
    """The helper process plans every chunk here (this process would otherwise race it)."""
    monkeypatch.setattr(_parallel, "_PLAN_HERE", False)
    out = sj.plan_batch(triangle, GOALS[[0, 1, 2]], STARTS[[0, 1, 2]], chunk_size=2, workers=2)
    assert_same_plan(out, row(batch[0], [0, 1, 2]))


def test_threads_give_the_answers_of_one_thread(triangle, batch):
    """Two threads, two lanes each: every row as the single-threaded batch planned it."""
    out = sj.plan_batch(triangle, GOALS, STARTS, chunk_size=2, threads=2)
    assert_same_plan(out, batch[0], atol=1e-12)


def test_lane_utilisation_is_counted(triangle):
    stats = {}
    sj.plan_batch(triangle, GOALS[[0, 1, 2]], chunk_size=2, threads=1, stats=stats)
    assert 0 < stats["useful_steps"] <= stats["executed_steps"]


def test_predict_is_a_newton_step_from_the_neighbour():
    jac = np.array([[[2.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]]])
    v, j = _warm.predict(
        np.array([[1.2, 0.4, 0.1]]), np.array([[1.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]]), jac
    )
    np.testing.assert_allclose(v, [[1.1, 1.1, 1.1]], rtol=1e-14)
    assert j is jac
    # a step longer than the neighbour's velocity is no linear prediction: keep the velocity
    v, _ = _warm.predict(
        np.array([[9.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]]), jac
    )
    np.testing.assert_array_equal(v, [[1.0, 1.0, 1.0]])


WARM_GOALS = np.array([[0.5 + 0.1 * k, 0.3 - 0.05 * k, 0.4 + 0.05 * k] for k in range(16)])


@pytest.fixture(scope="module")
def warm_batch(triangle):
    """16 goals on two lanes: the first wave (4 goals) from the guess, the rest warm."""
    out = sj.plan_batch(triangle, WARM_GOALS, chunk_size=2, threads=1)
    first = max(int(np.ceil(_batch.FIRST_WAVE * 16)), 4)
    waves = _warm.waves(np.arange(16), first, _batch.GROWTH)
    assert len(waves) >= 2
    return out, waves


def test_anchor_jacobians_match_central_differences(triangle, warm_batch):
    """The first wave's Jacobians, which warm-start the rest, against central differences
    of tight simulations.

    They are one-sided differences of the certifying simulation (`_engine.
    _difference_jacobians`, a relative step of 1e-4), good to about 1e-4 relative; they
    only seed Broyden, which corrects them as it goes."""
    out, waves = warm_batch
    tight = sj.SolverSettings(rtol=1e-12, atol=1e-12)
    poses = jax.jit(jax.vmap(lambda u: sj.simulate(triangle, u, settings=tight).final_pose))
    h = 1e-5
    for i in waves[0]:
        v = np.asarray(out.velocity)[i]
        p = np.asarray(poses(jnp.asarray(np.concatenate([v + h * np.eye(3), v - h * np.eye(3)]))))
        fd = ((p[:3] - p[3:]) / (2 * h)).T
        np.testing.assert_allclose(np.asarray(out.jacobian)[i], fd, rtol=1e-3, atol=2e-4)


def test_warm_rows_are_plans_from_the_neighbours_prediction(triangle, warm_batch):
    """Each warm row equals `plan` from v_n + J_n^-1 (g - g_n) with J_n as initial Jacobian,
    the neighbour and the prediction recomputed here in numpy."""
    out, waves = warm_batch
    v_all, j_all = np.asarray(out.velocity), np.asarray(out.jacobian)
    assert np.all(np.asarray(out.converged))
    solved = list(waves[0])
    for i in waves[1][:3]:
        w = np.array([1.0, 1.0, _batch.ANGLE_LENGTH])
        n = solved[int(np.argmin([np.sum(((WARM_GOALS[i] - WARM_GOALS[a]) * w) ** 2) for a in solved]))]
        guess = v_all[n] + np.linalg.solve(j_all[n], WARM_GOALS[i] - WARM_GOALS[n])
        one = single(triangle, WARM_GOALS[i], guess=guess, guess_jacobian=j_all[n])
        assert bool(one.converged)
        assert int(np.asarray(out.ode_solves)[i]) == int(one.ode_solves)
        np.testing.assert_allclose(v_all[i], np.asarray(one.velocity), rtol=0, atol=1e-10)
