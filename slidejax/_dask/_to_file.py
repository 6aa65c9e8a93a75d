"""The file-to-file form: a Dask batch written through the CLI's verified, resumable part
writer (`slidejax._cli._writer.ResultWriter`), one part file per shard.

This is the form for N too large to hold. The goals stay in their file: a shard's goals are
read when it is submitted (`_cli._goal_files`, a memory map or a CSV's row offsets), its
rows are written as soon as it finishes and then dropped, and at most a few shards are in
flight (`_runner.run_shards`), so the client holds a few shards whatever N is, and each
worker a shard. A resumed run checks each saved part against its goals, a part at a time,
and plans only the rows that have no verified part yet.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

import slidejax._cli._writer as _writer
import slidejax._dask._api as _api
import slidejax._dask._cluster as _cluster
import slidejax._dask._runner as _runner
import slidejax._dask._tasks as _tasks

# the Plan's fields that the results CSV holds (`_writer.result_rows`): all that travels back
COLUMNS = ("velocity", "stop_time", "converged", "iterations", "ode_solves", "residual", "status")


def plan_into(
    writer,
    body,
    goals,
    starts,
    options: dict,
    *,
    client,
    shard_size: int | None = None,
    prefix: Callable | None = None,
    on_rows: Callable | None = None,
    task: Callable = _tasks.plan_shard,
    window: int | None = None,
) -> list:
    """Plan the rows `writer` misses on `client`'s cluster and save each shard as a part.

    **Arguments:**
    - `writer`: a `ResultWriter` over the same goals (its `missing()` ranges are planned).
    - `body`, `options`: as for `slidejax.dask.plan_batch` (checked there).
    - `goals`, `starts`: arrays as for `slidejax.dask.plan_batch`, or a `GoalSource`
      (`_cli._goal_files`, with `starts` None), read a shard at a time.
    - `prefix(start, stop)`: the cells in front of each row (a shard's `row,shard,n_goals`).
    - `on_rows(n)`: called with each increment of the goals finished across the cluster, as
      the workers report them (a progress bar; negative when a failed shard's are taken back).
    - `task`: what a worker runs per shard (`_tasks.plan_shard`; tests wrap it to fail).
    - `window`: the most shards in flight (`_runner.run_shards`).

    **Returns:** the `ShardFailure`s of the shards that failed for good (their rows stay
    missing from `writer`; the other shards are saved).
    """
    source, host, batched = _api.prepare_source(body, goals, starts)
    shard_size, options = _api.check_shard_size(shard_size), _api.check_options(options)

    def save(a, b, fields):
        rows = _writer.result_rows(
            source.read(a, b)[0], SimpleNamespace(**fields), None if prefix is None else prefix(a, b)
        )
        writer.write(a, rows)

    missing = writer.missing()
    size = _api.shard_size_for(shard_size, sum(stop - lo for lo, stop in missing), client)
    ranges = _tasks.shard_ranges(missing, size)
    if not ranges:
        return []
    _api.warm_workers(client, source, host, batched, *ranges[0], options)
    return _runner.run_shards(
        client,
        host,
        source,
        ranges,
        options,
        save,
        batched=batched,
        fields=COLUMNS,
        task=task,
        on_goals=on_rows,
        window=window,
    )


def plan_file(
    body,
    goals,
    out,
    starts=None,
    *,
    client=None,
    shard_size: int | None = None,
    resume: bool = False,
    progress: bool = False,
    **plan_batch_options,
):
    """Plan a goal file on a Dask cluster into a results CSV, resumably (as `slidejax batch`).

    **Arguments:**
    - `body`: a `Body`, or a body file / built-in name as `slidejax batch --body` takes.
    - `goals`: a goal file (CSV with header X,Y,theta and optionally X0,Y0,theta0, or
      .npy (N, 3)), read a shard at a time, or an (N, 3) array; `starts`: for an array
      of goals, as for `plan_batch`.
    - `out`: the results CSV (the columns of `slidejax batch`), in input order. Parts
      are kept in `<out>.parts/` until every row is done.
    - `client`, `shard_size`, `plan_batch_options`: as for `slidejax.dask.plan_batch`.
    - `resume`: continue an interrupted run with the same inputs (verified parts are kept).
    - `progress`: a tqdm bar of the goals finished across the cluster.

    **Returns:** the path of the CSV. Raises `ShardsFailed` when shards keep failing: the
    other shards' rows are saved, and the same call with `resume=True` plans only the rest.
    The client's memory holds a few shards of goals and rows, whatever the file's length.
    """
    from slidejax._body._body import Body
    from slidejax._cli import _io
    from slidejax._cli._goal_files import open_goals

    if isinstance(body, Body):
        body_key = _writer.fingerprint(*_host_leaves(body))
    else:
        body_key = _io.resolve_body(body).read_bytes()
        body = _io.load_body(body)
    if isinstance(goals, (str, bytes)) or hasattr(goals, "__fspath__"):
        if starts is not None:
            raise ValueError("give starts in the goal file (columns X0,Y0,theta0), not beside a goal file")
        goals = open_goals(goals)
    source, _, _ = _api.prepare_source(body, goals, starts)
    key = _writer.fingerprint(
        source.column("goals"),
        source.column("starts", zeros=True),
        body_key,
        sorted((k, repr(v)) for k, v in plan_batch_options.items()),
    )
    writer = _writer.ResultWriter(out, source, key, resume=resume)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=source.n, initial=writer.n_done, unit="goal", desc="slidejax.dask")
    try:
        with _cluster.connect(client=client) as c:
            failures = plan_into(
                writer,
                body,
                source,
                None,
                plan_batch_options,
                client=c,
                shard_size=shard_size,
                on_rows=None if bar is None else bar.update,
            )
    finally:
        if bar is not None:
            bar.close()
    if failures:
        hint = f"; the other rows are saved in {writer.parts}: call again with resume=True to plan the rest"
        raise _runner.ShardsFailed(failures, partial=writer.parts, hint=hint)
    return writer.finish()


def _host_leaves(body) -> list:
    import slidejax._compiled._aot as _aot

    leaves, _, identity = _aot.split(body)
    return [np.asarray(x) for x in leaves] + [identity]
