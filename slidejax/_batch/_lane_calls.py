"""The compiled calls of continuous batching over flat arrays, so that `slidejax batch` can
keep them on disk (`_aot`) and a warm run neither traces nor compiles.

A pool of lanes (`_lanes.Lane`) is a pytree of some thirty leaves whose structure is known
only by tracing the planner, and a loaded executable must be told the structure of its
inputs and outputs before it runs. So the pool crosses the boundary of a compiled call
packed into three arrays, float64, int64 and bool, (width, k) each (`_pack`), unpacked
inside by a template that only tracing (compilation) needs. The host reads the phases and
the finished lanes' `Plan` fields, which are fixed names. In the library (no `_aot`
folder) the same functions are compiled once per process and kept in memory.
"""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np

import slidejax._batch._lanes as _lanes

from .._compiled import _aot
from .._plan import _certify
from .._plan._config import PlanConfig
from .._plan._schema import PLAN_FIELDS

_KINDS = (("f", jnp.float64), ("i", jnp.int64), ("b", jnp.bool_))
PACKED = ("f", "i", "b")  # a pool's packed lanes
POOL_KEYS = PACKED + ("phase", "want")  # and what the host reads: phases, next evaluation's kind


def _kind(dtype) -> str:
    kind = np.dtype(dtype).kind
    return "i" if kind in "iu" else kind


def _pack(lanes, width: int) -> dict:
    """The leaves of `lanes`, flattened per lane and concatenated by kind: {"f", "i", "b"}."""
    leaves = jax.tree.leaves(lanes)
    out = {}
    for kind, dtype in _KINDS:
        parts = [jnp.reshape(x, (width, -1)).astype(dtype) for x in leaves if _kind(x.dtype) == kind]
        out[kind] = jnp.concatenate(parts, axis=1) if parts else jnp.zeros((width, 0), dtype)
    return out


def _unpack(packed: dict, template):
    """The pool that `_pack` packed, given a pool of the same structure (shapes and dtypes)."""
    leaves, tree = jax.tree.flatten(template)
    at = {kind: 0 for kind, _ in _KINDS}
    out = []
    for x in leaves:
        kind, size = _kind(x.dtype), int(np.prod(x.shape[1:], dtype=np.int64))
        block = packed[kind][:, at[kind] : at[kind] + size]
        out.append(jnp.reshape(block, x.shape).astype(x.dtype))
        at[kind] += size
    return jax.tree.unflatten(tree, out)


class LaneCalls:
    """The lanes' compiled calls for one body, configuration and width (lanes per pool):
    `first`, the pool made from the refill inputs `new`, and `cycle(pool, new, refill) ->
    (plans, pool, steps)`, one simulation per lane. A pool is the packed dict, with its lanes'
    `phase` under "phase" and whether their next evaluation is value only under "want";
    `plans` a dict of `Plan` fields. `value_only`: the cycle of a value pool
    (`_lanes.two_kinds`)."""

    def __init__(self, body, config: PlanConfig, width: int, new, value_only: bool = False):
        leaves, rebuild, identity = _aot.split(body)
        self.leaves = leaves
        new = tuple(new)
        settings = (config.key(), identity, width, value_only)

        def wants(lanes):
            return jax.vmap(lambda ln: _lanes.wants_value(config.method, ln))(lanes)

        def template(b):
            return jax.eval_shape(lambda: _lanes.make_lanes(b, new, config))

        def make_fn():
            def fn(leaves, new):
                lanes = _lanes.make_lanes(rebuild(leaves), new, config)
                return {**_pack(lanes, width), "phase": lanes.phase, "want": wants(lanes)}

            return fn

        def cycle_fn():
            def fn(leaves, packed, new, refill):
                b = rebuild(leaves)
                lanes = _unpack(packed, template(b))
                out = _lanes.cycle_lanes(b, lanes, new, refill, config, value_only)
                plans, lanes, steps, want = out
                return {
                    **{f"plan_{k}": getattr(plans, k) for k in PLAN_FIELDS},
                    **_pack(lanes, width),
                    "phase": lanes.phase,
                    "want": want,
                    "steps": steps,
                }

            return fn

        make = _aot.compiled("lanes_make", make_fn, (leaves, new), POOL_KEYS, settings[:-1])
        # the first pool is also the example that shapes (and keys) the cycle
        self.first = dict(make(leaves, new))
        packed = {k: self.first[k] for k in PACKED}
        keys = tuple(f"plan_{k}" for k in PLAN_FIELDS) + POOL_KEYS + ("steps",)
        # A cycle that evaluates Jacobians is its method's hot code, which fast compilation
        # slows most: it keeps XLA's defaults.
        jacobians = _lanes.two_kinds(config.method) and not value_only
        self._cycle = _aot.compiled(
            "lanes_cycle",
            cycle_fn,
            (leaves, packed, new, np.zeros(width, bool)),
            keys,
            settings,
            fast_compile=not jacobians,
        )

    def cycle(self, pool: dict, new, refill):
        """(plans after the cycle, the pool, ODE steps (width,))."""
        out = self._cycle(self.leaves, {k: pool[k] for k in PACKED}, tuple(new), refill)
        plans = {k: out[f"plan_{k}"] for k in PLAN_FIELDS}
        return plans, {k: out[k] for k in POOL_KEYS}, out["steps"]


CHECK_FIELDS = tuple(_certify.Check.__dataclass_fields__)


def _certify_executable(body, config: PlanConfig, width: int):
    """(run, leaves) of `_certify.step` vmapped over `width` rows."""
    leaves, rebuild, identity = _aot.split(body)
    tol, settings = config.tol, config.check_settings
    settings = _certify.settings_for(tol) if settings is None else settings
    rows = np.zeros((width, 3))
    example = (leaves, rows, rows, np.zeros((width, 3, 3)), rows, rows, rows, np.zeros(width, bool))

    def make():
        def fn(leaves, g, v, jac, pose, v0, pose0, fix):
            b = rebuild(leaves)

            def one(g, v, jac, pose, v0, pose0, fix):
                return _certify.step(b, g, v, jac, pose, (v0, pose0), fix, tol, settings)

            checks = jax.vmap(one)(g, v, jac, pose, v0, pose0, fix)
            return {k: getattr(checks, k) for k in CHECK_FIELDS}

        return fn

    key = (repr(tol), repr(settings), identity)
    return _aot.compiled("certify", make, example, CHECK_FIELDS, key), leaves


def certify_rows(body, goals_local, velocities, jacobians, poses, before, correct, config) -> dict:
    """One `_certify.step` per row through `_aot`, for (k, ...) start-frame inputs: the
    certifying simulation of `velocities`, first corrected from `poses` where `correct`
    (`before` = the velocities and poses of the checks before, for the secant update)."""
    run, leaves = _certify_executable(body, config, len(goals_local))
    rows = (goals_local, velocities, jacobians, poses, before[0], before[1])
    out = run(leaves, *(np.asarray(x, float) for x in rows), np.asarray(correct, bool))
    return {k: np.asarray(v) for k, v in out.items()}


def prefetch(body, config: PlanConfig, check_width: int):
    """Compile the certifying executable on a thread of its own while the lanes compile
    theirs: independent programs compile side by side on the cores. A failure here is left
    to the real call to raise."""

    def build():
        try:
            _certify_executable(body, config, check_width)
        except Exception:  # noqa: BLE001 - the call that needs it compiles again and raises
            pass

    threading.Thread(target=build, daemon=True).start()
