"""One chunk of goals through one compiled, vmapped planner: the unit of work of the chunked
path of a batch.

Every chunk has the same number of rows (the last is padded), so one compilation serves
any number of goals; the engine (`_engine.py`) cuts the goals into chunks and
`_parallel.py` runs them. A chunk is either planned from the automatic guess or
warm-started from given start-frame velocities and Jacobians (`_warm.py`); a scalar flag
picks the branch, so both share one compiled program and a warm chunk runs no guess rounds.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._body._body import Body
from .._plan._config import PlanConfig
from .._plan._planner import _plan_configured
from .._plan._schema import plan_fields


@dataclasses.dataclass(frozen=True, eq=False)
class BatchSetup:
    """What every row of one batch is planned with, and what worker processes receive:
    `body` (numpy leaves; one body per row when `batched`, a leading axis N on every
    array) and the `PlanConfig`."""

    body: Body
    batched: bool
    config: PlanConfig


@eqx.filter_jit
def _plan_chunk(body, goals, starts, warm, config: PlanConfig, batched):
    # no per-row lax.cond: under vmap it would run both branches
    config = dataclasses.replace(config, method=config.method.for_vmap())

    def one(b, goal, start, v, jac):
        return _plan_configured(b, goal, start, None, config, (v, jac, warm[2]))

    body_axis = eqx.if_array(0) if batched else None
    return eqx.filter_vmap(one, in_axes=(body_axis, 0, 0, 0, 0))(body, goals, starts, warm[0], warm[1])


def solve_chunk(setup: BatchSetup, mesh, task) -> dict:
    """One padded chunk through the compiled planner; numpy `Plan` fields.

    `task` = (goals, starts, body rows or None, warm or None): warm = (velocities,
    Jacobians), start frame, one per row.
    """
    goals, starts, body_rows, warm = task
    body = body_rows if setup.batched else setup.body
    n = goals.shape[0]
    if warm is None:
        warm = (np.zeros((n, 3)), np.zeros((n, 3, 3)), False)
    else:
        warm = (warm[0], warm[1], True)
    args: tuple[jax.Array, jax.Array] = (jnp.asarray(goals), jnp.asarray(starts))
    flag = (jnp.asarray(warm[2]),)
    vj = (jnp.asarray(warm[0]), jnp.asarray(warm[1]))
    if mesh is not None:
        rows = NamedSharding(mesh, PartitionSpec("goals"))
        args, vj = jax.device_put((args, vj), rows)
        body = jax.device_put(body, rows if setup.batched else NamedSharding(mesh, PartitionSpec()))
    out = _plan_chunk(body, *args, (*vj, *flag), setup.config, setup.batched)
    return {name: np.asarray(value) for name, value in plan_fields(out).items()}
