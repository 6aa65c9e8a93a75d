"""What a Dask worker runs: one shard of goals through `slidejax.plan_batch`, as plain data.

A shard is a contiguous range of rows, named by it (`shard_name`), so that a failure can be
reported with its rows. The body travels as a `Body` of numpy arrays (and its frozen
friction strategy), the options as a dict of plain values: no jitted function is pickled.
Each worker process compiles once: `plan_batch` keeps its executables in the process
(`_compiled._aot`) and in the host's on-disk cache, which a second worker on that host loads.
"""

from __future__ import annotations

import dataclasses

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


def same_defaults(obj, _seen=None):
    """`obj` (a body, after pickling) with each dataclass field that equals its default set
    to the default object itself, in place, and returned.

    The compiled executables are keyed by the repr of the body's static part, and equinox's
    repr leaves out a field only when it *is* its default; pickling makes equal copies, so
    a worker's `CentredRule()` would print as `CentredRule(switch=8.0, ...)` and miss the
    executables that this host's other processes keep on disk.
    """
    seen = set() if _seen is None else _seen
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type) or id(obj) in seen:
        return obj
    seen.add(id(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name, None)
        default = f.default
        if default is not dataclasses.MISSING and value is not default and type(value) is type(default):
            if isinstance(default, (bool, int, float, str, type(None))) and value == default:
                object.__setattr__(obj, f.name, default)  # a frozen dataclass: set as its __init__ does
                continue
        same_defaults(value, seen)
    return obj


def plan_shard(body, goals, starts, options: dict, fields=None) -> dict:
    """Plan one shard on this worker: the `Plan`'s fields as numpy arrays, in row order;
    only `fields` (names) when given, so that a file form moves its columns, not the
    iterates and histories (about 20 times as many numbers).

    `options` are `slidejax.plan_batch`'s keyword arguments; `threads` defaults to 1: a
    worker runs one shard per thread of its own (`--nthreads`), so a shard needs no more.
    """
    import slidejax as sj
    from slidejax._plan._schema import PLAN_FIELDS

    options = dict(options)
    if options.get("threads") is None:
        options["threads"] = 1
    plan = sj.plan_batch(same_defaults(body), goals, starts, **options)
    return {
        name: None if getattr(plan, name) is None else np.asarray(getattr(plan, name)) for name in PLAN_FIELDS
    }


_WARMED: set = set()  # (body identity, options) this worker process has planned already


def warm(body, goals, starts, options: dict) -> float:
    """Compile (or load) this worker's executables on a few goals, once per process for a
    body shape and options; returns the seconds taken (0 when warm already)."""
    import time

    import slidejax._compiled._aot as _aot

    key = (_aot.split(same_defaults(body))[2], repr(sorted(options.items())))
    if key in _WARMED:
        return 0.0
    t0 = time.perf_counter()
    plan_shard(body, goals, starts, options)
    _WARMED.add(key)
    return time.perf_counter() - t0
