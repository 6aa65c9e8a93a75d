"""Limit-surface friction: the wrench set of a sliding body as one convex surface, motion normal to it.

Coordinates (dimensionless, so that one surface serves every mu, g and mass):
- twist  t = (v_x, v_y, L w): body-frame COM velocity and spin times L = sqrt(I / m);
- wrench u = -(F_x, F_y, T / L) / (mu g m): the friction force and torque about the COM,
  sign flipped so that u . t >= 0 is the dissipated power over mu g m.
In these coordinates the power pairing is the plain dot product, and the maximum-dissipation
principle says u lies on the limit surface {H(u) = 1} with the twist along the outward normal
grad H(u) (Goyal, Ruina & Papadopoulos 1991). Only the twist's direction matters, so the
model has no velocity scale and is exactly homogeneous of degree 0 down to the stop.

- `"ellipsoid"` (Lee & Cutkosky 1991; Howe & Cutkosky 1996): H(u) = u^T A u, A SPD, so
  u = P t / sqrt(t^T P t), P = A^-1, in closed form.
- `"quartic"` (Zhou, Paolini, Bagnell & Mason 2016): H(u) = sum_k (u^T B_k u)^2, B_k PSD.
  Each term is the square of a non-negative convex quadratic, hence convex: the family is
  convex by construction (a sum-of-squares form), with no semidefinite program to solve.
  The surface point with normal t is u = y / H(y)^(1/4), where grad H(y) = t/|t|
  (H is homogeneous of degree 4, so grad H is of degree 3 and y -> grad H(y) is a bijection
  when H is strictly convex); y is found by damped Newton on the convex H(y) - t.y, and one
  last Newton step carries the derivatives (the implicit function theorem at the root).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .._linalg import inv as small_inv
from ._base import AbstractFriction
from ._common import safe_rsqrt

KINDS = ("ellipsoid", "quartic")
_TRIL = np.tril_indices(3)


def _sym(c: Float[Array, "... 6"]) -> Float[Array, "... 3 3"]:
    """Symmetric 3x3 from its upper-triangle entries (a11, a12, a13, a22, a23, a33)."""
    iu = np.triu_indices(3)
    m = jnp.zeros(c.shape[:-1] + (3, 3)).at[..., iu[0], iu[1]].set(c)
    return m + jnp.swapaxes(m, -1, -2) - m * jnp.eye(3)


def _unsym(m) -> tuple[float, ...]:
    iu = np.triu_indices(3)
    return tuple(float(x) for x in np.asarray(m)[..., iu[0], iu[1]].reshape(-1))


def _unit(t):
    """(t / |t|, |t| > 0); a zero twist gets a placeholder direction, masked by the caller."""
    s = jnp.sum(t**2)
    moving = s > 0
    return jnp.where(moving, t * safe_rsqrt(s), jnp.array([1.0, 0.0, 0.0])), moving


def ellipsoid_wrench(p: Float[Array, "3 3"], t: Float[Array, 3]) -> Float[Array, 3]:
    """Wrench u on {u^T P^-1 u = 1} with normal along t: P t / sqrt(t^T P t); 0 at t = 0."""
    pt = p @ t
    return pt * safe_rsqrt(jnp.dot(t, pt))


def _quartic_terms(b, y):
    by = jnp.einsum("kij,j->ki", b, y)  # B_k y
    q = by @ y  # y^T B_k y
    return by, q


def quartic_value(b: Float[Array, "k 3 3"], y: Float[Array, 3]) -> Float[Array, ""]:
    """H(y) = sum_k (y^T B_k y)^2."""
    return jnp.sum(_quartic_terms(b, y)[1] ** 2)


def _newton_step(b, y, t):
    """Newton step on H(y) - t.y and the Newton decrement^2 (grad^T Hess^-1 grad)."""
    by, q = _quartic_terms(b, y)
    grad = 4.0 * jnp.einsum("k,ki->i", q, by) - t
    hess = 4.0 * (jnp.einsum("k,kij->ij", q, b) + 2.0 * jnp.einsum("ki,kj->ij", by, by))
    step = -_solve3(hess, grad)
    return step, -jnp.dot(step, grad)


def _solve3(a, b):
    """a^-1 b for a symmetric positive-definite 3x3, by the adjugate: a few multiplies,
    where a pivoted LU inside the ODE's vmapped while loops costs far more on CPU."""
    c0 = jnp.cross(a[1], a[2])
    c1 = jnp.cross(a[2], a[0])
    c2 = jnp.cross(a[0], a[1])
    det = jnp.dot(a[0], c0)
    return (c0 * b[0] + c1 * b[1] + c2 * b[2]) / det


def quartic_wrench(b: Float[Array, "k 3 3"], t: Float[Array, 3], steps: int = 8) -> Float[Array, 3]:
    """Wrench u on {H(u) = 1} with normal along t (module docstring); 0 at t = 0."""
    that, moving = _unit(t)
    bs = jax.lax.stop_gradient(b)
    ts = jax.lax.stop_gradient(that)
    # Start on the ray of the quadratic surface sum_k B_k, at the best scale along it:
    # min_s s^4 H(d) - s t.d  ->  s = (t.d / (4 H(d)))^(1/3).
    d = _solve3(jnp.sum(bs, axis=0), ts)
    y0 = d * jnp.cbrt(jnp.dot(ts, d) / (4.0 * quartic_value(bs, d)))

    def body(_, y):
        # Damped Newton, step / (1 + decrement): a quartic is not self-concordant, but the
        # damping keeps early steps from overshooting; near the root it is plain Newton.
        step, dec2 = _newton_step(bs, y, ts)
        return y + step / (1.0 + jnp.sqrt(jnp.maximum(dec2, 0.0)))

    y = jax.lax.fori_loop(0, steps, body, y0)
    y = y + _newton_step(b, y, that)[0]  # derivatives of the root, not of the iterations
    u = y * jax.lax.rsqrt(jnp.sqrt(quartic_value(b, y)))
    return jnp.where(moving, u, 0.0)


class LimitSurface(AbstractFriction):
    """Friction from a fitted limit surface (module docstring): ellipsoid or convex quartic.

    Build one with `LimitSurface.fit(body, kind)` and attach it with `body.with_friction(ls)`;
    the body still provides mu, g, mass and inertia (L = sqrt(I / m)).

    **Fields:** `kind` (`"ellipsoid"` or `"quartic"`), `coefficients` (tuple of floats:
    the upper triangle (a11, a12, a13, a22, a23, a33) of A for the ellipsoid, of each B_k in
    turn for the quartic), `newton_steps` (quartic only), `fit_error` (RMS and max |u - u_exact|
    over the fit's samples, dimensionless; NaN when built by hand).
    """

    kind: str = "ellipsoid"
    coefficients: tuple = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
    newton_steps: int = 8
    fit_error: tuple = (float("nan"), float("nan"))

    def __check_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"LimitSurface kind must be one of {KINDS}, got {self.kind!r}")
        n = len(self.coefficients)
        if n == 0 or n % 6 or (self.kind == "ellipsoid" and n != 6):
            raise ValueError(
                f"LimitSurface coefficients: 6 per symmetric 3x3 matrix (one for an ellipsoid), got {n}"
            )
        if not all(isinstance(c, float) and np.isfinite(c) for c in self.coefficients):
            raise ValueError("LimitSurface coefficients must be a tuple of finite Python floats (hashable)")
        mats = np.asarray(_sym(jnp.asarray(self.coefficients).reshape(-1, 6)))
        lam = np.linalg.eigvalsh(mats)
        if lam.min() < -1e-12 * max(lam.max(), 1e-300) or np.linalg.eigvalsh(mats.sum(0)).min() <= 0:
            raise ValueError(
                "LimitSurface matrices must be positive semi-definite with a positive-definite sum "
                f"(eigenvalues {lam.round(6).tolist()}); fit one with LimitSurface.fit(body, kind)"
            )

    @property
    def matrices(self) -> Float[Array, "k 3 3"]:
        return _sym(jnp.asarray(self.coefficients).reshape(-1, 6))

    def wrench(self, t: Float[Array, 3]) -> Float[Array, 3]:
        """Dimensionless wrench u(t) of the module docstring for a twist t = (v_x, v_y, L w)."""
        m = self.matrices
        if self.kind == "ellipsoid":
            return ellipsoid_wrench(small_inv(m[0]), t)
        return quartic_wrench(m, t, int(self.newton_steps))

    def body_frame(self, body, vb, w):
        l = body.radius_of_gyration
        u = self.wrench(jnp.stack([vb[0], vb[1], l * w]))
        k = -body.mu * body.g * body.mass
        return k * u[:2], k * l * u[2]

    @classmethod
    def fit(
        cls, body, kind: str = "ellipsoid", *, twists=None, wrenches=None, samples: int = 400, terms: int = 3
    ):
        """Least-squares limit surface of `body`'s friction, or of measured (twist, wrench) pairs.

        **Arguments:**
        - `body`: gives mu, g, mass and L; with no data, its own (exact) friction strategy
          is sampled at `samples` twist directions spread evenly over the unit sphere.
        - `kind`: `"ellipsoid"` or `"quartic"` (`terms` squared quadratics).
        - `twists`, `wrenches`: measured pairs, (N, 3) body-frame (v_x, v_y, w) in m/s, rad/s
          and (F_x, F_y, T) in N, N m (torque about the COM), both or neither.

        **Returns:** a `LimitSurface` minimising sum |u(t_i) - u_i|^2 (dimensionless units).
        """
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if isinstance(body.friction, LimitSurface) and twists is None:
            raise ValueError(
                "fit to exact friction: give a body with an exact strategy, or twists= and wrenches="
            )
        t, u = _samples(body, twists, wrenches, int(samples))
        p = _fit_ellipsoid(t, u)
        ell = cls(
            "ellipsoid",
            _unsym(jnp.linalg.inv(p)),
            fit_error=_errors(jax.vmap(ellipsoid_wrench, (None, 0))(p, t), u),
        )
        if kind == "ellipsoid":
            return ell
        if int(terms) < 1:
            raise ValueError(f"terms must be >= 1, got {terms}")
        b = _fit_quartic(t, u, np.asarray(ell.matrices[0]), int(terms))
        pred = jax.vmap(quartic_wrench, (None, 0))(b, t)
        return cls("quartic", _unsym(b), fit_error=_errors(pred, u))


def sphere_directions(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere (Fibonacci lattice), deterministic."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def exact_wrenches(body, t: Float[Array, "n 3"]) -> Float[Array, "n 3"]:
    """Dimensionless wrenches u of `body`'s own friction strategy at twists t (module docstring)."""
    l = body.radius_of_gyration

    def one(ti):
        f, torque = body.friction.body_frame(body, ti[:2], ti[2] / l)
        return -jnp.concatenate([f, jnp.stack([torque / l])]) / (body.mu * body.g * body.mass)

    return jax.jit(jax.vmap(one))(jnp.asarray(t))


def _samples(body, twists, wrenches, n):
    if (twists is None) != (wrenches is None):
        raise ValueError("give both twists= and wrenches= (measured pairs), or neither (sample the body)")
    if twists is None:
        if n < 10:
            raise ValueError(f"samples must be >= 10 twist directions, got {n}")
        t = jnp.asarray(sphere_directions(n))
        return t, exact_wrenches(body, t)
    tw, wr = np.asarray(twists, dtype=np.float64), np.asarray(wrenches, dtype=np.float64)
    if tw.ndim != 2 or tw.shape[1] != 3 or wr.shape != tw.shape or len(tw) < 6:
        raise ValueError(f"twists and wrenches must both be (N, 3), N >= 6; got {tw.shape} and {wr.shape}")
    if not (np.all(np.isfinite(tw)) and np.all(np.isfinite(wr))):
        raise ValueError("twists and wrenches must be finite; drop the bad samples")
    l = float(body.radius_of_gyration)
    t = tw * np.array([1.0, 1.0, l])
    norm = np.linalg.norm(t, axis=1)
    if np.any(norm == 0):
        raise ValueError("a twist of zero carries no direction: drop the samples at rest")
    u = -wr * np.array([1.0, 1.0, 1.0 / l]) / float(body.mu * body.g * body.mass)
    return jnp.asarray(t / norm[:, None]), jnp.asarray(u)


def _chol(x):
    return jnp.zeros(x.shape[:-1] + (3, 3)).at[..., _TRIL[0], _TRIL[1]].set(x)


def _fit_ellipsoid(t, u):
    """P = C C^T minimising sum |P t / sqrt(t^T P t) - u|^2 (C lower triangular)."""

    def residual(x):
        c = _chol(x)
        return (jax.vmap(ellipsoid_wrench, (None, 0))(c @ c.T, t) - u).reshape(-1)

    x0 = jnp.asarray(np.eye(3)[_TRIL])
    c = _chol(jax.jit(solve_least_squares, static_argnums=(0,))(residual, x0))
    return c @ c.T


def _fit_quartic(t, u, a, terms):
    """B_k = C_k C_k^T; starts near H = (u^T A u)^2, the fitted ellipsoid (perturbed apart:
    equal C_k would stay equal, a symmetric saddle)."""
    r = np.linalg.cholesky(a)
    spread = 1.0 + 0.2 * (np.arange(terms) - (terms - 1) / 2.0)
    c0 = np.stack([r @ np.diag(np.roll([s, 1.0, 1.0 / s], k)) for k, s in enumerate(spread)])
    c0 *= terms**-0.25

    def residual(x):
        c = _chol(x.reshape(terms, 6))
        b = jnp.einsum("kij,klj->kil", c, c)
        return (jax.vmap(quartic_wrench, (None, 0))(b, t) - u).reshape(-1)

    x = jax.jit(solve_least_squares, static_argnums=(0,))(
        residual, jnp.asarray(c0[:, _TRIL[0], _TRIL[1]]).reshape(-1)
    )
    c = _chol(x.reshape(terms, 6))
    return jnp.einsum("kij,klj->kil", c, c)


def _errors(pred, u) -> tuple[float, float]:
    err = np.linalg.norm(np.asarray(pred) - np.asarray(u), axis=1)
    return float(np.sqrt(np.mean(err**2))), float(err.max())


def solve_least_squares(residual, x0, max_steps: int = 200):
    """Levenberg-Marquardt (optimistix) on a pure-JAX residual; returns the minimiser."""
    sol = optx.least_squares(
        lambda x, _: residual(x),
        optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12),
        x0,
        max_steps=max_steps,
        throw=False,
    )
    return sol.value
