"""`plan_batch` under `jax.grad`, `jax.vjp`, `jax.jacrev` and `jax.jit`: a `jax.custom_vjp`
around the host engine.

The forward pass is the engine itself, on concrete values handed to the host by
`jax.pure_callback` (eager or under `jit` alike). The backward pass is the implicit
function theorem (`_backward.py`): one forward-mode slide per row at the planned velocity,
3 + p tangents, p the scalars of the body parameters that are being differentiated
(`custom_vjp`'s `symbolic_zeros` says which), so a gradient in mu alone costs four
tangents, not the body's thousands of derived numbers.

The primal is in the start frame (the engine plans from the origin, as it does anyway), so
the starts enter through `to_start_frame` and `velocity_to_world`, which JAX differentiates
itself. Only `velocity` and `stop_time` carry derivatives; the other `Plan` fields are
constants. Rows that did not converge get NaN gradients wherever their values reach the
loss; a loss that masks them (`slidejax.converged_only`) gives them zero cotangents, and
their slides are skipped.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree
from jax.interpreters import ad

import slidejax._batch._backward as _backward
from slidejax._batch._parallel import default_threads

from .._frames import to_start_frame, to_world, velocity_to_world
from .._plan._guess import ROUNDS
from .._plan._planner import FORMULATIONS
from .._plan._schema import PLAN_FIELDS, Plan, unsolved_fields

SUPPORTED = "jax.grad, jax.value_and_grad, jax.vjp and jax.jacrev (reverse mode), under jax.jit or not"


def traced(*trees) -> bool:
    """Whether any leaf of `trees` is a JAX tracer (under a transformation)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def _check_reverse_mode(trees):
    if any(isinstance(x, ad.JVPTracer) for x in jax.tree_util.tree_leaves(trees)):
        raise ValueError(
            f"plan_batch is differentiable by {SUPPORTED}; forward mode (jax.jvp, jax.jacfwd, "
            "jax.linearize) is not supported. For d velocity / d parameter per row use "
            "slidejax.velocity_sensitivities(body, goals, params=(...)), or jax.jacrev"
        )


def _as_poses(name, value, n=None):
    arr = jnp.asarray(value, dtype=float)
    if n is not None and arr.shape == (3,):
        arr = jnp.broadcast_to(arr, (n, 3))
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = "(N, 3)" if n is None else f"({n}, 3), like goals"
        raise ValueError(f"{name} must have shape {want}: one pose (X, Y, theta) per row, got {arr.shape}")
    return arr


def _zero(x):
    """A zero cotangent for primal `x` (float0 for integer and boolean arrays)."""
    if jnp.issubdtype(jnp.result_type(x), jnp.inexact):
        return jnp.zeros(jnp.shape(x), jnp.result_type(x))
    return np.zeros(jnp.shape(x), jax.dtypes.float0)


def plan_batch_traced(engine, body, goals, starts, options: dict, gradient_settings) -> Plan:
    """`engine(body, goals, starts, **options)` (the concrete `plan_batch`) with the
    implicit-function-theorem VJP; see the module docstring."""
    _check_reverse_mode((body, goals, starts))
    if options.get("on_chunk") is not None:
        raise ValueError("on_chunk is for concrete batches; under jax transformations leave it None")
    goals = _as_poses("goals", goals)
    n = goals.shape[0]
    starts = jnp.zeros((n, 3)) if starts is None else _as_poses("starts", starts, n)
    goal_local = to_start_frame(goals, starts)
    dyn, static = eqx.partition(body, eqx.is_array)
    paths_leaves, tree = jax.tree_util.tree_flatten_with_path(dyn)
    leaves = [x for _, x in paths_leaves]
    names = _backward.parameter_names(body)
    field = [getattr(path[0], "name", None) for path, _ in paths_leaves]
    batched = jnp.ndim(body.mass) == 1
    history = int(options.get("max_iterations", 40)) + 1
    unknowns = FORMULATIONS[options.get("formulation", "event")].n_unknowns
    blank = unsolved_fields(n, history, unknowns, ROUNDS + history)
    shapes = {k: jax.ShapeDtypeStruct(v.shape, v.dtype) for k, v in blank.items()}
    settings = _backward.GRADIENT_SETTINGS if gradient_settings is None else gradient_settings
    how = (settings, options.get("threads") or default_threads())

    def host_body(host_leaves):
        return eqx.combine(jax.tree.unflatten(tree, [np.asarray(x) for x in host_leaves]), static)

    def host_plan(goal_local, *host_leaves):
        plan = engine(host_body(host_leaves), np.asarray(goal_local), None, **options)
        return {k: np.asarray(getattr(plan, k)).astype(shapes[k].dtype) for k in PLAN_FIELDS}

    def forward(goal_local, leaves):
        return jax.pure_callback(host_plan, shapes, goal_local, *leaves, vmap_method="sequential")

    perturbed_names: list[tuple[str, ...]] = [()]

    @jax.custom_vjp
    def planned(goal_local, leaves):
        return forward(goal_local, leaves)

    def fwd(goal_local, leaves):
        values = [x.value for x in leaves]
        perturbed_names[0] = tuple(
            name for name in names if any(x.perturbed for x, f in zip(leaves, field) if f == name)
        )
        fields = forward(goal_local.value, values)
        return fields, (goal_local.value, values, fields["velocity"], fields["converged"])

    def bwd(res, cotangents):
        goal_l, values, v_local, converged = res
        which = perturbed_names[0]
        v_bar, t_bar = cotangents["velocity"], cotangents["stop_time"]
        v_bar = jnp.zeros((n, 3)) if isinstance(v_bar, SymbolicZero) else v_bar
        t_bar = jnp.zeros(n) if isinstance(t_bar, SymbolicZero) else t_bar
        mine = [i for name in which for i, f in enumerate(field) if f == name]  # as `_parameters` ravels
        out_shapes = (
            jax.ShapeDtypeStruct((n, 3), goal_l.dtype),
            [jax.ShapeDtypeStruct(jnp.shape(values[i]), jnp.result_type(values[i])) for i in mine],
        )

        def host_backward(v_local, converged, v_bar, t_bar, *host_leaves):
            return _host_backward(
                host_body, batched, which, (v_local, converged, v_bar, t_bar), host_leaves, how
            )

        # jax.jacrev vmaps the backward pass over cotangents: one host call for all of them
        args = (v_local, converged, v_bar, t_bar, *values)
        goal_bar, param_bars = jax.pure_callback(host_backward, out_shapes, *args, vmap_method="expand_dims")
        leaf_bars = [_zero(x) for x in values]
        for i, bar in zip(mine, param_bars):
            leaf_bars[i] = bar
        return goal_bar, leaf_bars

    planned.defvjp(fwd, bwd, symbolic_zeros=True)
    fields = planned(goal_local, leaves)
    # the start frame's fields moved onto the starts; only the velocity is differentiated here
    fields["velocity"] = velocity_to_world(fields["velocity"], starts)
    fields["final_pose"] = to_world(fields["final_pose"], jax.lax.stop_gradient(starts))
    return Plan(**fields)


def _host_backward(host_body, batched, names, rows_in, host_leaves, how):
    """(goal cotangents (..., n, 3), parameter cotangents in the shapes of `names`' leaves)
    for the cotangents `v_bar` (..., n, 3) and `t_bar` (..., n) of the start-frame velocities
    and stop times; `...`: the axes that `vmap_method="expand_dims"` adds under `jax.vmap`
    (size 1 on the arrays that are not batched)."""
    settings, threads = how
    v_local, converged, v_bar, t_bar = (np.asarray(x) for x in rows_in)
    lead = np.broadcast_shapes(v_bar.shape[:-2], t_bar.shape[:-1])
    drop = (0,) * len(lead)  # the unbatched arrays' singleton axes
    v_local, converged = v_local[drop], converged[drop]
    body = host_body([np.asarray(x)[drop] for x in host_leaves])
    n = v_local.shape[0]
    v_bar = np.broadcast_to(v_bar, (*lead, n, 3)).reshape(-1, n, 3).astype(float)
    t_bar = np.broadcast_to(t_bar, (*lead, n)).reshape(-1, n).astype(float)
    wanted = np.any(v_bar != 0, axis=(0, 2)) | np.any(t_bar != 0, axis=0)
    rows = np.flatnonzero(wanted & converged)
    one = jax.tree.map(lambda x: x[0], body) if batched else body
    flat, unravel = ravel_pytree(_backward._parameters(one, names))
    x_bar = np.zeros((v_bar.shape[0], n, 3 + flat.size))
    # a row that did not converge has no derivative: NaN wherever its values reach the loss
    x_bar[:, ~converged] = np.where((v_bar != 0).any(axis=2) | (t_bar != 0), np.nan, 0.0)[:, ~converged, None]
    if rows.size:
        part = jax.tree.map(lambda x: x[rows], body) if batched else body
        jac = _backward.slide_jacobians(part, batched, names, v_local[rows], settings, threads=threads)
        dv, dt = _backward.implicit_derivatives(jac)
        x_bar[:, rows] = np.einsum("bni,nix->bnx", v_bar[:, rows], dv) + t_bar[:, rows, None] * dt
    goal_bar = x_bar[..., :3].reshape(*lead, n, 3)
    per_row = x_bar[..., 3:] if batched else x_bar[..., 3:].sum(axis=1, keepdims=True)
    params = jax.vmap(jax.vmap(unravel))(jnp.asarray(per_row))
    tail = 1 if batched else 2  # a leaf's own axes start after (cotangents, rows or 1)
    leaves = [np.asarray(x).reshape((*lead, *x.shape[tail:])) for x in jax.tree_util.tree_leaves(params)]
    return goal_bar, leaves
