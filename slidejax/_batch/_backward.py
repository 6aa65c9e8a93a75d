"""The backward pass of a batch of plans: at each planned velocity, the Jacobian of the final
pose and the stop time in the velocity and in the body's parameters, and from it, by the
implicit function theorem, the derivatives of the planned velocity.

A converged plan v*(g, p) solves F(v, g, p) = pose(v, p) - g = 0 (start frame, the event
formulation's residual), so dv*/dg = J^-1 and dv*/dp = -J^-1 dpose/dp, J = dpose/dv at v*;
the stop time T(v*(g, p), p) adds its own partial derivative: dT/dx = dT/dv dv*/dx + dT/dx.
Both need one slide per row with 3 + (number of parameters) forward-mode tangents, not the
root finder's iterations: one compiled, vmapped call of `width` rows, run on the cores in
chunks like the plans (`_parallel.in_threads`).

The parameters are the keyword arguments of `Body.replace` (mu, g, region_density,
density_params, com_height, and any the body gains): the slide is differentiated through
`body.replace(**params)`, so a parameter's derivative includes everything the body derives
from it (mass, centre of mass, inertia, node masses), and a new parameter of `replace` is
covered without a change here.
"""

from __future__ import annotations

import inspect

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._body._body import Body
from .._compiled import _aot
from .._dynamics._simulate import SolverSettings, simulate
from ._parallel import in_threads

# The slides of the backward pass: Tsit5 at 1e-9, simulate's default. The derivative of a
# slide follows its steps, which are chosen on the state, not on its tangents; at 1e-9 they
# agree with central differences of tightly re-solved plans to about 1e-6 relative (the
# benchmark's accuracy table, docs/gradients.md).
GRADIENT_SETTINGS = SolverSettings()
WIDTH = 32  # rows per compiled call: narrow, since a vmapped slide runs until its slowest row


def parameter_names(body: Body) -> tuple[str, ...]:
    """The body parameters that can be differentiated: `Body.replace`'s keyword arguments."""
    return tuple(name for name in inspect.signature(type(body).replace).parameters if name != "self")


def _parameters(body, names) -> tuple:
    """The values of the parameters `names`, in that order (how their columns are raveled)."""
    return tuple(getattr(body, name) for name in names)


def _jacobian_executable(body, batched: bool, names: tuple[str, ...], settings: SolverSettings, width):
    """(run, leaves) of the slide Jacobians (`width`, 4, 3 + p) for `width` velocities."""
    leaves, rebuild, identity = _aot.split(body)
    example = (leaves, np.zeros((width, 3)))

    def make():
        def one(b, v):
            flat, unravel = ravel_pytree(_parameters(b, names))

            def slide(x):
                moved = b.replace(**dict(zip(names, unravel(x[3:])))) if names else b
                traj = simulate(moved, x[:3], settings=settings, adjoint=diffrax.ForwardMode())
                return jnp.concatenate([traj.final_pose, traj.stop_time[None]])

            return jax.jacfwd(slide)(jnp.concatenate([v, flat]))

        def fn(leaves, v):
            b = rebuild(leaves)
            if batched:  # one body per row: its leaves carry the rows' axis
                in_axes = (jax.tree.map(lambda _: 0, b), 0)
                return {"jacobian": jax.vmap(one, in_axes=in_axes)(b, v)}
            return {"jacobian": jax.vmap(lambda v: one(b, v))(v)}

        return fn

    key = (names, repr(settings), identity, batched)
    # forward mode is hot code that fast compilation slows down (`_aot.compiled`)
    run = _aot.compiled("gradient_jacobians", make, example, ("jacobian",), key, fast_compile=False)
    return run, leaves


def slide_jacobians(body, batched, names, velocities, settings=GRADIENT_SETTINGS, *, width=WIDTH, threads=1):
    """d(final pose, stop time)/d(velocity, parameters) of slides from the origin: (n, 4, 3 + p).

    **Arguments:** `body` with numpy leaves (one body per row when `batched`: rows of every
    array); `names`: the parameters (`parameter_names`), their leaves raveled in order into
    the p columns after the velocity's three; `velocities` (n, 3), start frame.
    """
    velocities = np.asarray(velocities, float)
    n = velocities.shape[0]
    width = int(width)  # every call pads to `width` rows: one compilation serves every n

    def one(span):
        rows = np.minimum(np.arange(span[0], span[0] + width), span[1] - 1)  # pad with the last row
        part = jax.tree.map(lambda x: x[rows], body) if batched else body
        run, leaves = _jacobian_executable(part, batched, names, settings, width)
        return np.asarray(run(leaves, velocities[rows])["jacobian"])[: span[1] - span[0]]

    spans = [(s, min(s + width, n)) for s in range(0, n, width)]
    p = ravel_pytree(_parameters(jax.tree.map(lambda x: x[0], body) if batched else body, names))[0].size
    return np.concatenate([np.zeros((0, 4, 3 + p)), *in_threads(one, spans, threads)])


def implicit_derivatives(jacobians):
    """(dv*/dx (n, 3, 3 + p), dT/dx (n, 3 + p)) for x = (goal (start frame), parameters), by
    the implicit function theorem, from `slide_jacobians` at the planned velocities v*.
    Singular J gives non-finite rows."""
    jac = np.asarray(jacobians, float)
    n, p = jac.shape[0], jac.shape[2] - 3
    j_v, dpose_dp = jac[:, :3, :3], jac[:, :3, 3:]
    rhs = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -dpose_dp], axis=2)
    with np.errstate(all="ignore"):
        dv = np.full((n, 3, 3 + p), np.nan)
        ok = np.isfinite(j_v).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.nan_to_num(j_v))) > 0)
        if ok.any():
            dv[ok] = np.linalg.solve(j_v[ok], rhs[ok])
        dt = np.einsum("ni,nix->nx", jac[:, 3, :3], dv)
        dt[:, 3:] += jac[:, 3, 3:]
    return dv, dt
