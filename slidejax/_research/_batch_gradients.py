"""Gradients over batches of plans: masking the rows that did not converge, and the
derivatives of each row's planned velocity in named body parameters.

`plan_batch` is differentiable by reverse mode (`_batch/_differentiable.py`); a row that
did not converge has no derivative and gives NaN wherever its values reach a loss, so a
loss over a batch masks them with `converged_only`. `velocity_sensitivities` returns the
per-row derivatives themselves, from the same implicit-function-theorem Jacobians
(`_batch/_backward.py`), without a reverse pass per output.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import slidejax._batch._backward as _backward

from .._batch._api import _host_body, _poses, plan_batch
from .._batch._parallel import default_threads
from .._frames import rotate, velocity_to_start_frame
from .._plan._schema import Plan


def converged_only(plan: Plan, values=None, fill=0.0):
    """The rows that did not converge replaced by `fill`, so that a loss over a batch has
    finite gradients: their cotangents are zero and their backward slides are skipped.

    **Arguments:** `plan`: a `Plan` from `plan_batch` (leading axis N); `values`: None, or
    an array with leading axis N.

    **Returns:** without `values`, `plan` with `velocity`, `stop_time` and `final_pose`
    masked; else `values` masked. Mask before computing with the values: the gradient of
    `where(converged, f(v), 0)` is NaN where `f`'s derivative at a NaN row is NaN.

    Example:
    >>> p = slidejax.converged_only(slidejax.plan_batch(body.replace(mu=mu), goals))
    >>> loss = jnp.sum(p.velocity**2) / jnp.sum(p.converged)
    """
    if values is None:
        names = ("velocity", "stop_time", "final_pose")
        masked = [converged_only(plan, getattr(plan, name), fill) for name in names]
        return eqx.tree_at(lambda p: [getattr(p, name) for name in names], plan, masked)
    values = jnp.asarray(values)
    mask = jnp.reshape(plan.converged, plan.converged.shape + (1,) * (values.ndim - plan.converged.ndim))
    return jnp.where(mask, values, fill)


class VelocitySensitivities(eqx.Module):
    """Result of `velocity_sensitivities`.

    **Fields:** `plan`, the batch's `Plan`; `velocity`: {parameter: (N, 3, *shape)}, the
    derivative of each row's world-frame planned velocity in the parameter (of that shape);
    `stop_time`: {parameter: (N, *shape)}, the total derivative of the stop time. Rows that
    did not converge are NaN.
    """

    plan: Plan
    velocity: dict
    stop_time: dict


def velocity_sensitivities(body, goals, starts=None, params=("mu",), *, gradient_settings=None, **options):
    """d planned velocity / d parameter for every row of a batch, by the implicit function
    theorem: one forward-mode slide per row after the plans.

    **Arguments:**
    - `body`, `goals`, `starts`, `**options`: as for `plan_batch` (one body for all goals).
    - `params`: names of body parameters, the arguments of `Body.replace` ("mu", "g",
      "region_density", "density_params"); a pytree parameter (`density_params`) gives one
      entry per leaf, raveled in its order, shaped like it when it is a single array.
    - `gradient_settings`: ODE settings of the slides (default `SolverSettings()`).

    **Returns:** a `VelocitySensitivities`.

    Example:
    >>> s = slidejax.velocity_sensitivities(body, goals, params=("mu", "region_density"))
    >>> s.velocity["mu"].shape, s.velocity["region_density"].shape   # (N, 3), (N, 3, cells)
    """
    names = _backward.parameter_names(body)
    params = (params,) if isinstance(params, str) else tuple(params)
    unknown = [p for p in params if p not in names]
    if unknown or not params:
        raise ValueError(f"params must name body parameters among {list(names)}, got {list(params)}")
    goals = _poses("goals", goals)
    n = goals.shape[0]
    starts = np.zeros((n, 3)) if starts is None else _poses("starts", starts, n)
    host, batched = _host_body(body, n)
    if batched:
        raise ValueError("velocity_sensitivities takes one body for all goals; use jax.jacrev of plan_batch")
    plan = plan_batch(host, goals, starts, **options)
    settings = _backward.GRADIENT_SETTINGS if gradient_settings is None else gradient_settings
    v_local = velocity_to_start_frame(np.asarray(plan.velocity), starts)
    ok = np.asarray(plan.converged)
    p = ravel_pytree(_backward._parameters(host, params))[0].size
    dv, dt = np.full((n, 3, p), np.nan), np.full((n, p), np.nan)
    if ok.any():
        threads = options.get("threads") or default_threads()
        jac = _backward.slide_jacobians(host, False, params, v_local[ok], settings, threads=threads)
        dv_ok, dt_ok = _backward.implicit_derivatives(jac)
        dv[ok], dt[ok] = dv_ok[:, :, 3:], dt_ok[:, 3:]
    # into the world frame: the linear velocity turns with the start
    dv = np.concatenate(
        [np.moveaxis(rotate(np.moveaxis(dv[:, :2], 1, 2), starts[:, 2:3]), 2, 1), dv[:, 2:]], 1
    )
    velocity, stop_time, at = {}, {}, 0
    for name in params:
        value = getattr(host, name)
        size = ravel_pytree(value)[0].size
        shape = np.shape(value) if isinstance(value, np.ndarray) else (size,)
        velocity[name] = dv[:, :, at : at + size].reshape(n, 3, *shape)
        stop_time[name] = dt[:, at : at + size].reshape(n, *shape)
        at += size
    return VelocitySensitivities(plan=plan, velocity=velocity, stop_time=stop_time)
