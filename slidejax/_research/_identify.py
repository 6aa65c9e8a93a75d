"""System identification: fit mu and the density distribution to observed slides.

Each trial is an initial velocity (and start pose) with what was observed of its slide: the
pose where the body came to rest, or poses at given times (`_trajectory_fit.py`). The fit
minimises the mean squared pose error over the observations through the differentiable
simulator, then reports which parameters the data determine (`_identifiability.py`).

Identifiability. The friction force is mu g int rho v/|v| dA and the inertia is int rho dA
(eqs. 1-9), so multiplying every density by one constant changes neither the accelerations
nor the slide: only the *distribution* of the density can be fitted, never its scale. The
fit therefore keeps the first region's density fixed while fitting, and reports densities
rescaled so that the total mass equals the starting body's (weigh the object to fix it).
A density function's parameters must likewise describe its shape only.

Parameters are kept positive by fitting logarithms: theta = (log mu, log(rho_k / rho_0) for
k >= 1, density_params as given, and with "com_height" the COM's height over the radius of
gyration, h / L, which may be 0). The problem has few parameters and many residuals, so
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

import slidejax._research._least_squares as lsq

from .._body._com_height import at_height
from .._dynamics._simulate import SolverSettings
from ._identifiability import Identifiability, identifiability
from ._trajectory_fit import Observations, observations, predict

PARAMS = ("mu", "region_density", "density_params", "com_height")
FRAMES = ("com", "as_given")


class IdentifyResult(eqx.Module):
    """Result of `identify`.

    **Fields:** `body` (the fitted `Body`), `params` (dict name -> fitted value; densities
    rescaled to the given `mass` or the starting body's; NaN where `identifiability` says
    the data do not determine a value), `loss` (mean squared pose error per observation
    before each optax step, then after each accepted Levenberg-Marquardt step),
    `final_loss`, `refine_iterations`, `poses` (K, n, 3) predicted at the observations,
    `final_poses` (K, 3) those at each trial's last observation (the rest pose when only
    that was observed), `status` (K,) `SimulationStatus` codes, and `identifiability`.
    """

    body: Any
    params: dict
    loss: Float[Array, " n"]
    final_loss: Float[Array, ""]
    refine_iterations: int
    final_poses: Float[Array, "k 3"]
    status: Int[Array, " k"]
    poses: Float[Array, "k n 3"]
    identifiability: Identifiability


class _Layout(eqx.Module):
    """How theta (a flat vector) maps to the body's parameters; all static."""

    n_regions: int
    dp_treedef: Any
    dp_shapes: tuple
    height: int = 0  # 1: theta ends with com_height / L (L the radius of gyration)

    @property
    def size(self) -> int:
        return self.n_regions + sum(int(np.prod(s)) for s in self.dp_shapes) + self.height


def _layout(body, fit_height: bool = False) -> _Layout:
    # Densities are fitted only as ratios to region 0, so one region (or none, Body.points) adds nothing.
    n_regions = 1 if body.density_fn is not None else max(1, int(body.region_density.shape[0]))
    leaves, treedef = jax.tree_util.tree_flatten(body.density_params)
    return _Layout(n_regions, treedef, tuple(np.shape(x) for x in leaves), int(fit_height))


def _theta0(body, layout: _Layout) -> np.ndarray:
    rho = np.asarray(body.region_density, dtype=np.float64)
    parts = [np.log([float(body.mu)]), np.log(rho[1 : layout.n_regions] / rho[:1])]
    parts += [
        np.ravel(np.asarray(x, dtype=np.float64)) for x in jax.tree_util.tree_leaves(body.density_params)
    ]
    parts += [[float(body.com_height / body.radius_of_gyration)]] * layout.height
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
    if layout.height:
        kw["com_height"] = theta[-1] * body.radius_of_gyration
    return body.replace(**kw)


class _Problem(eqx.Module):
    body: Any
    velocities: Float[Array, "k 3"]
    starts: Float[Array, "k 3"]
    observed: Observations
    weights: Float[Array, 3]
    as_given: Float[Array, ""]
    layout: _Layout
    settings: SolverSettings

    def residual(self, theta):
        body = _body_of(theta, self.body, self.layout)
        obs = self.observed
        pose, status = predict(
            body, self.velocities, self.starts, obs.times, self.as_given, self.settings, diffrax.ForwardMode()
        )
        r = ((pose - obs.poses) * self.weights * obs.mask[..., None]).reshape(-1)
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
    if "com_height" in names:
        at_height(body, 0.0, always=True)  # the friction strategy must integrate a tilted pressure
    return names


def identify(
    body,
    velocities: Float[Array, "k 3"],
    observations_=None,
    params=("mu",),
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 300,
    starts=None,
    *,
    final_poses=None,
    refine: bool | optx.AbstractLeastSquaresSolver = True,
    refine_steps: int = 30,
    frame: str = "com",
    angle_weight: float = 1.0,
    learning_rate: float = 0.05,
    mass: float | None = None,
    rank_tol: float = 1e-6,
    settings: SolverSettings = SolverSettings(),
) -> IdentifyResult:
    """Fit mu and/or the density distribution of `body` to K observed slides.

    **Arguments:**
    - `body`: the starting `Body` (its mu and densities are the initial estimates); for
      a grid of cells, `Body.grid(...)`.
    - `velocities`: (K, 3) initial velocities (Xd, Yd, w).
    - observations (third argument): (K, 3) rest poses, or K pairs (times (n_k,),
      poses (n_k, 3)) of poses observed along each slide (s since the start; poses after
      the stop are the rest pose). `final_poses=`: the rest poses, by their old name.
    - `params`: names to fit, from `"mu"`, `"region_density"` (a `Body.regions` or
      `Body.grid` body; ratios only, first region held, result scaled to `mass`),
      `"density_params"` (of `Body.polygon(verts, density=fn(x, y, p), density_params=p0)`,
      fitted as given, unconstrained) and `"com_height"` (the COM's height, load transfer;
      from the body's own, 0 included).
    - `optimizer`: any `optax.GradientTransformation` on theta = (log mu, log density
      ratios, density_params); default Adam, cosine-decayed from `learning_rate`.
    - `steps`: optax steps (0 to go straight to the refinement).
    - `starts`: start poses, (3,) shared or (K, 3); default the origin.
    - `refine`: `True`: finish with up to `refine_steps` Levenberg-Marquardt iterations on
      the residual vector (Gauss-Newton near the optimum: quadratic convergence on exact
      data), reusing the compiled evaluation; an optimistix least-squares solver such as
      `optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)`: run `optx.least_squares` with it
      instead (one more compilation); `False`: optax only.
    - `frame`: `"com"`: poses and velocities of the COM frame, as `simulate` uses them;
      `"as_given"`: of the as-given (vertex) frame, the physical choice when the density is
      fitted, because the COM moves with it.
    - `angle_weight`: loss = mean over observed poses of dX^2 + dY^2 + (angle_weight
      dtheta)^2, metres and radians (angle_weight in m/rad).
    - `mass`: the weighed total mass (kg) that fixes the densities' scale (default: the
      starting body's); `rank_tol`: relative singular value below which a direction of
      the log-parameters counts as undetermined.

    **Returns:** an `IdentifyResult`; `result.params["mu"]`, `result.body`,
    `print(result.identifiability.describe())`.

    Example:
    >>> fit = slidejax.identify(body.replace(mu=0.3), velocities, [(ts, poses), ...])
    >>> fit.params["mu"], fit.identifiability.rank
    """
    names = _check_params(params, body)
    v = lsq.as_float_array("velocities", velocities, "(K, 3)", lambda a: a.ndim == 2 and a.shape[1] == 3)
    k = v.shape[0]
    if (observations_ is None) == (final_poses is None):
        raise ValueError("give the observations (rest poses or (times, poses) per trial) once")
    given = "observations" if final_poses is None else "final_poses"
    obs = observations(final_poses if observations_ is None else observations_, k, given)
    if starts is None:
        s = np.zeros_like(v)
    else:
        s = lsq.as_float_array("starts", starts, f"(3,) or ({k}, 3)", lambda a: a.shape in ((3,), (k, 3)))
        s = np.broadcast_to(s, v.shape)
    if k == 0:
        raise ValueError("give at least one trial (velocities has 0 rows)")
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    optimizer = lsq.fit_settings(steps, refine_steps, angle_weight, optimizer, learning_rate)
    if not (isinstance(refine, bool) or isinstance(refine, optx.AbstractLeastSquaresSolver)):
        raise ValueError(f"refine must be True, False or an optimistix least-squares solver, got {refine!r}")
    if mass is not None and not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be finite and > 0 (kg), got {mass!r}")

    layout = _layout(body, "com_height" in names)
    free = np.zeros(layout.size, dtype=bool)
    free[0] = "mu" in names
    free[1 : layout.n_regions] = "region_density" in names
    free[layout.n_regions : layout.size - layout.height] = "density_params" in names
    free[layout.size - layout.height :] = True
    n_obs = obs.count
    if free.sum() > 3 * n_obs:
        raise ValueError(f"{free.sum()} parameters but only {3 * n_obs} residuals; add trials")
    problem = _Problem(
        body,
        jnp.asarray(v),
        jnp.asarray(s),
        obs,
        jnp.array([1.0, 1.0, angle_weight]),
        jnp.asarray(float(frame == "as_given")),
        layout,
        settings,
    )
    evaluate_at = functools.partial(lsq.evaluate, problem=problem)
    theta = _theta0(body, layout)
    (_, theta, out), history = lsq.descend(evaluate_at, theta, free, optimizer, int(steps), n_obs)
    if out is None:
        raise ValueError("every simulation failed at the starting parameters; check the body and data")
    iterations = 0
    if isinstance(refine, optx.AbstractLeastSquaresSolver) and refine_steps > 0:
        new, iterations = lsq.optx_refine(
            jnp.asarray(theta), tuple(np.flatnonzero(free)), problem, refine, int(refine_steps)
        )
        new_out = evaluate_at(np.asarray(new))
        if float(np.sum(np.asarray(new_out[0]) ** 2)) <= float(np.sum(np.asarray(out[0]) ** 2)):
            theta, out = np.asarray(new), new_out
        history.append(float(np.sum(np.asarray(out[0]) ** 2)) / n_obs)
    elif refine is True and refine_steps > 0:
        theta, out, iterations, more = lsq.levenberg_marquardt(
            evaluate_at, theta, out, free, int(refine_steps), n_obs, max_step=0.5
        )
        history += more
    report = identifiability(np.asarray(out[1])[:, free], out[0], _names(layout)[free], rank_tol)
    fit = _Fit(theta, out, np.asarray(history), n_obs, iterations, report, obs)
    return _result(body, layout, names, fit, body.mass if mass is None else mass)


class _Fit(eqx.Module):
    theta: Any
    out: Any
    history: Any
    n_obs: int
    iterations: int
    report: Identifiability
    obs: Observations


def _names(layout: _Layout) -> np.ndarray:
    names = ["log mu"] + [f"log rho[{i}]/rho[0]" for i in range(1, layout.n_regions)]
    names += [f"density_params[{i}]" for i in range(layout.size - layout.n_regions - layout.height)]
    names += ["com_height/L"] * layout.height
    return np.array(names, dtype=object)


def _result(body, layout, names, fit: _Fit, mass) -> IdentifyResult:
    r, _, pose, status = fit.out
    fitted = _body_of(jnp.asarray(fit.theta), body, layout)
    if layout.n_regions > 1:
        # Scale is not identifiable (module docstring): report it at the given total mass.
        fitted = fitted.replace(region_density=fitted.region_density * (mass / fitted.mass))
    # NaN where the data leave a parameter undetermined, rather than the optimiser's pick.
    known = np.ones(layout.size, dtype=bool)
    free_names = list(fit.report.names)
    for i, name in enumerate(_names(layout)):
        if name in free_names:
            known[i] = bool(fit.report.determined[free_names.index(name)])
    rho_known = np.concatenate(
        [[known[1 : layout.n_regions].all() or layout.n_regions == 1], known[1 : layout.n_regions]]
    )
    values = {
        "mu": jnp.where(known[0], fitted.mu, jnp.nan),
        "region_density": jnp.where(jnp.asarray(rho_known), fitted.region_density, jnp.nan),
        "density_params": fitted.density_params,
        "com_height": jnp.where(known[-1] or not layout.height, fitted.com_height, jnp.nan),
    }
    last = jnp.asarray(np.sum(np.asarray(fit.obs.mask), axis=1).astype(int) - 1)
    return IdentifyResult(
        body=fitted,
        params={n: values[n] for n in names},
        loss=jnp.asarray(fit.history),
        final_loss=jnp.asarray(float(np.sum(np.asarray(r) ** 2)) / fit.n_obs),
        refine_iterations=int(fit.iterations),
        final_poses=jnp.take_along_axis(pose, last[:, None, None], axis=1)[:, 0],
        status=status,
        poses=pose,
        identifiability=fit.report,
    )
