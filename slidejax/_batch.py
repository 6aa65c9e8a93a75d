"""Batched planning: thousands of goals through one compiled, vmapped planner.

`plan_batch` cuts the goals into chunks of one fixed size, pads the last chunk with copies
of a valid row, and runs every chunk through the same `jit(vmap(_plan))`, so one
compilation serves any number of goals. Rows are independent and each carries its own
status. A row whose goal, start or body is NaN/inf is swapped for a copy of a valid row
before solving and reported as NONFINITE: under `vmap` the while-loops of a chunk run in
lock-step until every row is done, so a poisoned row would not spoil its neighbours'
numbers but would hold the whole chunk to `max_steps` and `max_iterations`.

Parallelism: one XLA CPU device runs these while-loops on one core, so on CPU the chunks go
to worker processes (`workers=2`); on accelerators a chunk is sharded over a 1-D device
mesh (`devices`).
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
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

from ._body import Body
from ._dynamics import SolverSettings
from ._planner import FORMULATIONS, Plan, _plan, _resolve_method
from ._residuals import Tolerance
from ._status import PlanStatus

# Counts traces of the chunk function (a trace happens once per compilation); tests read it
# to check that one chunk size serves every batch length.
_TRACES = {"chunk": 0}


@eqx.filter_jit
def _plan_chunk(body, goals, starts, method, formulation, tol, max_iterations, settings, body_batched):
    _TRACES["chunk"] += 1

    def one(b, goal, start):
        return _plan(b, goal, start, None, method, formulation, tol, max_iterations, settings)

    body_axis = eqx.if_array(0) if body_batched else None
    return eqx.filter_vmap(one, in_axes=(body_axis, 0, 0))(body, goals, starts)


def stack_bodies(bodies: Sequence[Body]) -> Body:
    """One `Body` whose array leaves carry a leading axis, for `plan_batch` (one body per goal).

    The bodies must share their node-cloud shape and friction strategy: the same polygon
    with other `mu`, `g` or densities, or polygons with equally many triangles. For a
    parameter sweep of one body, `jax.vmap(lambda mu: body.replace(mu=mu))(mus)` does the same.
    """
    bodies = list(bodies)
    if not bodies or not all(isinstance(b, Body) for b in bodies):
        raise ValueError("stack_bodies needs a non-empty list of slidejax.Body objects")
    structure = [jax.tree_util.tree_structure(b) for b in bodies]
    shapes = [[np.shape(x) for x in jax.tree_util.tree_leaves(b)] for b in bodies]
    for k in range(1, len(bodies)):
        if structure[k] != structure[0] or shapes[k] != shapes[0]:
            raise ValueError(
                f"body {k} differs from body 0 in its friction strategy, density function or "
                "node-cloud shape; stack only bodies built the same way (same polygon "
                "triangulation and GaussQuadrature), e.g. body.replace(mu=...) of one body"
            )
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *bodies)


def _poses(name: str, value, n=None) -> np.ndarray:
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(value)):
        raise ValueError(
            f"plan_batch runs on concrete {name}, not inside jit/vmap; "
            "inside traced code vmap slidejax.plan over array goals instead"
        )
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (N, 3) array of poses (X, Y, theta), got {value!r}") from None
    if n is not None and arr.shape == (3,):
        arr = np.broadcast_to(arr, (n, 3)).copy()  # one start shared by every goal
    want = "(N, 3)" if n is None else f"({n}, 3), like goals"
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        raise ValueError(
            f"{name} must have shape {want}: one pose (X, Y, theta) per row, got shape {arr.shape}"
            + ("; for a single goal use slidejax.plan or goals[None]" if arr.shape == (3,) else "")
        )
    return arr


def _host_body(body, n):
    """(body with numpy leaves, batched?); a batched body carries axis N on every array."""
    if not isinstance(body, Body):
        raise ValueError(f"body must be a slidejax.Body, got {type(body).__name__}")
    host = jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array(x) else x, body)
    ndim = np.ndim(host.mass)
    if ndim == 0:
        return host, False
    leaves = [x for x in jax.tree_util.tree_leaves(host) if eqx.is_array(x)]
    if ndim != 1 or any(x.ndim == 0 or x.shape[0] != n for x in leaves):
        raise ValueError(
            f"a batched body must carry a leading axis of length N = {n} (one body per goal) on "
            "every array; build it with slidejax.stack_bodies([...]) or "
            "jax.vmap(lambda mu: body.replace(mu=mu))(mus)"
        )
    for name in ("mu", "g"):
        value = getattr(host, name)
        wrong = np.flatnonzero(np.isfinite(value) & ~(value > 0))
        if wrong.size:
            raise ValueError(f"{name} must be > 0 for every body; rows {wrong[:10].tolist()} are not")
    return host, True


def _finite_rows(tree, n) -> np.ndarray:
    ok = np.ones(n, bool)
    for x in jax.tree_util.tree_leaves(tree) if n else ():
        if eqx.is_array(x) and np.issubdtype(x.dtype, np.inexact):
            ok &= np.all(np.isfinite(x.reshape(n, -1)), axis=1)
    return ok


def _blank(m, k, n_unknowns) -> dict:
    """Fields of a Plan for m rows that were never solved (status NONFINITE)."""
    nan = np.nan
    return dict(
        velocity=np.full((m, 3), nan),
        stop_time=np.full(m, nan),
        converged=np.zeros(m, bool),
        iterations=np.zeros(m, np.int32),
        ode_solves=np.zeros(m, np.int32),
        residual=np.full(m, nan),
        status=np.full(m, int(PlanStatus.NONFINITE), np.int32),
        final_pose=np.full((m, 3), nan),
        history=np.full((m, k), nan),
        iterates=np.full((m, k, n_unknowns), nan),
    )


def _solve(host_body, batched, config, mesh, goals, starts, body_rows) -> dict:
    """One padded chunk through the compiled planner; numpy fields."""
    body = body_rows if batched else host_body
    args = (jnp.asarray(goals), jnp.asarray(starts))
    if mesh is not None:
        rows = NamedSharding(mesh, PartitionSpec("goals"))
        args = jax.device_put(args, rows)
        body = jax.device_put(body, rows if batched else NamedSharding(mesh, PartitionSpec()))
    out = _plan_chunk(body, *args, *config, batched)
    return {name: np.asarray(getattr(out, name)) for name in _blank(0, 0, 0)}


def _worker_main():
    """Entry of a worker process: read (body, config), then plan pickled chunks until EOF."""
    results = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints go to stderr, the pipe carries only results
    source = sys.stdin.buffer
    host_body, batched, config = pickle.load(source)
    while True:
        try:
            task = pickle.load(source)
        except EOFError:
            return
        try:
            reply = ("ok", _solve(host_body, batched, config, None, *task))
        except Exception:
            reply = ("error", traceback.format_exc())
        pickle.dump(reply, results)
        results.flush()


_CACHE = []
_PLAN_HERE = True  # this process plans chunks too; tests turn it off to exercise the helpers


def _compilation_cache() -> str:
    """jax's persistent compilation cache if one is set, else a private one for this process.

    Each batch starts fresh workers; with a shared cache only the first compiles.
    """
    configured = jax.config.jax_compilation_cache_dir
    if configured:
        return configured
    if not _CACHE:
        _CACHE.append(tempfile.mkdtemp(prefix="slidejax-xla-cache-"))
        atexit.register(shutil.rmtree, _CACHE[0], ignore_errors=True)
    return _CACHE[0]


def _child_environment() -> dict:
    """Workers: CPU only (XLA runs these while-loops on one thread anyway: a one-thread
    flag measured no different), a shared compilation cache, slidejax importable as here."""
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


def _in_workers(payload, tasks, workers):
    """Yield the results of `tasks` in order, planned here and by `workers - 1` subprocesses.

    This process plans chunks from the start (its compiled function may be warm); each
    helper first plans a copy of chunk 0 to start up and compile, and only then takes real
    chunks, so a small batch never waits for a helper that is still compiling. Helpers are
    plain subprocesses fed through pipes rather than multiprocessing: nothing re-imports
    the caller's main module, so scripts need no `if __name__ == "__main__"` guard.
    """
    fn = getattr(payload[0], "density_fn", None)
    if fn is not None and getattr(fn, "__module__", None) == "__main__":
        raise ValueError(
            "workers > 1 sends the body to other processes, which cannot import a density "
            "function defined in __main__; move it to an importable module or use workers=1"
        )
    try:
        blob = pickle.dumps(payload)
    except Exception as e:
        raise ValueError(
            "workers > 1 sends the body and solver to other processes, so they must pickle "
            f"({type(e).__name__}: {e}); define a density function at module level, not as a "
            "lambda or closure, or use workers=1"
        ) from None
    results, ready = [None] * len(tasks), [threading.Event() for _ in tasks]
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

    env, code = _child_environment(), "from slidejax._batch import _worker_main; _worker_main()"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        for _ in range(min(workers - 1, len(tasks) - 1))
    ]
    threads = [threading.Thread(target=feed, args=(p,), daemon=True) for p in procs]
    for t in threads:
        t.start()
    host_body, batched, config = payload
    try:
        for i in range(len(tasks)):
            while not ready[i].is_set() and not errors:
                j = claim() if _PLAN_HERE else None
                if j is None:
                    ready[i].wait(timeout=0.1)
                else:
                    results[j] = _solve(host_body, batched, config, None, *tasks[j])
                    ready[j].set()
            if errors:
                raise errors[0]
            yield results[i]
            results[i] = None
    finally:
        stop.set()
        for p, t in zip(procs, threads):
            if t.is_alive():  # still starting up or failed: not needed any more
                p.kill()
            p.wait()
            t.join()


def _mesh(devices, workers):
    if devices is None:
        found = jax.devices()
        if found[0].platform == "cpu" or len(found) == 1 or workers > 1:
            return None
        devices = found
    devices = list(devices)
    if workers > 1:
        raise ValueError("give either workers (CPU processes) or devices (an accelerator mesh), not both")
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ValueError(f"devices must be a non-empty list of jax devices (jax.devices()), got {devices!r}")
    if any(d.process_index != jax.process_index() for d in devices):
        raise ValueError(
            "devices must belong to this process (jax.local_devices()); across hosts let each "
            "process plan its own share of the goals (see the README, multi-host planning)"
        )
    # jax 0.10: diffrax's while-loops need the Auto axis type under a Mesh.
    return Mesh(np.array(devices), ("goals",), axis_types=(AxisType.Auto,))


def plan_batch(
    body,
    goals,
    starts=None,
    method="newton",
    formulation: str = "event",
    *,
    chunk_size: int = 256,
    devices=None,
    workers: int = 1,
    progress: bool = False,
    tol: Tolerance = Tolerance(),
    max_iterations: int = 40,
    settings: SolverSettings = SolverSettings(),
    on_chunk: Callable | None = None,
) -> Plan:
    """Plan many goals at once; the same answers as `plan` called goal by goal.

    **Arguments:**
    - `body`: a `Body`, or one body per goal: a `Body` whose arrays carry a leading axis N
      (`stack_bodies([...])`, or `jax.vmap(lambda mu: body.replace(mu=mu))(mus)`).
    - `goals`: (N, 3) poses (X, Y, theta); `starts`: None (the origin), one pose, or (N, 3).
    - `method`, `formulation`, `tol`, `max_iterations`, `settings`: as for `plan`.
    - `chunk_size`: goals per compiled call; the last chunk is padded, so one compilation
      serves every N. Rounded up to a multiple of the number of devices.
    - `devices`: jax devices to shard each chunk over (default: all, on a multi-GPU host).
    - `workers`: processes planning chunks side by side on CPU, this one included (the
      body must pickle). Each extra process costs a start-up and a compilation (shared
      through jax's persistent cache when one is set), so it pays off for large batches.
    - `progress`: show a tqdm bar with goals/s.
    - `on_chunk(start_index, plan_chunk)`: called after each chunk, in order, with a `Plan`
      of numpy arrays for rows start_index, start_index + 1, ... (for writing results as
      they come and resuming).

    **Returns:** a `Plan` whose fields carry a leading axis N, in input order. Rows whose
    goal, start or body is not finite have status NONFINITE and velocity NaN.

    Example:
    >>> p = slidejax.plan_batch(body, goals)          # goals: (N, 3)
    >>> p.velocity[p.converged], p.message
    """
    goals = _poses("goals", goals)
    n = goals.shape[0]
    starts = np.zeros((n, 3)) if starts is None else _poses("starts", starts, n)
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be 'event' or 'tpbv', got {formulation!r}")
    solver = _resolve_method(method)
    for name, value, low in (("max_iterations", max_iterations, 0), ("chunk_size", chunk_size, 1)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (processes), got {workers!r}")
    if on_chunk is not None and not callable(on_chunk):
        raise ValueError("on_chunk must be a function on_chunk(start_index, plan_chunk) or None")
    host_body, batched = _host_body(body, n)
    mesh = _mesh(devices, workers)
    width = 1 if mesh is None else mesh.size
    chunk = -(-int(chunk_size) // width) * width
    config = (solver, formulation, tol, int(max_iterations), settings)

    good = _finite_rows(goals, n) & _finite_rows(starts, n)
    if batched:
        good &= _finite_rows(host_body, n)
    valid = np.flatnonzero(good)
    bounds = [(s, min(s + chunk, n)) for s in range(0, n, chunk)]
    tasks, solved = [], []
    for s, e in bounds:
        if valid.size == 0:
            solved.append(False)
            continue
        local = np.flatnonzero(good[s:e]) + s
        src = np.arange(s, e)
        src[~good[s:e]] = local[0] if local.size else valid[0]  # a valid row keeps lock-step short
        src = np.concatenate([src, np.full(chunk - (e - s), src[0])])
        rows = jax.tree_util.tree_map(lambda x: x[src], host_body) if batched else None
        tasks.append((goals[src], starts[src], rows))
        solved.append(True)

    if workers > 1 and tasks:
        results = _in_workers((host_body, batched, config), tasks, int(workers))
    else:
        results = (_solve(host_body, batched, config, mesh, *t) for t in tasks)

    bar = None
    if progress:
        try:
            from tqdm import tqdm
        except ImportError:
            raise ValueError("progress=True needs tqdm: pip install tqdm") from None
        bar = tqdm(total=n, unit="goal", desc="plan_batch")
    k, n_unknowns = int(max_iterations) + 1, FORMULATIONS[formulation].n_unknowns
    pieces = []
    try:
        for (s, e), has in zip(bounds, solved):
            piece = _blank(e - s, k, n_unknowns)
            if has:
                out, keep = next(results), good[s:e]
                for name, arr in piece.items():
                    arr[keep] = out[name][: e - s][keep]
            pieces.append(piece)
            if on_chunk is not None:
                on_chunk(s, Plan(**piece))
            if bar is not None:
                bar.update(e - s)
    finally:
        if bar is not None:
            bar.close()
        if hasattr(results, "close"):
            results.close()
    if not pieces:
        pieces = [_blank(0, k, n_unknowns)]
    return Plan(**{name: jnp.asarray(np.concatenate([p[name] for p in pieces])) for name in pieces[0]})
