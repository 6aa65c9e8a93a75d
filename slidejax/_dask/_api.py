"""`slidejax.dask.plan_batch`: the goals of `slidejax.plan_batch`, planned shard by shard on a
Dask cluster, and returned as one `Plan` in input order.

Each shard is a contiguous range of `shard_size` goals planned by `slidejax.plan_batch` on one
worker, so its warm-start waves stay inside the shard: rows equal the in-process run within
the landing tolerance, not bit for bit (a goal's neighbourhood differs by shard).
"""

from __future__ import annotations

import numpy as np

import slidejax._dask._cluster as _cluster
import slidejax._dask._runner as _runner
import slidejax._dask._tasks as _tasks

# The default shard: one per worker thread, within these bounds. Each shard runs its own
# warm-start waves, which pay off only on large shards (docs/dask.md: 2,500-goal shards on 2
# workers ran at ~0.75x the in-process speed, 10,000-goal ones at ~0.9x); the upper bound
# keeps the rows in flight, and what a lost worker takes with it, to a few shards.
SHARD_RANGE = (1_000, 25_000)


def check_shard_size(shard_size) -> int | None:
    if shard_size is None:
        return None
    if not isinstance(shard_size, (int, np.integer)) or isinstance(shard_size, bool) or shard_size < 1:
        raise ValueError(f"shard_size must be an integer >= 1 (goals per task) or None, got {shard_size!r}")
    return int(shard_size)


def shard_size_for(shard_size: int | None, n: int, client) -> int:
    """`shard_size`, or the default for `n` goals on `client`'s cluster (`SHARD_RANGE`)."""
    if shard_size is not None:
        return shard_size
    slots = max(1, sum(client.nthreads().values()))
    return int(np.clip(-(-n // slots), *SHARD_RANGE))


def check_options(options: dict) -> dict:
    """`plan_batch`'s keyword options for the workers; ValueError for those that need this process."""
    local = sorted(set(options) & set(_tasks.LOCAL_ONLY))
    if local:
        raise ValueError(
            f"slidejax.dask.plan_batch plans on other processes, so it takes no {', '.join(local)}; "
            "each worker plans its shards with its own threads (use slidejax.plan_batch for these options)"
        )
    return dict(options)


def prepare(body, goals, starts):
    """(goals (N, 3), starts (N, 3), body with numpy leaves, batched?), checked as `plan_batch` does."""
    from slidejax._batch._api import _host_body, _poses

    goals = _poses("goals", goals)
    n = len(goals)
    starts = np.zeros((n, 3)) if starts is None else _poses("starts", starts, n)
    host, batched = _host_body(body, n)
    return goals, starts, host, batched


def prepare_source(body, goals, starts):
    """(a goal source, body with numpy leaves, batched?): `goals` a `GoalSource` (then
    `starts` None; read shard by shard) or arrays, checked as `plan_batch` does."""
    from slidejax._batch._api import _host_body
    from slidejax._cli._goal_files import ArrayGoals, GoalSource

    if isinstance(goals, GoalSource):
        if starts is not None:
            raise ValueError("give the starts in the goal source, not beside it")
        return (goals, *_host_body(body, goals.n))
    goals, starts, host, batched = prepare(body, goals, starts)
    return ArrayGoals(goals, starts), host, batched


def warm_workers(client, source, host, batched: bool, start: int, stop: int, options: dict):
    """Warm every worker (`_runner.warm_workers`) on the first goals of rows start..stop-1."""
    w = slice(start, start + warm_goals(stop - start, options).stop)
    goals, starts = source.read(w.start, w.stop)
    warm_body = _tasks.host_rows(host, w.start, w.stop) if batched else host
    _runner.warm_workers(client, warm_body, goals, starts, options)


def warm_goals(n: int, options: dict) -> slice:
    """The goals that warm a worker: enough for the waves' executables (8 chunks)."""
    from slidejax._batch._api import CHUNK

    return slice(0, min(n, 8 * int(options.get("chunk_size", CHUNK)) + 1))


def plan_batch(body, goals, starts=None, *, client=None, shard_size: int | None = None, **plan_batch_options):
    """Plan many goals on a Dask cluster: `slidejax.plan_batch`, one shard per task.

    **Arguments:**
    - `body`, `goals`, `starts`: as for `slidejax.plan_batch` (a stacked body is sliced by shard).
    - `client`: a `distributed.Client`; None starts an embedded `LocalCluster` of one
      single-threaded worker process per core, and closes it afterwards.
    - `shard_size`: goals per task; None: one shard per worker thread, 1,000 to 25,000
      goals (`SHARD_RANGE`). Larger shards pay the scheduler's per-task cost less often and
      give the warm-start waves more neighbours; smaller ones balance better.
    - `plan_batch_options`: `slidejax.plan_batch`'s keyword options (`method`,
      `chunk_size`, `tol`, ...), except those that need this process (`on_chunk`,
      `progress`, `workers`, `devices`, `stats`).

    **Returns:** a `Plan` with a leading axis N, in input order, as `slidejax.plan_batch`.
    Raises `ShardsFailed` (with the finished rows in `.partial`) when a shard keeps failing.

    Example:
    >>> from distributed import Client
    >>> plans = slidejax.dask.plan_batch(body, goals, client=Client("tcp://head:8786"))
    """
    import jax

    from slidejax._cli._goal_files import ArrayGoals
    from slidejax._plan._schema import PLAN_FIELDS, Plan, unsolved_fields

    goals, starts, host, batched = prepare(body, goals, starts)
    shard_size, options = check_shard_size(shard_size), check_options(plan_batch_options)
    n = len(goals)
    fields: dict = {}

    def store(a, b, shard):
        if not fields:
            for name in PLAN_FIELDS:
                x = shard[name]
                fields[name] = None if x is None else np.empty((n, *x.shape[1:]), x.dtype)
        for name, x in shard.items():
            if x is not None:
                fields[name][a:b] = x

    if n == 0:  # nothing to send: the in-process call gives the empty Plan's shapes
        import slidejax as sj

        return sj.plan_batch(host, goals, starts, **options)
    with _cluster.connect(client=client) as c:
        source = ArrayGoals(goals, starts)
        warm_workers(c, source, host, batched, 0, n, options)
        ranges = _tasks.shard_ranges([(0, n)], shard_size_for(shard_size, n, c))
        failures = _runner.run_shards(c, host, source, ranges, options, store, batched=batched)
    if failures:
        if fields:  # the failed rows as never solved: NaN, status NONFINITE
            history, iterates = fields["history"].shape, fields["iterates"].shape
            steps = (0, 1) if fields.get("steps") is None else fields["steps"].shape
            for f in failures:
                unsolved = unsolved_fields(f.stop - f.start, history[1], iterates[2], steps[1])
                for name, x in unsolved.items():
                    if fields.get(name) is not None:
                        fields[name][f.start : f.stop] = x
        raise _runner.ShardsFailed(failures, partial=fields or None)
    return Plan(**{k: jax.device_put(v) for k, v in fields.items()})
