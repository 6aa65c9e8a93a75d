"""Shards through a Dask cluster: warm the workers, keep a bounded window of shards in
flight, hand each finished shard to the caller once, and report the shards that fail.

Delivery is exactly once per row: a shard is one task, whose result the scheduler accepts
from one worker only. When a worker process dies (SIGKILL, out of memory, a lost host), the
scheduler runs its shards again elsewhere; a shard whose task raises is retried `retries`
times; a shard that still fails, or whose workers keep dying (the scheduler's
`distributed.scheduler.allowed-failures`), is reported by name with its rows, and the other
shards are delivered as usual.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import uuid
from collections.abc import Callable

import slidejax._dask._tasks as _tasks

RETRIES = 2  # reruns of a shard whose task raised (a dead worker's shards rerun regardless)


@dataclasses.dataclass(frozen=True)
class ShardFailure:
    """A shard that did not finish: its name, its rows start..stop-1 and the last error."""

    name: str
    start: int
    stop: int
    error: str

    def __str__(self) -> str:
        return f"{self.name} (rows {self.start}..{self.stop - 1}) failed: {self.error}"


class ShardsFailed(RuntimeError):
    """Raised after a Dask batch when some shards failed for good; the others were delivered.

    **Attributes:** `failures`, a list of `ShardFailure` (name, rows, error); `partial`, what
    the call had finished (the in-memory form: the `Plan`'s fields with the failed rows
    NaN and status NONFINITE; the file form: the parts folder, for `--resume`).
    """

    def __init__(self, failures, partial=None, hint: str = ""):
        self.failures = list(failures)
        self.partial = partial
        lines = "; ".join(str(f) for f in self.failures[:5])
        more = f" (and {len(self.failures) - 5} more)" if len(self.failures) > 5 else ""
        super().__init__(f"{len(self.failures)} shard(s) failed: {lines}{more}{hint}")


def warm_workers(client, body, goals, starts, options: dict) -> dict:
    """Plan `goals` once on every worker before the timed work: the first worker compiles
    and fills its host's on-disk cache, then the others start together and load it (on
    their own hosts they compile side by side). One task per worker, each asking for its
    worker (not `client.map`, which may give two to one worker and leave another compiling
    while the shards run); a worker that dies meanwhile leaves its task to another.
    Returns {worker address: seconds}."""
    workers = sorted(client.scheduler_info()["workers"])
    seconds = {}
    for group in (workers[:1], workers[1:]):
        futures = {
            w: client.submit(
                _tasks.warm, body, goals, starts, options, workers=[w], allow_other_workers=True, pure=False
            )
            for w in group
        }
        for w, f in futures.items():
            seconds[w] = f.result()
    return seconds


def run_shards(
    client,
    body,
    source,
    ranges,
    options: dict,
    on_result: Callable,
    *,
    batched: bool = False,
    window: int | None = None,
    fields: tuple | None = None,
    task: Callable = _tasks.plan_shard,
    on_goals: Callable | None = None,
) -> list[ShardFailure]:
    """Plan rows `ranges` (a list of [start, stop)) of the goal source `source`
    (`_cli._goal_files`) on `client`'s cluster.

    `on_result(start, stop, fields)` is called once per finished shard, in completion
    order, with the `Plan`'s fields as numpy arrays (only `fields`, names, when given). At
    most `window` shards (default: two per worker thread, plus two) are in flight, and a
    shard's goals are read from `source` only when it is submitted, so the caller's memory
    holds a few shards whatever the number of goals. `batched`: `body` carries a leading axis
    N (one body per goal) and travels sliced with each shard; otherwise it is sent to every
    worker once. `on_goals(increment)`: the goals finished across the cluster, as the
    workers report them chunk by chunk (`_progress`); negative when a failed shard's are
    taken back.
    """
    import distributed

    import slidejax._dask._progress as _progress

    if not ranges:
        return []
    slots = sum(w["nthreads"] for w in client.scheduler_info()["workers"].values())
    window = 2 * max(1, slots) + 2 if window is None else window
    shared = None if batched else client.scatter(body, broadcast=True, hash=False)
    run = uuid.uuid4().hex[:8]
    progress = None if on_goals is None else _progress.Progress(client, on_goals)
    pending = iter(ranges)
    where = {}
    done = distributed.as_completed()

    def submit():
        for a, b in pending:
            shard_body = _tasks.host_rows(body, a, b) if batched else shared
            name = _tasks.shard_name(a, b)
            report = None if progress is None else progress.report(name)
            goals, starts = source.read(a, b)
            quiet()
            f = client.submit(
                task, shard_body, goals, starts, options, fields, report, key=f"{name}-{run}", retries=RETRIES
            )
            where[f.key] = (a, b)
            done.add(f)
            return

    failures = []
    with _unlogged(client) as quiet, contextlib.ExitStack() as stack:
        if progress is not None:
            stack.callback(progress.close)
        for _ in range(window):
            submit()
        for f in done:
            a, b = where.pop(f.key)
            name = _tasks.shard_name(a, b)
            if f.status == "finished":
                on_result(a, b, f.result())
                if progress is not None:
                    progress.delivered(name, b - a)
            else:
                failures.append(ShardFailure(name, a, b, _error_text(f)))
                if progress is not None:
                    progress.failed(name)
            f.release()
            submit()
    return failures


@contextlib.contextmanager
def _unlogged(client):
    """Quiet the streams that would keep every shard's goals: Dask's batched streams keep
    their last 1,000 messages under 1 MB for debugging (`distributed.admin.low-level-log-length`),
    and a shard's messages hold its goals. Yields `quiet()`, called before each submission: it
    empties the log of the client's stream to the scheduler and, for a scheduler in this
    process (an embedded cluster's), of its streams to the workers, a restarted worker's
    included. The logs are put back afterwards."""
    saved = {}

    def quiet():
        scheduler = getattr(getattr(client, "cluster", None), "scheduler", None)
        streams = [
            getattr(client, "scheduler_comm", None),
            *list(getattr(scheduler, "stream_comms", {}).values()),
        ]
        for stream in streams:
            log = getattr(stream, "recent_message_log", None)
            if stream is not None and log is not None and log.maxlen != 0:
                saved.setdefault(id(stream), (stream, log))
                stream.recent_message_log = collections.deque(maxlen=0)

    try:
        yield quiet
    finally:
        for stream, log in saved.values():
            stream.recent_message_log = log


def _error_text(future) -> str:
    try:
        e = future.exception()
    except Exception as err:  # the future was cancelled or lost
        e = err
    return " ".join(f"{type(e).__name__}: {e}".split())[:300]
