"""slidejax.dask on a LocalCluster of 2 worker processes (1 thread each): the same rows as the
in-process `plan_batch`, a worker SIGKILLed mid-run, a shard that keeps failing, the CLI.

Cheap by design: 16 goals of the triangle in shards of 4. The first worker compiles and
keeps its executables in the session's slidejax cache; the second worker, the restarted
one and this process load them.
"""

import functools
import os
import signal
import sys
from pathlib import Path

import cloudpickle
import distributed
import numpy as np
import pytest
from conftest import TRIANGLE

import slidejax as sj
import slidejax._dask._api as _api
import slidejax._dask._cluster as _cluster
import slidejax._dask._tasks as _tasks
import slidejax._dask._to_file as _to_file
import slidejax.dask as sjd
from slidejax._cli import main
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


def test_cli_batch_on_a_running_cluster(client, reference, goals, tmp_path, capsys):
    np.save(tmp_path / "goals.npy", goals)
    body = tmp_path / "triangle.toml"
    body.write_text(
        f"vertices = {[[float(x) for x in v] for v in TRIANGLE]}\ndensity = 200.0\nmu = 0.5\ng = 9.8\n"
    )
    argv = [
        "batch",
        "--body",
        str(body),
        "--goals",
        str(tmp_path / "goals.npy"),
        "--out",
        str(tmp_path / "p.csv"),
    ]
    argv += ["--chunk-size", str(CHUNK), "--shard-size", str(SHARD), "--dask", client.scheduler.address]
    assert main(argv) == 0
    table = read_results(tmp_path / "p.csv")
    got = dict(status=np.array([sj.PlanStatus[s] for s in table["status"]]), residual=table["residual"])
    got["velocity"] = np.stack([table["vx"], table["vy"], table["w"]], 1)
    _same_rows(got, reference, np.arange(N))
    assert "16 CONVERGED" in capsys.readouterr().out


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
