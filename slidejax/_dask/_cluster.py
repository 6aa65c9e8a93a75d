"""Which Dask cluster a batch runs on, and how its worker processes are set up for JAX.

`connect(address)` opens a client: `None` or "local" starts an embedded `LocalCluster` of
one single-threaded worker process per core (closed again afterwards), "tcp://HOST:PORT"
joins a running scheduler and a path to a `scheduler.json` (written by `dask scheduler
--scheduler-file`, or by dask-jobqueue) joins the scheduler it names. A client passed in is
used as it is and left open.

Workers plan with XLA's CPU runtime, whose thread pool ignores `OMP_NUM_THREADS`: its size
is set by `XLA_FLAGS`, read once when JAX starts. The embedded cluster therefore hands its
worker processes an environment (`worker_environment`) before they import anything; on a
cluster started elsewhere `LimitThreads`, a worker plugin, sets the same flag when it is
registered (`_plugin`), before the first task imports JAX on a fresh worker.
"""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path

import slidejax._batch._parallel as _parallel

CONNECT_TIMEOUT_S = 10.0  # an unreachable scheduler is reported after this long


def require():
    """The `distributed` module; ValueError saying how to install it if it is missing."""
    try:
        import distributed
    except ImportError:
        raise ValueError("slidejax.dask needs dask and distributed: pip install 'slidejax[dask]'") from None
    return distributed


def xla_flags(threads: int, flags: str = "") -> str:
    """`flags` with XLA's CPU runtime limited to `threads` threads (its intra-op pool)."""
    kept = [f for f in flags.split() if "multi_thread_eigen" not in f and "intra_op_parallelism" not in f]
    wanted = ["--xla_cpu_multi_thread_eigen=false", f"intra_op_parallelism_threads={int(threads)}"]
    return " ".join(kept + wanted)


def worker_environment(threads: int = 1) -> dict:
    """The environment of an embedded cluster's worker processes: `_parallel`'s for worker
    processes (CPU, errors as NaN, slidejax importable as here) with XLA's threads limited.

    Without JAX's persistent compilation cache: a worker keeps whole compiled executables
    in slidejax's own on-disk cache (`_compiled._aot`), so that the first worker on a host
    compiles and the others load, neither tracing nor compiling; the two caches do not mix
    in one process (an executable that JAX's cache handed back serialises incompletely).
    """
    env = _parallel._child_environment()
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["XLA_FLAGS"] = xla_flags(threads, env.get("XLA_FLAGS", ""))
    return env


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def local_cluster(workers: int | None = None):
    """An embedded `LocalCluster`: `workers` (default: one per core) spawned worker processes
    of one thread each, each started with `worker_environment`."""
    distributed = require()
    n = _cores() if workers is None else int(workers)
    return distributed.LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",  # any free port: the scheduler's HTTP server starts even with None
        env=worker_environment(1),
        silence_logs=logging.ERROR,
    )


def _describe(address) -> str:
    return (
        f"--dask must be 'local', a scheduler address tcp://HOST:PORT or a scheduler.json file, "
        f"got {address!r}"
    )


@contextlib.contextmanager
def connect(address=None, client=None):
    """A `distributed.Client` for `address` (see the module docstring), or `client` itself.

    Raises ValueError in one line for a malformed address, a missing scheduler file, a
    scheduler that does not answer within `CONNECT_TIMEOUT_S`, or a missing extra.
    """
    distributed = require()
    if client is not None:
        _register(client)
        yield client
        return
    text = "local" if address is None else str(address)
    cluster = None
    try:
        if text == "local":
            cluster = local_cluster()
            opened = distributed.Client(cluster)
        elif "://" in text:
            scheme, _, rest = text.partition("://")
            if scheme not in ("tcp", "tls", "ws", "wss", "inproc") or not rest:
                raise ValueError(_describe(address))
            opened = _open(distributed, text, address=text)
        elif text.endswith(".json"):
            if not Path(text).is_file():
                raise ValueError(
                    f"--dask {text}: no such scheduler file; start the scheduler with --scheduler-file"
                )
            opened = _open(distributed, text, scheduler_file=text)
        else:
            raise ValueError(_describe(address))
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise
    try:
        _register(opened)
        yield opened
    finally:
        opened.close()
        if cluster is not None:
            cluster.close()


def _register(client):
    import slidejax._dask._plugin as _plugin

    client.register_plugin(_plugin.LimitThreads())


def _open(distributed, text: str, **where):
    try:
        return distributed.Client(**where, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as e:
        why = " ".join(str(e).split()) or type(e).__name__
        raise ValueError(f"cannot reach the Dask scheduler {text} ({why[:200]})") from None
