"""What a Dask worker runs: one shard of goals through `slidejax.plan_batch`, as plain data.

A shard is a contiguous range of rows, named by it (`shard_name`), so that a failure can be
reported with its rows. The body travels as a `Body` of numpy arrays (and its frozen
friction strategy), the options as a dict of plain values: no jitted function is pickled.
Each worker process compiles once: `plan_batch` keeps its executables in the process
(`_compiled._aot`) and in the host's on-disk cache, which a second worker on that host loads.
"""

from __future__ import annotations

import numpy as np

# plan_batch's options that only make sense in the calling process
LOCAL_ONLY = ("on_chunk", "progress", "workers", "devices", "stats")


def shard_name(start: int, stop: int) -> str:
    """The name of the shard of rows start..stop-1, as tasks and error messages show it."""
    return f"slidejax-shard-{start}-{stop}"


def shard_ranges(gaps, shard_size: int) -> list[tuple[int, int]]:
    """Ranges [start, stop) of at most `shard_size` rows covering the ranges `gaps`, in order."""
    return [(a, min(a + shard_size, stop)) for lo, stop in gaps for a in range(lo, stop, shard_size)]


def host_rows(tree, start: int, stop: int):
    """Rows start..stop-1 of a stacked body (leading axis N on every array)."""
    import equinox as eqx
    import jax

    return jax.tree_util.tree_map(lambda x: x[start:stop] if eqx.is_array(x) else x, tree)


def plan_shard(body, goals, starts, options: dict, fields=None, report=None) -> dict:
    """Plan one shard on this worker: the `Plan`'s fields as numpy arrays, in row order;
    only `fields` (names) when given, so that a file form moves its columns, not the
    iterates and histories (about 20 times as many numbers).

    `options` are `slidejax.plan_batch`'s keyword arguments; `threads` defaults to 1: a
    worker runs one shard per thread of its own (`--nthreads`), so a shard needs no more.
    `report`: where the finished rows are reported chunk by chunk (`_progress.reporter`).
    """
    import slidejax as sj
    import slidejax._dask._progress as _progress
    from slidejax._plan._schema import PLAN_FIELDS

    options = dict(options)
    if options.get("threads") is None:
        options["threads"] = 1
    plan = sj.plan_batch(body, goals, starts, on_chunk=_progress.reporter(report, len(goals)), **options)
    names = PLAN_FIELDS if fields is None else fields
    return {name: None if getattr(plan, name) is None else np.asarray(getattr(plan, name)) for name in names}


_WARMED: set = set()  # (body identity, options) this worker process has planned already


def warm(body, goals, starts, options: dict) -> float:
    """Compile (or load) this worker's executables on a few goals, once per process for a
    body shape and options; returns the seconds taken (0 when warm already)."""
    import time

    import slidejax._compiled._aot as _aot

    key = (_aot.split(body)[2], repr(sorted(options.items())))
    if key in _WARMED:
        return 0.0
    t0 = time.perf_counter()
    plan_shard(body, goals, starts, options)
    _WARMED.add(key)
    return time.perf_counter() - t0
