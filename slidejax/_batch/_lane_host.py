"""The host side of continuous batching: pools of lanes, their refills and, for solvers with
two costs of evaluation, the moves between a Jacobian pool and a value pool.

`_lanes.py` says what one cycle does to a lane; here the host decides which goal enters
which lane and when. A solver whose evaluations all cost one problem (Broyden) has one pool.
Newton's (and FD Newton's) evaluations come in two costs: the guess rounds and Newton's value
trials need the residual only, every other evaluation the residual and a Jacobian, 1 + n
problems. Under `vmap` a lane cannot skip what its neighbours compute, so such lanes live
in two pools: a Jacobian pool (width `width`), which new goals enter, and a value pool (half
as wide), whose cycle evaluates residuals only. After every cycle each lane that wants the
other kind of evaluation moves (or swaps) to the other pool; one that finds no room waits,
held, in its pool. A lane's arithmetic does not depend on where it waits, so a row lands
where `plan` lands from the same start.
"""

from __future__ import annotations

import jax
import numpy as np

from ._lane_calls import POOL_KEYS, LaneCalls
from ._lanes import DONE, two_kinds


class _Pool:
    """One pool on the host: its packed lanes (numpy), phases, wants and input rows."""

    def __init__(self, calls: LaneCalls, first: dict, width: int):
        self.calls, self.width = calls, width
        self.take(first)
        self.row = np.full(width, -1, np.int64)  # the input row each lane holds (-1: free)
        # the packed lane of an empty slot, to vacate slots with
        self.empty: dict[str, np.ndarray] | None = None

    def take(self, pool: dict):
        self.arrays = {k: np.array(pool[k]) for k in POOL_KEYS}

    def active(self):
        return (self.row >= 0) & (self.arrays["phase"] != DONE)

    def move_to(self, other: _Pool, src, dst):
        """Move the lanes at slots `src` into the free slots `dst` of `other`."""
        for k, a in self.arrays.items():
            other.arrays[k][dst] = a[src]
        other.row[dst] = self.row[src]
        self.row[src] = -1
        empty = self.empty
        assert empty is not None  # set by `run_lanes` with the second pool, the only moves
        for k, a in self.arrays.items():
            a[src] = empty[k]

    def swap(self, other: _Pool, mine, theirs):
        for k, a in self.arrays.items():
            a[mine], other.arrays[k][theirs] = other.arrays[k][theirs], a[mine].copy()
        self.row[mine], other.row[theirs] = other.row[theirs], self.row[mine].copy()

    def cycle(self, new, refill, on_done, stats, lock):
        """One compiled cycle; hands finished lanes' rows to `on_done`."""
        plans, pool, steps = self.calls.cycle(self.arrays, new, refill)
        self.take(pool)
        finished = np.flatnonzero((self.arrays["phase"] == DONE) & (self.row >= 0))
        if finished.size:
            on_done(self.row[finished].copy(), {k: np.asarray(v)[finished] for k, v in plans.items()})
            self.row[finished] = -1
        if stats is not None:
            st = np.asarray(steps)
            with lock:
                stats["useful_steps"] += int(st.sum())
                stats["executed_steps"] += int(self.width * st.max())


def _exchange(jac: _Pool, val: _Pool):
    """Swap lanes that each want the other pool, then move the rest into free slots."""
    out = np.flatnonzero(jac.active() & jac.arrays["want"])
    back = np.flatnonzero(val.active() & ~val.arrays["want"])
    k = min(out.size, back.size)
    if k:
        jac.swap(val, out[:k], back[:k])
    out, back = out[k:], back[k:]
    room = np.flatnonzero(val.row < 0)[: out.size]
    if room.size:
        jac.move_to(val, out[: room.size], room)
    room = np.flatnonzero(jac.row < 0)[: back.size]
    if room.size:
        val.move_to(jac, back[: room.size], room)


def run_lanes(body, config, rows, goals, starts, warm, width, on_done, stats, lock):
    """Plan `rows` (input indices) with the `PlanConfig` `config` through `width` lanes;
    `on_done(rows, fields)` gets each batch of finished rows (numpy Plan fields). `warm` =
    (velocities, Jacobians) per row of `rows`, start frame, or None. `stats` (a dict or None)
    collects useful and executed ODE steps (under `lock`)."""
    n = rows.size
    cursor = [0]

    def inputs(size, take):
        """Refill inputs of a pool of `size` lanes: the next rows into slots `take`."""
        new_rows = np.full(size, -1, np.int64)
        pos = cursor[0] + np.arange(take.size)
        new_rows[take] = rows[pos]
        g, s = np.zeros((size, 3)), np.zeros((size, 3))
        g[take], s[take] = goals[new_rows[take]], starts[new_rows[take]]
        wv, wj, use = np.zeros((size, 3)), np.zeros((size, 3, 3)), np.zeros(size, bool)
        if warm is not None:
            wv[take], wj[take], use[take] = warm[0][pos], warm[1][pos], True
        cursor[0] += take.size
        refill = np.zeros(size, bool)
        refill[take] = True
        new = tuple(jax.device_put(x) for x in (g, s, wv, wj, use, new_rows.astype(np.int32)))
        return new, refill, new_rows

    new, _, new_rows = inputs(width, np.arange(min(width, n)))
    compiled = LaneCalls(body, config, width, new)
    jac = _Pool(compiled, compiled.first, width)
    jac.row[:] = new_rows
    pools = [jac]
    empty_new = no_refill = None  # the value pool's refill inputs (none), where there is one
    if two_kinds(config.method):
        half = max(1, width // 2)
        empty_new, no_refill, _ = inputs(half, np.zeros(0, np.int64))
        value_calls = LaneCalls(body, config, half, empty_new, value_only=True)
        val = _Pool(value_calls, value_calls.first, half)
        jac.empty = val.empty = {k: a[0].copy() for k, a in val.arrays.items()}
        pools.append(val)
    while cursor[0] < n or any(p.active().any() for p in pools):
        if len(pools) > 1:
            _exchange(jac, pools[1])
        free = np.flatnonzero(jac.row < 0)
        new, refill, new_rows = inputs(width, free[: max(0, min(free.size, n - cursor[0]))])
        jac.row[refill] = new_rows[refill]
        jac.cycle(new, refill, on_done, stats, lock)
        if len(pools) > 1:
            _exchange(jac, pools[1])
            if pools[1].active().any():
                pools[1].cycle(empty_new, no_refill, on_done, stats, lock)
