"""One compiled planner and simulator per body shape, shared by `reproduce`, `plan` and
`simulate`, and kept on disk by the CLI (`_aot`).

A body enters as a `Prepared`: its array leaves plus the identity of its static part. The
compiled functions take the leaves as arguments, so every body of one shape (the bucket's,
see `_reproduce.bucket`) reuses them. For the CLI, `prepared_file` also keeps the prepared
leaves of a body file on disk, keyed by the file's bytes: a warm `slidejax plan` then reads
the body, loads the executable and calls it, with neither diffrax imported nor anything
traced. The planner and the dynamics are imported only when a function must be compiled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._compiled import _aot, _cache
from .._plan._schema import PLAN_FIELDS, Plan, plan_fields
from .._status import SimulationStatus

END_FIELDS = ("final_pose", "final_velocity", "stop_time", "status", "steps")


@dataclasses.dataclass
class Prepared:
    """A body for the shared compiled functions: leaves, identity, and how to rebuild it."""

    leaves: list
    identity: str
    friction: str  # the friction strategy as code, for printing
    build: Callable  # () -> the body itself (needed only to compile)


@dataclasses.dataclass
class EndResult:
    """Where a slide stops (what `simulate_shared` returns): the fields of a `Trajectory`."""

    final_pose: np.ndarray
    final_velocity: np.ndarray
    stop_time: np.ndarray
    status: np.ndarray
    steps: np.ndarray

    @property
    def stopped(self) -> bool:
        """Whether the body came to rest (status STOPPED)."""
        return bool(self.status == SimulationStatus.STOPPED)

    @property
    def message(self):
        return SimulationStatus.describe(self.status)


def prepare(body) -> Prepared:
    leaves, _, identity = _aot.split(body)
    return Prepared(leaves, identity, repr(body.friction), lambda: body)


def prepared_file(path: Path, build: Callable) -> Prepared:
    """The prepared body of body file `path`, from the disk when this file was prepared before.

    `build(path)` makes the (bucketed) body on a miss. The key is the file's bytes and
    slidejax's source (`_aot.key`), so an edited file or package is never served stale. The
    stored body (an npz, no pickles) is read and written through `_cache`, as executables are.
    """
    folder = _aot.folder()
    data = Path(path).read_bytes()
    digest = hashlib.sha256(data + b"\0" + _aot.source_hash().encode()).hexdigest()[:40]
    store = None if folder is None else folder / f"body-{digest}{_cache.SUFFIX}"
    blob = None if store is None else _cache.read_trusted(store)
    if blob is not None:
        try:
            with np.load(io.BytesIO(blob), allow_pickle=False) as z:
                info = json.loads(str(z["info"]))
                leaves = [z[f"leaf{i}"] for i in range(info["n"])]
            return Prepared(leaves, str(info["identity"]), info["friction"], lambda: build(path))
        except (OSError, ValueError, KeyError):
            pass  # from another version of the format: prepare it again, and replace it below
    prepared = prepare(build(path))
    if store is not None:
        info = {"n": len(prepared.leaves), "identity": prepared.identity, "friction": prepared.friction}
        arrays = {f"leaf{i}": x for i, x in enumerate(prepared.leaves)}
        buffer = io.BytesIO()
        np.savez(buffer, info=np.array(json.dumps(info)), **arrays)
        _cache.write_atomic(store, buffer.getvalue())  # unwritable: the next run builds the body again
    return prepared


def plan_shared(prepared: Prepared, goal, start, guess, method, formulation, max_iterations) -> Plan:
    """Plan through the compiled planner of this body shape, method and formulation, for
    given (`guess`, world frame) and automatic (None) guesses alike: a `Plan` of numpy
    arrays, whose `ode_solves` include the automatic guess's simulations."""

    def make():
        import jax
        import jax.numpy as jnp

        from .._dynamics._simulate import SolverSettings
        from .._frames import to_start_frame, velocity_to_world
        from .._plan._planner import initial_guess, plan

        _, rebuild, _ = _aot.split(prepared.build())

        def fn(leaves, goal, start, guess, auto):
            b = rebuild(leaves)
            sg_body = jax.lax.stop_gradient(b)
            v_local, _, rounds = initial_guess(sg_body, to_start_frame(goal, start), SolverSettings())
            first = jnp.where(auto, velocity_to_world(v_local, start), guess)
            p = plan(b, goal, start, method, formulation, first, max_iterations=max_iterations)
            out = plan_fields(p)
            out["ode_solves"] = p.ode_solves + jnp.where(auto, rounds, 0)  # the automatic guess's IVPs
            return out

        return fn

    zeros = np.zeros(3)
    settings = (method, formulation, int(max_iterations), prepared.identity)
    args = (prepared.leaves, zeros, zeros, zeros, np.array(True))
    run = _aot.compiled("plan", make, args, PLAN_FIELDS, settings)
    auto = guess is None
    first = zeros if auto else np.asarray(guess, dtype=float)
    pose = [np.asarray(x, dtype=float) for x in (goal, start)]
    out = run(prepared.leaves, *pose, first, np.array(auto))
    # a Plan of numpy arrays by design (docstring), as `plan_batch` hands `on_chunk`; Plan's
    # fields are annotated as `plan`'s jax arrays
    return Plan(**{k: np.asarray(v) for k, v in out.items()})  # pyright: ignore[reportArgumentType]


def simulate_shared(prepared: Prepared, velocity, start) -> EndResult:
    """Simulate to the stop (no samples) through the compiled simulator of this body shape."""

    def make():
        from .._dynamics._simulate import simulate

        _, rebuild, _ = _aot.split(prepared.build())

        def fn(leaves, v, start):
            traj = simulate(rebuild(leaves), v, start)
            return {k: getattr(traj, k) for k in END_FIELDS}

        return fn

    zeros = np.zeros(3)
    run = _aot.compiled("simulate", make, (prepared.leaves, zeros, zeros), END_FIELDS, prepared.identity)
    out = run(prepared.leaves, *[np.asarray(x, dtype=float) for x in (velocity, start)])
    return EndResult(**{k: np.asarray(v) for k, v in out.items()})
