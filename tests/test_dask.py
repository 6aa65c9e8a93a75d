"""slidejax.dask on a LocalCluster of 2 worker processes (1 thread each): the same rows as the
in-process `plan_batch`, a worker SIGKILLed mid-run, a shard that keeps failing, the file
form's bounded memory and progress, the CLI on that cluster and on `--dask local`.

Cheap by design: 16 goals of the triangle in shards of 4. The first worker compiles and
keeps its executables in the session's slidejax cache; the second worker, the restarted
one, this process and the workers of `--dask local` load them.
"""

import functools
import os
import signal
import sys
import threading
import time
import weakref
from pathlib import Path
from types import SimpleNamespace

import cloudpickle
import distributed
import numpy as np
import pytest
from conftest import TRIANGLE

import slidejax as sj
import slidejax._dask._api as _api
import slidejax._dask._cluster as _cluster
import slidejax._dask._progress as _progress
import slidejax._dask._tasks as _tasks
import slidejax._dask._to_file as _to_file
import slidejax.dask as sjd
from slidejax._cli import main
from slidejax._cli._goal_files import ArrayGoals, GoalSource
from slidejax._cli._writer import ResultWriter, read_results

# The tasks below are defined here, a module the workers cannot import: send them by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

N, SHARD, CHUNK = 16, 4, 4
OPTIONS = dict(chunk_size=CHUNK)
LANDING = 1e-6  # the landing tolerance of plan_batch (Tolerance()), metres and radians


def _goals():
    rng = np.random.default_rng(23)
    r, phi = rng.uniform(0.4, 2.0, N), rng.uniform(-np.pi, np.pi, N)
    return np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-2.0, 2.0, N)], axis=1)


@pytest.fixture(scope="module")
def client():
    cluster = _cluster.local_cluster(workers=2)
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope="module")
def goals():
    return _goals()


@pytest.fixture(scope="module")
def on_dask(client, triangle, goals):
    """The public API's answer, planned before the reference so that the workers compile."""
    return sjd.plan_batch(triangle, goals, client=client, shard_size=SHARD, **OPTIONS)


@pytest.fixture(scope="module")
def reference(on_dask, triangle, goals):
    return sj.plan_batch(triangle, goals, **OPTIONS)


def _same_rows(got, ref, rows):
    """Row by row: equal status, both landings certified within the tolerance (`residual`,
    the certifying re-simulation's bound on the landing error), the same velocity."""
    assert np.array_equal(np.asarray(got["status"]), np.asarray(ref.status)[rows])
    conv = np.asarray(ref.converged)[rows]
    assert conv.all()  # the triangle's goals all converge in-process
    for bound in (np.asarray(got["residual"]), np.asarray(ref.residual)[rows]):
        assert np.all(bound <= LANDING)
    np.testing.assert_allclose(np.asarray(got["velocity"]), np.asarray(ref.velocity)[rows], rtol=0, atol=1e-5)


def test_plan_batch_matches_in_process(on_dask, reference, goals):
    fields = {k: getattr(on_dask, k) for k in ("status", "residual", "velocity")}
    _same_rows(fields, reference, np.arange(N))


def test_workers_limit_xla_threads(client):
    flags = client.run(lambda: os.environ.get("XLA_FLAGS", ""))
    assert len(flags) == 2 and all("intra_op_parallelism_threads=1" in f for f in flags.values())


def _faulty(marker, body, goals, starts, options, fields, report):
    """Shard 4..7 SIGKILLs its worker the first time; shard 8..11 raises every time."""
    first = float(goals[0, 0])
    if first == _goals()[4, 0] and not Path(marker).exists():
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    if first == _goals()[8, 0]:
        raise RuntimeError("a shard that always fails")
    return _tasks.plan_shard(body, goals, starts, options, fields, report)


def test_killed_worker_and_failing_shard(client, triangle, goals, reference, tmp_path):
    out = tmp_path / "plans.csv"
    pids = set(client.run(os.getpid).values())
    writer = ResultWriter(out, goals, "key")
    seen = []
    task = functools.partial(_faulty, str(tmp_path / "killed"))
    failures = _to_file.plan_into(
        writer,
        triangle,
        goals,
        None,
        OPTIONS,
        client=client,
        shard_size=SHARD,
        on_rows=seen.append,
        task=task,
    )
    assert (tmp_path / "killed").exists()  # a worker was killed mid-run ...
    client.wait_for_workers(2, timeout=60)
    assert pids - set(client.run(os.getpid).values())  # ... and replaced by its nanny
    # the failing shard is reported by name with its rows; every other row was saved once
    assert [(f.name, f.start, f.stop) for f in failures] == [("slidejax-shard-8-12", 8, 12)]
    assert "a shard that always fails" in failures[0].error
    assert writer.missing() == [(8, 12)] and sorted(seen) == [SHARD] * 3
    # a resume plans only the failed rows; the file then holds every row once, in order
    writer = ResultWriter(out, goals, "key", resume=True)
    assert _to_file.plan_into(writer, triangle, goals, None, OPTIONS, client=client, shard_size=SHARD) == []
    table = read_results(writer.finish())
    assert np.array_equal(np.stack([table["X"], table["Y"], table["theta"]], 1), goals)
    status = np.array([sj.PlanStatus[s] for s in table["status"]])
    got = dict(status=status, residual=table["residual"])
    got["velocity"] = np.stack([table["vx"], table["vy"], table["w"]], 1)
    _same_rows(got, reference, np.arange(N))


def _cli_batch(tmp_path, goals, dask: str):
    """`slidejax batch` of `goals` on the triangle (written as a body file) with `--dask`;
    its exit code and the rows of its CSV."""
    np.save(tmp_path / "goals.npy", goals)
    body = tmp_path / "triangle.toml"
    body.write_text(
        f"vertices = {[[float(x) for x in v] for v in TRIANGLE]}\ndensity = 200.0\nmu = 0.5\ng = 9.8\n"
    )
    argv = ["batch", "--body", str(body), "--goals", str(tmp_path / "goals.npy")]
    argv += [
        "--out",
        str(tmp_path / "p.csv"),
        "--chunk-size",
        str(CHUNK),
        "--shard-size",
        str(SHARD),
        "--dask",
        dask,
    ]
    code = main(argv)
    table = read_results(tmp_path / "p.csv")
    got = dict(status=np.array([sj.PlanStatus[s] for s in table["status"]]), residual=table["residual"])
    got["velocity"] = np.stack([table["vx"], table["vy"], table["w"]], 1)
    return code, got


def test_cli_batch_on_a_running_cluster(client, reference, goals, tmp_path, capsys):
    code, got = _cli_batch(tmp_path, goals, client.scheduler.address)
    assert code == 0
    _same_rows(got, reference, np.arange(N))
    assert "16 CONVERGED" in capsys.readouterr().out


def test_cli_batch_dask_local(client, reference, goals, tmp_path, capsys, monkeypatch):
    """`--dask local`: an embedded cluster, whose worker loads the executables that the
    fixture's workers left in the session's cache (same body, shapes and options). One
    worker process, as on a 1-core machine: each costs a start of Python, JAX and slidejax."""
    monkeypatch.setattr(_cluster, "_cores", lambda: 1)
    code, got = _cli_batch(tmp_path, goals[: 2 * SHARD], "local")
    assert code == 0
    _same_rows(got, reference, np.arange(2 * SHARD))
    out, err = capsys.readouterr()
    assert f"{2 * SHARD} CONVERGED" in out and f"{2 * SHARD}/{2 * SHARD}" in err  # the progress bar


class _Counted(GoalSource):
    """Goals in memory, handed out as fresh copies whose number alive is counted (weakrefs)."""

    def __init__(self, goals):
        self.inner, self.n, self.has_starts = ArrayGoals(goals), len(goals), False
        self.alive, self.most, self.reads, self.lock = 0, 0, [], threading.Lock()

    def read(self, start, stop):
        block = self.inner.read(start, stop)[0].copy()
        with self.lock:
            self.alive += 1
            self.most, self.reads = max(self.most, self.alive), self.reads + [(start, stop)]
        weakref.finalize(block, self._dropped)
        return block, None

    def _dropped(self):
        with self.lock:
            self.alive -= 1


def _stub(body, goals, starts, options, fields, report):
    """No planning: reports half the shard done, waits, then returns made-up columns that
    name the goals (vx = X, ...), so that the rows can be traced."""
    n = len(goals)
    _progress.reporter(report, n)(0, SimpleNamespace(status=np.zeros(n // 2)))
    time.sleep(0.3)
    zeros, counts = np.zeros(n), np.ones(n, int)
    columns = dict(velocity=goals.copy(), stop_time=zeros + 1, converged=zeros == 0, residual=zeros)
    return columns | dict(iterations=counts, ode_solves=counts, status=counts * int(sj.PlanStatus.CONVERGED))


def test_file_form_holds_a_window_of_shards(client, triangle, tmp_path):
    """64 goals in shards of 4 with at most 3 in flight: the client never holds more than
    the window's goals (plus the shard being saved); the progress counts every goal once,
    as the workers report it (mid-shard increments); every row is saved once, in order."""
    many = np.random.default_rng(5).normal(size=(64, 3))
    source, seen = _Counted(many), []
    writer = ResultWriter(tmp_path / "m.csv", source, "key")
    options = dict(client=client, shard_size=SHARD, window=3, on_rows=seen.append, task=_stub)
    failures = _to_file.plan_into(writer, triangle, source, None, OPTIONS, **options)
    assert failures == [] and source.most <= 3 + 1
    assert max(b - a for a, b in source.reads) <= SHARD  # never more than a shard at once
    assert sum(seen) == len(many) and np.all(np.cumsum(seen) <= len(many)) and min(seen) < SHARD
    table = read_results(writer.finish())
    assert source.most <= 3 + 1  # finishing checks the parts against their goals one by one
    for k, name in enumerate(("X", "Y", "theta")):
        assert np.array_equal(table[name], many[:, k])
    assert np.array_equal(table["vx"], table["X"]) and np.array_equal(table["w"], table["theta"])


def test_progress_counts_each_goal_once():
    class Topics:  # what the progress reads of a client
        def subscribe_topic(self, topic, handler):
            self.handler = handler

        def unsubscribe_topic(self, topic):
            self.handler = None

    seen, topics = [], Topics()
    p = _progress.Progress(topics, seen.append)
    topics.handler((0.0, ["a", 4]))
    p.reached("a", 2)  # a rerun of shard a reports from 0 again: nothing new
    p.delivered("a", 8)
    topics.handler((1.0, ["a", 6]))  # an event that arrives after the result
    p.reached("b", 3)
    p.failed("b")  # b failed for good: its goals are taken back ...
    p.reached("b", 5)  # ... and its late reports ignored
    assert seen == [4, 4, 3, -3]
    p.close()
    assert topics.handler is None


@pytest.mark.parametrize(
    "where, says",
    [
        ("somewhere", "--dask must be 'local'"),
        ("http://host:1", "--dask must be 'local'"),
        ("missing.json", "no such scheduler file"),
        ("tcp://127.0.0.1:9", "cannot reach the Dask scheduler"),
        ("local", "pip install 'slidejax[dask]'"),  # with distributed not importable
    ],
)
def test_cli_bad_clusters_exit_2(where, says, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_cluster, "CONNECT_TIMEOUT_S", 0.5)
    if where == "local":
        monkeypatch.setitem(sys.modules, "distributed", None)
    np.save(tmp_path / "goals.npy", _goals()[:2])
    argv = [
        "batch",
        "--body",
        "triangle",
        "--goals",
        str(tmp_path / "goals.npy"),
        "--out",
        str(tmp_path / "p.csv"),
    ]
    assert (
        main([*argv, "--no-progress", "--dask", str(tmp_path / where) if where.endswith(".json") else where])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err


def test_bad_options_say_why(triangle, goals):
    with pytest.raises(ValueError, match="on_chunk"):
        sjd.plan_batch(triangle, goals, client=object(), on_chunk=print)
    with pytest.raises(ValueError, match="shard_size"):
        sjd.plan_batch(triangle, goals, client=object(), shard_size=0)


def test_default_shard_is_one_per_worker_thread_within_bounds():
    class TwoThreads:  # what the shard size reads of a client
        def nthreads(self):
            return {"tcp://a": 1, "tcp://b": 1}

    lo, hi = _api.SHARD_RANGE
    assert _api.shard_size_for(None, 20_000, TwoThreads()) == 10_000
    assert _api.shard_size_for(None, 20_001, TwoThreads()) == 10_001  # two shards, not three
    assert _api.shard_size_for(None, 10, TwoThreads()) == lo
    assert _api.shard_size_for(None, 10**9, TwoThreads()) == hi
    assert _api.shard_size_for(7, 10**9, TwoThreads()) == 7  # given: as given
    with pytest.raises(ValueError, match="shard_size"):
        _api.check_shard_size(0)
