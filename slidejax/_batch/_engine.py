"""The batch engine: waves of warm-started rows, planned by lanes or by chunks, side by side,
reassembled in order.

`run_waves` takes validated numpy inputs from `plan_batch` and returns every row's `Plan`
fields. It decides which rows go in which wave (`_warm.py`, `Waves`) and whether lanes or
chunks plan them (`uses_lanes`), orders a wave's rows by their expected cost so that the
rows of a chunk, or the lanes of a cycle, finish together (`_entry_order.py`), pads and
cuts chunks (`_chunk.py`), runs them (`_parallel.py`), retries warm-started rows that
failed, certifies the lanes' landings, reports finished input ranges in order, and counts
lane utilisation.

Widths: `width` (`plan_batch`'s `chunk_size`) is the rows of one compiled call, the goals
of a chunk or the lanes of one thread, and also the rows of each range handed to
`on_chunk`; `CHECK_WIDTH` the rows of a certifying call (and of the differences that give
the anchors' Jacobians).
"""

from __future__ import annotations

import dataclasses
import threading

import jax
import numpy as np

import slidejax._batch._entry_order as _cost
import slidejax._batch._lane_calls as _lane_calls
import slidejax._batch._lane_host as _lane_host
import slidejax._batch._lanes as _lanes
import slidejax._batch._warm as _warm

from .._frames import to_start_frame, to_world, velocity_to_start_frame, velocity_to_world
from .._plan import _certify as _certify_mod
from .._plan._guess import ROUNDS
from .._plan._schema import Plan, unsolved_fields
from .._status import PlanStatus
from ._chunk import BatchSetup, solve_chunk
from ._parallel import in_threads, in_workers

CHECK_WIDTH = 32  # rows per vmapped certifying call: narrow, since a call runs until its slowest row
DIFFERENCE_STEP = 1e-4  # relative step of `_difference_jacobians`


@dataclasses.dataclass(frozen=True)
class Waves:
    """How a batch is planned in waves (`_warm.waves`): `first` rows from the automatic
    guess, each later wave `growth` times larger and warm-started from the nearest solved
    goal, an angle counting as `angle_length` metres per radian (`_warm.nearest`)."""

    first: int
    growth: float
    angle_length: float


def uses_lanes(method, formulation: str, *, workers: int = 1, mesh=None, batched: bool = False) -> bool:
    """Whether a batch is planned by continuous batching (`_lanes.py`) rather than chunks.

    Lanes serve the event formulation on one process, one body and no device mesh, for the
    solvers whose start is one plain evaluation (`_lanes.serves`: Newton's lazy start,
    Broyden from a given Jacobian); the boundary-value formulation, worker processes, device
    meshes, batches of bodies and Broyden with a finite-difference or exact start go
    through chunks. `slidejax batch` asks too: the lanes' executables are kept on disk.
    """
    return formulation == "event" and workers <= 1 and mesh is None and not batched and _lanes.serves(method)


class Run:
    """Results so far, what has been reported, and the step accounting of one batch: `n`
    rows, `history` entries and `unknowns` per iterate (`unsolved_fields`); `on_chunk` and
    the progress `bar` get finished input ranges of `span` rows, in order."""

    def __init__(self, n, history, unknowns, span, on_chunk, bar, stats):
        self.out = unsolved_fields(n, history, unknowns, ROUNDS + history)
        self.final = np.zeros(n, bool)
        self.n, self.span, self.on_chunk, self.bar, self.stats = n, span, on_chunk, bar, stats
        self.reported = 0
        if stats is not None:
            stats.update(useful_steps=0, executed_steps=0, chunks=0, waves=0, retried=0)

    def count(self, piece, rows, warm):
        """Lane utilisation of one chunk: useful steps over steps its lock-step executed.

        Under `vmap` every lane runs every phase (guess rounds, then evaluations) until the
        slowest lane is done; a lane that has finished keeps re-simulating its last point,
        so it is counted at its last evaluation's steps for the phases after it.
        """
        if self.stats is None:
            return
        steps = piece["steps"].astype(np.int64)
        if warm:
            steps = steps[:, ROUNDS:]
        filled = steps.copy()
        for j in range(1, filled.shape[1]):
            filled[:, j] = np.where(filled[:, j] < 0, filled[:, j - 1], filled[:, j])
        phases = int(np.max(np.sum(steps >= 0, axis=1)))
        executed = filled.shape[0] * int(np.sum(np.max(np.maximum(filled[:, :phases], 0), axis=0)))
        self.stats["useful_steps"] += int(np.sum(np.maximum(steps[:rows], 0)))
        self.stats["executed_steps"] += executed
        self.stats["chunks"] += 1

    def store(self, rows, piece, keep):
        for name, arr in self.out.items():
            arr[rows[keep]] = piece[name][: rows.size][keep]

    def report(self):
        """Hand `on_chunk` every finished input range of `span` rows, in input order."""
        while self.reported < self.n:
            e = min(self.reported + self.span, self.n)
            if not np.all(self.final[self.reported : e]):
                return
            if self.on_chunk is not None:
                self.on_chunk(self.reported, Plan(**{k: v[self.reported : e] for k, v in self.out.items()}))
            if self.bar is not None:
                self.bar.update(e - self.reported)
            self.reported = e


def _warm_inputs(run, rows, anchors, goals_local, starts, length):
    """(velocities, Jacobians, expected cost) for `rows` from their nearest `anchors` (the
    converged rows solved so far)."""
    out = run.out
    if anchors.size == 0:
        return None, None
    near = anchors[_warm.nearest(goals_local[rows], goals_local[anchors], length)]
    v_anchor = velocity_to_start_frame(out["velocity"][near], starts[near])
    v, jac = _warm.predict(goals_local[rows], goals_local[near], v_anchor, out["jacobian"][near])
    cost = np.sum(np.maximum(out["steps"][near], 0), axis=1)
    return (v, jac), cost


def _fit_cost(run, anchors, goals_local):
    """`_cost.fit` on `anchors`, the converged rows solved so far (None while too few)."""
    steps = _cost.steps_per_simulation(run.out["steps"][anchors], ROUNDS)
    return _cost.fit(goals_local[anchors], steps)


def _chunks(rows, width, goals, starts, setup: BatchSetup, warm):
    """The tasks of `solve_chunk` for `rows`, `width` rows each (the last padded), and the
    rows each holds."""
    tasks, spans = [], []
    for s in range(0, rows.size, width):
        src = rows[s : s + width]
        pad = np.concatenate([np.arange(src.size), np.zeros(width - src.size, np.int64)])
        full = src[pad]
        body_rows = jax.tree_util.tree_map(lambda x: x[full], setup.body) if setup.batched else None
        w = None if warm is None else (warm[0][s : s + width][pad], warm[1][s : s + width][pad])
        tasks.append((goals[full], starts[full], body_rows, w))
        spans.append(src)
    return tasks, spans


def _anchor_jacobians(setup: BatchSetup, rows, goals_local, starts, threads, run):
    """Jacobians at the answers of converged `rows` (for the rows they will warm-start), by
    differences of their certifying simulations (`_difference_jacobians`): the next wave
    waits for them."""
    rows = rows[run.out["converged"][rows]]
    v = velocity_to_start_frame(run.out["velocity"][rows], starts[rows])
    pose = to_start_frame(run.out["final_pose"][rows], starts[rows])
    run.out["jacobian"][rows] = _difference_jacobians(setup, goals_local[rows], v, pose, threads)
    run.out["ode_solves"][rows] += 3


def _checks(setup: BatchSetup, goals_local, velocity, jac, pose, before, fix: bool, threads):
    """`_certify.step` for every row (start frame), `CHECK_WIDTH` rows a call on `threads`
    threads: a `Check` of rows (numpy)."""
    width = CHECK_WIDTH

    def one(idx):
        pad = np.concatenate([idx, np.full(width - idx.size, idx[0])])
        point = (velocity[pad], jac[pad], pose[pad])
        prior = (before[0][pad], before[1][pad])
        fixing = np.full(width, fix)
        fields = _lane_calls.certify_rows(setup.body, goals_local[pad], *point, prior, fixing, setup.config)
        return {k: x[: idx.size] for k, x in fields.items()}

    n = len(velocity)
    done = list(in_threads(one, [np.arange(s, min(s + width, n)) for s in range(0, n, width)], threads))
    return _certify_mod.Check(**{k: np.concatenate([d[k] for d in done]) for k in _lane_calls.CHECK_FIELDS})


def _difference_jacobians(setup: BatchSetup, goals_local, velocity, pose, threads):
    """d(final pose)/d(velocity) at start-frame `velocity` rows that the certifying simulation
    lands at `pose`, by one-sided differences of that simulation: 3 more per row.

    It holds each landing to a few 1e-9 (`_certify.settings_for`), so a relative step of
    `DIFFERENCE_STEP` gives the Jacobian to about 1e-4: what a warm start and a correction
    need (Broyden refines it), from the executable the batch certifies with, where a
    forward-mode program of its own would take seconds to trace and compile (issue 19)."""
    n = len(velocity)
    if n == 0:
        return np.zeros((0, 3, 3))
    speed = np.hypot(velocity[:, 0], velocity[:, 1]) + float(setup.body.radius) * np.abs(velocity[:, 2])
    floor = 0.1 * np.stack([speed, speed, speed / float(setup.body.radius)], axis=1)
    h = DIFFERENCE_STEP * np.maximum(np.abs(velocity), floor)  # (n, 3), by velocity component
    shifted = (velocity[:, None, :] + h[:, :, None] * np.eye(3)).reshape(-1, 3)
    goals3 = np.repeat(goals_local, 3, axis=0)
    eye = np.broadcast_to(np.eye(3), (3 * n, 3, 3))
    zeros = np.zeros((3 * n, 3))
    check = _checks(setup, goals3, shifted, eye, zeros, (shifted, zeros), False, threads)
    moved = check.pose.reshape(n, 3, 3) - pose[:, None, :]  # [row, velocity component, pose]
    jac = np.swapaxes(moved / h[:, :, None], 1, 2)
    usable = np.all(check.stopped.reshape(n, 3), axis=1) & np.all(np.isfinite(jac), axis=(1, 2))
    return np.where(usable[:, None, None], jac, np.nan)


def _certify(setup: BatchSetup, rows, goals_local, starts, threads, run):
    """Certify the landings of the lanes' converged `rows` (`_certify`): one accurate
    simulation each, then up to `CORRECTIONS` Newton-corrected ones for the rows it does not
    certify, each pass over just those rows (`_checks`). Broyden's secant Jacobian can be far
    off on a spin-heavy slide, so the corrections start from differences of the check."""
    config = setup.config
    out = run.out
    # the solved rows: the lanes' own landing check is provisional (CONVERGED or NOT_LANDED)
    todo = rows[out["converged"][rows] | (out["status"][rows] == PlanStatus.NOT_LANDED)]
    # rows of similar cost share a vmapped call: by the steps of their last loose simulation
    todo = todo[np.argsort(_last_steps(out["steps"][todo]), kind="stable")]
    v = velocity_to_start_frame(out["velocity"][todo], starts[todo])
    jac, pose = out["jacobian"][todo], np.zeros((todo.size, 3))  # lanes plan the event form: 3 x 3
    before, best = (v, pose), None  # the secant's far end; the best checks so far
    for attempt in range(_certify_mod.CORRECTIONS + 1):
        if todo.size == 0:
            break
        if attempt == 1 and not _lanes.two_kinds(config.method):
            jac = _difference_jacobians(setup, goals_local[todo], v, pose, threads)
            out["ode_solves"][todo] += 3
        new = _checks(setup, goals_local[todo], v, jac, pose, before, attempt > 0, threads)
        if best is None:
            best, before = new, (new.velocity, new.pose)
        else:
            best, before = _certify_mod.keep_best(best, new)
        _record_checks(out, todo, best, starts, goals_local)
        again = ~best.certified & best.stopped
        best, before = jax.tree_util.tree_map(lambda x: x[again], (best, before))
        todo, v, pose, jac = todo[again], best.velocity, best.pose, best.jacobian


def _last_steps(steps):
    """The ODE steps of each row's last evaluation (its last entry >= 0; 0 if none)."""
    valid = steps >= 0
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    return np.where(valid.any(axis=1), steps[np.arange(steps.shape[0]), last], 0)


def _record_checks(out, rows, checks, starts, goals_local):
    """Write certifying simulations (a `Check` of rows) into the rows' `Plan` fields (world frame)."""
    out["velocity"][rows] = velocity_to_world(checks.velocity, starts[rows])
    out["final_pose"][rows] = to_world(checks.pose, starts[rows])
    out["residual"][rows] = np.max(checks.bound(goals_local[rows]), axis=-1)
    out["stop_time"][rows] = checks.stop_time
    out["ode_solves"][rows] += 1  # each pass is one more simulation, kept or not
    out["converged"][rows] = checks.certified
    code = np.where(checks.certified, PlanStatus.CONVERGED, PlanStatus.UNCERTIFIED)
    out["status"][rows] = code.astype(np.int32)


def run_waves(setup: BatchSetup, goals, starts, good, run: Run, *, width, threads, workers, mesh, waves):
    """Plan every `good` row into `run`, `width` rows per compiled call, on `threads` threads
    or `workers` processes (or over the device `mesh`); `waves`: a `Waves`, or None (one
    wave from the automatic guess). Lanes or chunks as `uses_lanes` decides."""
    config = setup.config
    valid = np.flatnonzero(good)
    run.final[~good] = True
    if valid.size == 0:
        run.report()
        return run.out
    goals_local = to_start_frame(goals, starts)
    schedule = [valid] if waves is None else _warm.waves(valid, waves.first, waves.growth)
    lanes = uses_lanes(config.method, config.formulation, workers=workers, mesh=mesh, batched=setup.batched)
    if lanes:  # what the lanes will need after their first wave compiles beside them
        _lane_calls.prefetch(setup.body, config, CHECK_WIDTH)
    lock = threading.Lock()

    def done(rows, fields):
        with lock:
            for name, arr in run.out.items():
                arr[rows] = fields[name]

    def execute(rows, warm):
        if lanes:
            parts = [np.arange(i, rows.size, threads) for i in range(min(threads, rows.size))]

            def job(idx):
                w = None if warm is None else (warm[0][idx], warm[1][idx])
                _lane_host.run_lanes(
                    setup.body, config, rows[idx], goals, starts, w, width, done, run.stats, lock
                )

            list(in_threads(job, parts, threads))
        else:
            tasks, spans = _chunks(rows, width, goals, starts, setup, warm)
            if workers > 1 and len(tasks) > 1:
                results = in_workers(setup, tasks, workers)
            else:
                results = in_threads(lambda t: solve_chunk(setup, mesh, t), tasks, threads)
            for src, piece in zip(spans, results):
                run.count(piece, src.size, warm is not None)
                run.store(src, piece, np.ones(src.size, bool))
        if run.stats is not None:
            run.stats["waves"] += 1

    solved = np.zeros(0, np.int64)
    for k, rows in enumerate(schedule):
        warm = order = None
        anchors = solved[run.out["converged"][solved]]
        if k > 0:
            assert waves is not None  # a second wave only in the schedule of `waves`
            warm, cost = _warm_inputs(run, rows, anchors, goals_local, starts, waves.angle_length)
            if warm is not None and not lanes:
                assert cost is not None  # given with the warm inputs
                order = np.argsort(cost, kind="stable")  # similar rows share a chunk
        if lanes:  # similar lanes share a cycle, the longest first
            order = _cost.entry_order(goals_local[rows], _fit_cost(run, anchors, goals_local))
        if order is not None:
            rows = rows[order]
            warm = None if warm is None else (warm[0][order], warm[1][order])
        execute(rows, warm)
        if warm is not None:
            failed = rows[~run.out["converged"][rows]]
            if failed.size:  # once more from the automatic guess, counting both attempts
                spent = run.out["ode_solves"][failed].copy()
                tried = run.out["iterations"][failed].copy()
                execute(failed, None)
                run.out["ode_solves"][failed] += spent
                run.out["iterations"][failed] += tried
                if run.stats is not None:
                    run.stats["retried"] += int(failed.size)
        if lanes:
            _certify(setup, rows, goals_local, starts, threads, run)
        if k < len(schedule) - 1 and not config.method.evaluation_gives_jacobian:
            _anchor_jacobians(setup, rows, goals_local, starts, threads, run)
        solved = np.concatenate([solved, rows])
        run.final[rows] = True
        run.report()
    return run.out
