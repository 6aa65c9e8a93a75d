"""One chunk of goals through one compiled, vmapped planner: the unit of work of a batch.

Every chunk has the same number of rows (the last is padded), so one compilation serves
any number of goals; `plan_batch` (`_batch.py`) cuts the goals into chunks and `_pool.py`
runs them. A chunk is either planned from the automatic guess or warm-started from given
start-frame velocities and Jacobians (`_warm.py`); a scalar flag picks the branch, so both
share one compiled program and a warm chunk runs no guess rounds.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._plan._planner import Plan, _plan

# Counts traces of the chunk function (a trace happens once per compilation); tests read it
# to check that one chunk size serves every batch length.
TRACES = {"chunk": 0}
FIELDS = tuple(Plan.__dataclass_fields__)


@eqx.filter_jit
def _plan_chunk(
    body, goals, starts, warm, method, formulation, tol, max_iterations, settings, check, batched
):
    TRACES["chunk"] += 1
    method = method.for_vmap()  # no per-row lax.cond: under vmap it would run both branches

    def one(b, goal, start, v, jac):
        config = (method, formulation, tol, max_iterations, settings)
        return _plan(b, goal, start, None, *config, (v, jac, warm[2]), check)

    body_axis = eqx.if_array(0) if batched else None
    return eqx.filter_vmap(one, in_axes=(body_axis, 0, 0, 0, 0))(body, goals, starts, warm[0], warm[1])


def blank(m: int, k: int, n_unknowns: int, m_steps: int) -> dict:
    """Fields of a Plan for m rows that were never solved (status NONFINITE)."""
    from .._status import PlanStatus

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
        jacobian=np.full((m, n_unknowns, n_unknowns), nan),
        steps=np.full((m, m_steps), -1, np.int32),
    )


def solve_chunk(host_body, batched, config, mesh, task) -> dict:
    """One padded chunk through the compiled planner; numpy fields.

    `task` = (goals, starts, body rows or None, warm or None): warm = (velocities,
    Jacobians), start frame, one per row.
    """
    goals, starts, body_rows, warm = task
    body = body_rows if batched else host_body
    n = goals.shape[0]
    if warm is None:
        warm = (np.zeros((n, 3)), np.zeros((n, 3, 3)), False)
    else:
        warm = (warm[0], warm[1], True)
    args = (jnp.asarray(goals), jnp.asarray(starts))
    flag = (jnp.asarray(warm[2]),)
    vj = (jnp.asarray(warm[0]), jnp.asarray(warm[1]))
    if mesh is not None:
        rows = NamedSharding(mesh, PartitionSpec("goals"))
        args, vj = jax.device_put((args, vj), rows)
        body = jax.device_put(body, rows if batched else NamedSharding(mesh, PartitionSpec()))
    out = _plan_chunk(body, *args, (*vj, *flag), *config, batched)
    return {name: np.asarray(getattr(out, name)) for name in FIELDS}
