"""Batched planning: thousands of goals through compiled calls of one fixed width.

`plan_batch` validates the inputs and hands them to the engine (`_engine.py`), which plans
them by continuous batching (`_lanes.py`: `chunk_size` lanes per thread, each refilled with
the next goal as soon as its own is done) or, where lanes do not serve
(`_engine.uses_lanes`), in chunks of `chunk_size` goals through one compiled, vmapped
planner (`_chunk.py`), the last padded with copies of a valid row. Either way one
compilation serves any number of goals. Rows are independent and each carries its own
status. A row whose goal, start or body is NaN/inf is swapped for a copy of a valid row
before solving and reported as NONFINITE: under `vmap` the while-loops of a chunk run in
lock-step until every row is done, so a poisoned row would not spoil its neighbours'
numbers but would hold the whole chunk to `max_steps` and `max_iterations`.

By default the goals are planned in waves (`_warm.py`): a spread-out share from the
automatic guess, then every other goal warm-started from its nearest solved neighbour's
velocity and Jacobian; within a wave the rows are sorted by their expected cost, so that
the rows of a chunk, or the lanes of a cycle, finish together. A warm-started row that does
not converge is planned once more from the automatic guess.

Parallelism (`_parallel.py`): on CPU, Python threads plan side by side in this process
(XLA releases the GIL); `workers` starts processes instead (chunks); on accelerators a
chunk is sharded over a 1-D device mesh (`devices`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh

import slidejax._batch._differentiable as _differentiable

from .._body._body import Body
from .._dynamics._simulate import SolverSettings
from .._plan._config import PlanConfig
from .._plan._planner import FORMULATIONS, _resolve_method
from .._plan._schema import Plan
from .._solver import AbstractShootingSolver
from .._solver._residuals import Tolerance
from ._chunk import BatchSetup
from ._engine import Run, Waves, run_waves
from ._parallel import default_threads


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


def _mesh(devices, workers):
    """A 1-D mesh over `devices` (default: all, on a multi-device accelerator host), or None."""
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
            "process plan its own share of the goals (see the docs, batches page)"
        )
    # jax 0.10: diffrax's while-loops need the Auto axis type under a Mesh.
    return Mesh(np.array(devices), ("goals",), axis_types=(AxisType.Auto,))


# Defaults of plan_batch, each the fastest measured (the docs' design notes): Broyden from the
# closed-form model Jacobian (no finite differences), loose shots with the slide-to-rest step
# control (the certifying check makes the landing exact), small chunks, warm-started waves.
BATCH_METHOD = "broyden_model"
BATCH_SETTINGS = SolverSettings(rtol=2e-8, atol=2e-8, landing_errors=True)
CHUNK = 64
# Waves: 1/16 of the goals from the automatic guess, then all the rest warm-started from them
# (each anchor costs a Jacobian, and cold lanes vary more in steps than warm ones).
FIRST_WAVE = 1 / 16  # share of the goals planned from the automatic guess
GROWTH = 16.0  # each later wave: (GROWTH - 1) x everything solved before it
ANGLE_LENGTH = 0.5  # metres that one radian counts as when looking for the nearest goal


def plan_batch(
    body,
    goals,
    starts=None,
    method: str | AbstractShootingSolver | None = None,
    formulation: str = "event",
    *,
    chunk_size: int = CHUNK,
    devices=None,
    workers: int = 1,
    threads: int | None = None,
    warm_start: bool = True,
    progress: bool = False,
    tol: Tolerance = Tolerance(),
    max_iterations: int = 40,
    settings: SolverSettings | None = None,
    check_settings: SolverSettings | None = None,
    on_chunk: Callable | None = None,
    stats: dict | None = None,
    gradient_settings: SolverSettings | None = None,
) -> Plan:
    """Plan many goals at once; each row as `plan` would plan it from the same start point.

    **Arguments:**
    - `body`: a `Body`, or one body per goal: a `Body` whose arrays carry a leading axis N
      (`stack_bodies([...])`, or `jax.vmap(lambda mu: body.replace(mu=mu))(mus)`).
    - `goals`: (N, 3) poses (X, Y, theta); `starts`: None (the origin), one pose, or (N, 3).
    - `method`: as for `plan`; default "broyden_model" (Broyden from the closed-form model
      Jacobian or a neighbour's, no finite differences). "newton" is exact-Jacobian Newton.
    - `formulation`, `tol`, `max_iterations`: as for `plan`.
    - `settings`: ODE settings; default `SolverSettings(rtol=2e-8, atol=2e-8, landing_errors=True)`.
    - `check_settings`: ODE settings of the certifying re-simulation (as for `plan`).
    - `chunk_size`: rows per compiled call: under continuous batching (the event
      formulation on one process, one body, no device mesh: the default) the lanes each
      thread keeps in flight, otherwise the goals of each chunk (the last one padded). One
      compilation serves every N. Also the rows of each exact-Jacobian call and of each
      range handed to `on_chunk`. Rounded up to a multiple of the number of devices.
    - `devices`: jax devices to shard each chunk over (default: all, on a multi-GPU host).
    - `threads`: threads of this process planning side by side, each with its own lanes or
      chunks (default: the CPU cores, on CPU; 1 on accelerators).
    - `workers`: processes planning chunks side by side on CPU, this one included (the
      body must pickle); each costs a start-up and a compilation. Replaces `threads`.
    - `warm_start`: plan in waves, warm-starting each goal from its nearest solved
      neighbour (one body for all goals only; the answers then depend, within the
      tolerance, on which other goals are in the batch). False: every row from the guess.
    - `progress`: show a tqdm bar with goals/s.
    - `on_chunk(start_index, plan_chunk)`: called in input order with a `Plan` of numpy
      arrays for rows start_index, start_index + 1, ... (`chunk_size` of them, fewer at the
      end), as soon as all of them are final (with warm starts, rows finish wave by wave).
    - `stats`: a dict to fill with `useful_steps` and `executed_steps` (lane utilisation),
      `chunks`, `waves` and `retried` rows.
    - `gradient_settings`: ODE settings of the backward pass's slides (default
      `SolverSettings()`, Tsit5 at 1e-9); see below.

    **Gradients:** `jax.grad`, `jax.vjp` and `jax.jacrev` (under `jax.jit` or not) go
    through `velocity` and `stop_time` to the goals, the starts and the body's parameters
    (the arguments of `Body.replace`: mu, g, region_density, density_params, com_height), by the
    implicit function theorem: the plans are planned as above, then one forward-mode slide
    per row at its planned velocity (`_differentiable.py`). Rows that did not converge get
    NaN gradients; mask them with `slidejax.converged_only`. Forward mode (`jax.jvp`,
    `jax.jacfwd`) raises; `slidejax.velocity_sensitivities` gives d velocity / d parameter.

    **Returns:** a `Plan` whose fields carry a leading axis N, in input order. Rows whose
    goal, start or body is not finite have status NONFINITE and velocity NaN.

    Example:
    >>> p = slidejax.plan_batch(body, goals)          # goals: (N, 3)
    >>> p.velocity[p.converged], p.message
    """
    if _differentiable.traced(body, goals, starts):  # under jax.grad / vjp / jit
        options = {
            k: v for k, v in locals().items() if k not in ("body", "goals", "starts", "gradient_settings")
        }
        return _differentiable.plan_batch_traced(plan_batch, body, goals, starts, options, gradient_settings)
    goals = _poses("goals", goals)
    n = goals.shape[0]
    starts = np.zeros((n, 3)) if starts is None else _poses("starts", starts, n)
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be 'event' or 'tpbv', got {formulation!r}")
    solver = _resolve_method(BATCH_METHOD if method is None else method)
    for name, value, low in (("max_iterations", max_iterations, 0), ("chunk_size", chunk_size, 1)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    for name, value in (("workers", workers), ("threads", 1 if threads is None else threads)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if on_chunk is not None and not callable(on_chunk):
        raise ValueError("on_chunk must be a function on_chunk(start_index, plan_chunk) or None")
    host_body, batched = _host_body(body, n)
    mesh = _mesh(devices, workers)
    shards = 1 if mesh is None else mesh.size
    width = -(-int(chunk_size) // shards) * shards  # rows per compiled call
    settings = BATCH_SETTINGS if settings is None else settings
    config = PlanConfig(solver, formulation, tol, int(max_iterations), settings, check_settings)
    threads = (default_threads() if mesh is None else 1) if threads is None else int(threads)

    good = _finite_rows(goals, n) & _finite_rows(starts, n)
    if batched:
        good &= _finite_rows(host_body, n)
    # Waves need one body (a neighbour's answer is for the same physics), the event form
    # (its Jacobian is the pose's) and enough goals; the first wave does not depend on the
    # number of threads, so neither do the answers.
    first = max(int(np.ceil(FIRST_WAVE * n)), 2 * width)
    waves = None
    n_good = int(np.sum(good))
    if warm_start and not batched and formulation == "event" and n_good > 2 * first and n_good >= 8 * width:
        waves = Waves(first, GROWTH, ANGLE_LENGTH)

    bar = None
    if progress:
        try:
            from tqdm import tqdm
        except ImportError:
            raise ValueError("progress=True needs tqdm: pip install tqdm") from None
        bar = tqdm(total=n, unit="goal", desc="plan_batch")
    history, unknowns = int(max_iterations) + 1, FORMULATIONS[formulation].n_unknowns
    run = Run(n, history, unknowns, width, on_chunk, bar, stats)
    setup = BatchSetup(host_body, batched, config)
    how = dict(width=width, threads=threads, workers=int(workers), mesh=mesh, waves=waves)
    try:
        out = run_waves(setup, goals, starts, good, run, **how)
    finally:
        if bar is not None:
            bar.close()
    return Plan(**{name: jax.device_put(arr) for name, arr in out.items()})
