"""Parallel work: threads in this process (`in_threads`, the default on CPU: chunks, the
lanes of each thread, certifying and Jacobian calls) or worker processes (`in_workers`,
chunks only, `plan_batch(workers=...)`).

XLA's CPU runtime releases the GIL while a compiled call runs, so two Python threads each
calling the compiled planner keep two cores busy without a second process, a second
compilation or pickling. Worker processes remain for bodies whose density function is
wanted in isolation, or for machines where threads contend.
"""

from __future__ import annotations

import atexit
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import threading
import traceback
from concurrent.futures import ThreadPoolExecutor

import jax

from ._chunk import BatchSetup, solve_chunk

_CACHE = []
_PLAN_HERE = True  # this process plans chunks too; tests turn it off to exercise the helpers


def default_threads() -> int:
    """The CPU cores this process may use, on a CPU backend; 1 on accelerators."""
    if jax.devices()[0].platform != "cpu":
        return 1
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def in_threads(solve, tasks, threads: int):
    """Yield `solve(task)` for each task, in order, computed by up to `threads` threads."""
    if threads <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield solve(t)
        return
    with ThreadPoolExecutor(max_workers=min(threads, len(tasks)), thread_name_prefix="slidejax") as executor:
        futures = [executor.submit(solve, t) for t in tasks]
        try:
            for f in futures:
                yield f.result()
        finally:
            for f in futures:
                f.cancel()


def _worker_main():
    """Entry of a worker process: read the `BatchSetup`, then plan pickled chunks until EOF."""
    results = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints go to stderr, the pipe carries only results
    source = sys.stdin.buffer
    setup = pickle.load(source)
    while True:
        try:
            task = pickle.load(source)
        except EOFError:
            return
        try:
            reply = ("ok", solve_chunk(setup, None, task))
        except Exception:
            reply = ("error", traceback.format_exc())
        pickle.dump(reply, results)
        results.flush()


def _compilation_cache() -> str:
    """jax's persistent compilation cache if one is set, else a private one for this process.

    Each batch starts fresh workers; with a shared cache only the first compiles.
    """
    # a flag jax adds to its Config as a property at import, unknown to pyright
    configured = jax.config.jax_compilation_cache_dir  # pyright: ignore[reportAttributeAccessIssue]
    if configured:
        return configured
    if not _CACHE:
        _CACHE.append(tempfile.mkdtemp(prefix="slidejax-xla-cache-"))
        atexit.register(shutil.rmtree, _CACHE[0], ignore_errors=True)
    return _CACHE[0]


def _child_environment() -> dict:
    """Workers: CPU only, a shared compilation cache, slidejax importable as here."""
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env["JAX_COMPILATION_CACHE_DIR"] = _compilation_cache()
    # jax does not cache executables with host callbacks, and the forward-mode derivative
    # of diffrax's event time holds one (a lineax error check). With errors as NaN the
    # check is a select: no callback, the same numbers, and a failing row cannot raise for
    # the whole batch.
    env["EQX_ON_ERROR"] = "nan"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


def check_picklable(setup: BatchSetup) -> bytes:
    """`setup` pickled; ValueError unless the body and solver can travel to another process."""
    fn = getattr(setup.body, "density_fn", None)
    if fn is not None and getattr(fn, "__module__", None) == "__main__":
        raise ValueError(
            "workers > 1 sends the body to other processes, which cannot import a density "
            "function defined in __main__; move it to an importable module or use workers=1"
        )
    try:
        return pickle.dumps(setup)
    except Exception as e:
        raise ValueError(
            "workers > 1 sends the body and solver to other processes, so they must pickle "
            f"({type(e).__name__}: {e}); define a density function at module level, not as a "
            "lambda or closure, or use workers=1"
        ) from None


def in_workers(setup: BatchSetup, tasks, workers):
    """Yield the results of `tasks` in order, planned here and by `workers - 1` subprocesses.

    This process plans chunks from the start (its compiled function may be warm); each
    helper first plans a copy of chunk 0 to start up and compile, and only then takes real
    chunks, so a small batch never waits for a helper that is still compiling. Helpers are
    plain subprocesses fed through pipes rather than multiprocessing: nothing re-imports
    the caller's main module, so scripts need no `if __name__ == "__main__"` guard.
    """
    blob = check_picklable(setup)
    results: list[dict | None] = [None] * len(tasks)
    ready = [threading.Event() for _ in tasks]
    errors, stop, lock, cursor = [], threading.Event(), threading.Lock(), [0]

    def claim():
        with lock:
            i = cursor[0]
            if i >= len(tasks) or stop.is_set():
                return None
            cursor[0] += 1
            return i

    def ask(p, task):
        pickle.dump(task, p.stdin)
        p.stdin.flush()
        status, value = pickle.load(p.stdout)
        if status != "ok":
            raise RuntimeError(f"a plan_batch worker failed:\n{value}")
        return value

    def feed(p):
        i = None
        try:
            p.stdin.write(blob)
            ask(p, tasks[0])  # warm-up: start, trace, compile
            while (i := claim()) is not None:
                results[i] = ask(p, tasks[i])
                ready[i].set()
            p.stdin.close()
        except Exception as e:
            if not stop.is_set():
                if isinstance(e, (EOFError, OSError)):
                    e = RuntimeError(f"a plan_batch worker died (exit code {p.poll()}); see its stderr")
                errors.append(e)
                stop.set()
            if i is not None:
                ready[i].set()

    env, code = _child_environment(), "from slidejax._batch._parallel import _worker_main; _worker_main()"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        for _ in range(min(workers - 1, len(tasks) - 1))
    ]
    feeders = [threading.Thread(target=feed, args=(p,), daemon=True) for p in procs]
    for t in feeders:
        t.start()
    try:
        for i in range(len(tasks)):
            while not ready[i].is_set() and not errors:
                j = claim() if _PLAN_HERE else None
                if j is None:
                    ready[i].wait(timeout=0.1)
                else:
                    results[j] = solve_chunk(setup, None, tasks[j])
                    ready[j].set()
            if errors:
                raise errors[0]
            yield results[i]
            results[i] = None
    finally:
        stop.set()
        for p, t in zip(procs, feeders):
            if t.is_alive():  # still starting up or failed: not needed any more
                p.kill()
            p.wait()
            t.join()
