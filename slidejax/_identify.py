"""System identification: fit mu and the density distribution to observed slides.

Each trial is an initial velocity (and start pose) with the pose where the body came to rest.
The fit minimises the mean squared final-pose error through the differentiable simulator.

Identifiability. The friction force is mu g int rho v/|v| dA and the inertia is int rho dA
(eqs. 1-9), so multiplying every density by one constant changes neither the accelerations
nor the slide: only the *distribution* of the density can be fitted, never its scale. The
fit therefore keeps the first region's density fixed while fitting, and reports densities
rescaled so that the total mass equals the starting body's (weigh the object to fix it).
A density function's parameters must likewise describe its shape only.

Parameters are kept positive by fitting logarithms: theta = (log mu, log(rho_k / rho_0) for
k >= 1, density_params as given). The problem has few parameters and many residuals, so
one forward-mode Jacobian (`jax.jacfwd` with `diffrax.ForwardMode`, cost ~ one solve per
parameter) gives the loss gradient J^T r for the optax steps and the Gauss-Newton matrix
J^T J for the Levenberg-Marquardt refinement. Both phases reuse one compiled evaluation.
"""

from __future__ import annotations

import functools
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jaxtyping import Array, Float, Int

from ._dynamics import SolverSettings, simulate
from ._least_squares import (
    as_float_array,
    check_optimizer,
    default_optimizer,
    descend,
    evaluate,
    levenberg_marquardt,
    optx_refine,
)
from ._residuals import rotation

PARAMS = ("mu", "region_density", "density_params")
FRAMES = ("com", "as_given")


class IdentifyResult(eqx.Module):
    """Result of `identify`.

    **Fields:** `body` (the fitted `Body`), `params` (dict name -> fitted value; densities
    rescaled to the starting body's total mass), `loss` (mean squared final-pose error before
    each optax step, then after each accepted Levenberg-Marquardt step), `final_loss`,
    `refine_iterations`, `final_poses` (K, 3) predicted at the fit and `status` (K,)
    `SimulationStatus` codes of those simulations.
    """

    body: Any
    params: dict
    loss: Float[Array, " n"]
    final_loss: Float[Array, ""]
    refine_iterations: int
    final_poses: Float[Array, "k 3"]
    status: Int[Array, " k"]


class _Layout(eqx.Module):
    """How theta (a flat vector) maps to the body's parameters; all static."""

    n_regions: int
    dp_treedef: Any
    dp_shapes: tuple

    @property
    def size(self) -> int:
        return self.n_regions + sum(int(np.prod(s)) for s in self.dp_shapes)


def _layout(body) -> _Layout:
    # Densities are fitted only as ratios to region 0, so one region (or none, Body.points) adds nothing.
    n_regions = 1 if body.density_fn is not None else max(1, int(body.region_density.shape[0]))
    leaves, treedef = jax.tree_util.tree_flatten(body.density_params)
    return _Layout(n_regions, treedef, tuple(np.shape(x) for x in leaves))


def _theta0(body, layout: _Layout) -> np.ndarray:
    rho = np.asarray(body.region_density, dtype=np.float64)
    parts = [np.log([float(body.mu)]), np.log(rho[1 : layout.n_regions] / rho[:1])]
    parts += [
        np.ravel(np.asarray(x, dtype=np.float64)) for x in jax.tree_util.tree_leaves(body.density_params)
    ]
    return np.concatenate(parts)


def _body_of(theta, body, layout: _Layout):
    r = layout.n_regions
    kw = {"mu": jnp.exp(theta[0])}
    if r > 1:
        kw["region_density"] = body.region_density[0] * jnp.concatenate([jnp.ones(1), jnp.exp(theta[1:r])])
    if layout.dp_shapes:
        leaves, i = [], r
        for s in layout.dp_shapes:
            n = int(np.prod(s))
            leaves.append(theta[i : i + n].reshape(s))
            i += n
        kw["density_params"] = jax.tree_util.tree_unflatten(layout.dp_treedef, leaves)
    return body.replace(**kw)


def com_frame(offset, start, velocity):
    """Start pose and velocity of a reference point -> the COM's (what `simulate` takes).

    `offset` is the COM minus the reference point, in the body's orientation-free frame
    (the as-given frame axes): zero for the COM frame, `body.com` for the as-given origin.
    """
    c = rotation(start[2]) @ offset
    spin = velocity[2] * jnp.stack([-c[1], c[0]])  # w z x c
    return start.at[:2].add(c), velocity.at[:2].add(spin)


def reference_pose(offset, pose):
    """COM pose -> pose of the reference point: point = COM - R(theta) offset."""
    return pose.at[:2].add(-(rotation(pose[2]) @ offset))


def predict(body, velocities, starts, as_given, settings: SolverSettings, adjoint):
    """Final poses (K, 3) and statuses of K slides; `as_given` 1.0: as-given frame, 0.0: COM.

    The frame is a traced number, not a static switch, so both frames share one compilation.
    """
    offset = as_given * body.com

    def one(v, s):
        s, v = com_frame(offset, s, v)
        traj = simulate(body, v, s, settings=settings, adjoint=adjoint)
        return reference_pose(offset, traj.final_pose), traj.status

    return jax.vmap(one)(velocities, starts)


class _Problem(eqx.Module):
    body: Any
    velocities: Float[Array, "k 3"]
    starts: Float[Array, "k 3"]
    observed: Float[Array, "k 3"]
    weights: Float[Array, 3]
    as_given: Float[Array, ""]
    layout: _Layout
    settings: SolverSettings

    def residual(self, theta):
        body = _body_of(theta, self.body, self.layout)
        pose, status = predict(
            body, self.velocities, self.starts, self.as_given, self.settings, diffrax.ForwardMode()
        )
        r = ((pose - self.observed) * self.weights).reshape(-1)
        return r, (r, pose, status)


def _check_params(params, body) -> tuple[str, ...]:
    names = (params,) if isinstance(params, str) else tuple(params)
    unknown = [p for p in names if p not in PARAMS]
    if unknown or not names:
        raise ValueError(f"params must be a non-empty subset of {PARAMS}, got {params!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"params lists a name twice: {params!r}")
    if "region_density" in names and (body.density_fn is not None or body.region_density.shape[0] < 2):
        raise ValueError(
            "'region_density' needs a Body.regions body with >= 2 regions: slides cannot tell the "
            "overall density scale, only the ratios between regions"
        )
    if "density_params" in names and (body.density_fn is None or body.density_params is None):
        raise ValueError("'density_params' needs Body.polygon(verts, density=fn(x, y, p), density_params=p0)")
    return names


def identify(
    body,
    velocities: Float[Array, "k 3"],
    final_poses: Float[Array, "k 3"],
    params=("mu",),
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 300,
    starts=None,
    *,
    refine: bool | optx.AbstractLeastSquaresSolver = True,
    refine_steps: int = 30,
    frame: str = "com",
    angle_weight: float = 1.0,
    learning_rate: float = 0.05,
    settings: SolverSettings = SolverSettings(),
) -> IdentifyResult:
    """Fit mu and/or the density distribution of `body` to K observed slides.

    **Arguments:**
    - `body`: the starting `Body` (its mu and densities are the initial estimates).
    - `velocities`: (K, 3) initial velocities (Xd, Yd, w); `final_poses`: (K, 3) rest poses.
    - `params`: names to fit, from `"mu"`, `"region_density"` (a `Body.regions` body; ratios
      only, first region held, result scaled to the starting total mass) and
      `"density_params"` (of `Body.polygon(verts, density=fn(x, y, p), density_params=p0)`,
      fitted as given, unconstrained).
    - `optimizer`: any `optax.GradientTransformation` on theta = (log mu, log density
      ratios, density_params); default Adam, cosine-decayed from `learning_rate`.
    - `steps`: optax steps (0 to go straight to the refinement).
    - `starts`: start poses, (3,) shared or (K, 3); default the origin.
    - `refine`: `True`: finish with up to `refine_steps` Levenberg-Marquardt iterations on
      the residual vector (Gauss-Newton near the optimum: quadratic convergence on exact
      data), reusing the compiled evaluation; an optimistix least-squares solver such as
      `optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)` or `optx.GaussNewton(...)`: run
      `optx.least_squares` with it instead (one more compilation); `False`: optax only.
    - `frame`: `"com"`: poses and velocities of the COM frame, as `simulate` uses them;
      `"as_given"`: of the as-given (vertex) frame, the physical choice when the density is
      fitted, because the COM moves with it.
    - `angle_weight`: loss = mean_k [dX^2 + dY^2 + (angle_weight dtheta)^2], metres and
      radians (angle_weight in m/rad).

    **Returns:** an `IdentifyResult`; `result.params["mu"]`, `result.body`.

    Example:
    >>> fit = slidejax.identify(body.replace(mu=0.3), velocities, final_poses)
    >>> fit.params["mu"]
    """
    names = _check_params(params, body)
    v = as_float_array("velocities", velocities, "(K, 3)", lambda a: a.ndim == 2 and a.shape[1] == 3)
    k = v.shape[0]
    obs = as_float_array(
        "final_poses", final_poses, f"({k}, 3) like velocities", lambda a: a.shape == v.shape
    )
    if starts is None:
        s = np.zeros_like(v)
    else:
        s = as_float_array("starts", starts, f"(3,) or ({k}, 3)", lambda a: a.shape in ((3,), (k, 3)))
        s = np.broadcast_to(s, v.shape)
    if k == 0:
        raise ValueError("give at least one trial (velocities has 0 rows)")
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    if int(steps) < 0 or int(refine_steps) < 0:
        raise ValueError(f"steps and refine_steps must be >= 0, got {steps} and {refine_steps}")
    if not np.isfinite(angle_weight) or angle_weight < 0:
        raise ValueError(f"angle_weight must be finite and >= 0 (m/rad), got {angle_weight}")
    if not (isinstance(refine, bool) or isinstance(refine, optx.AbstractLeastSquaresSolver)):
        raise ValueError(f"refine must be True, False or an optimistix least-squares solver, got {refine!r}")
    optimizer = default_optimizer(int(steps), float(learning_rate)) if optimizer is None else optimizer
    check_optimizer(optimizer)

    layout = _layout(body)
    free = np.zeros(layout.size, dtype=bool)
    free[0] = "mu" in names
    free[1 : layout.n_regions] = "region_density" in names
    free[layout.n_regions :] = "density_params" in names
    if free.sum() > 3 * k:
        raise ValueError(f"{free.sum()} parameters but only {3 * k} residuals; add trials")
    problem = _Problem(
        body,
        jnp.asarray(v),
        jnp.asarray(s),
        jnp.asarray(obs),
        jnp.array([1.0, 1.0, angle_weight]),
        jnp.asarray(float(frame == "as_given")),
        layout,
        settings,
    )
    evaluate_at = functools.partial(evaluate, problem=problem)
    theta = _theta0(body, layout)
    (_, theta, out), history = descend(evaluate_at, theta, free, optimizer, int(steps), k)
    if out is None:
        raise ValueError("every simulation failed at the starting parameters; check the body and data")
    iterations = 0
    if isinstance(refine, optx.AbstractLeastSquaresSolver) and refine_steps > 0:
        new, iterations = optx_refine(
            jnp.asarray(theta), tuple(np.flatnonzero(free)), problem, refine, int(refine_steps)
        )
        new_out = evaluate_at(np.asarray(new))
        if float(np.sum(np.asarray(new_out[0]) ** 2)) <= float(np.sum(np.asarray(out[0]) ** 2)):
            theta, out = np.asarray(new), new_out
        history.append(float(np.sum(np.asarray(out[0]) ** 2)) / k)
    elif refine is True and refine_steps > 0:
        theta, out, iterations, more = levenberg_marquardt(
            evaluate_at, theta, out, free, int(refine_steps), k
        )
        history += more

    return _result(body, theta, layout, names, out, np.asarray(history), k, iterations)


def _result(body, theta, layout, names, out, history, k, iterations) -> IdentifyResult:
    r, _, pose, status = out
    fitted = _body_of(jnp.asarray(theta), body, layout)
    if layout.n_regions > 1:
        # Scale is not identifiable (module docstring): report it at the starting total mass.
        fitted = fitted.replace(region_density=fitted.region_density * (body.mass / fitted.mass))
    values = {
        "mu": fitted.mu,
        "region_density": fitted.region_density,
        "density_params": fitted.density_params,
    }
    return IdentifyResult(
        body=fitted,
        params={n: values[n] for n in names},
        loss=jnp.asarray(history),
        final_loss=jnp.asarray(float(np.sum(np.asarray(r) ** 2)) / k),
        refine_iterations=int(iterations),
        final_poses=pose,
        status=status,
    )
