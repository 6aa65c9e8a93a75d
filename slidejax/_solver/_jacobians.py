"""The Jacobians the shooting solvers work with: exact (forward mode through the diffrax solve),
forward differences (paper eqs. 22-23), Broyden's secant update (eq. 34), and a given one
(a model's or a neighbour's) brought up to date by secant pairs."""

import equinox as eqx
import jax
import jax.numpy as jnp

from ._formulation import Shot


def value_and_jacobian(fn, s, args):
    """Residual, auxiliary output and exact Jacobian by forward mode: n JVPs sharing one primal."""
    n = s.shape[0]

    def jvp(t):
        (f, aux), (df, _) = jax.jvp(lambda y: fn(y, args), (s,), (t,))
        return f, df, aux

    f, cols, aux = jax.vmap(jvp, out_axes=(None, 1, None))(jnp.eye(n, dtype=s.dtype))
    return f, aux, cols


def value_and_fd_jacobian(fn, s, args, rel_step):
    """Residual and forward differences, eqs. (22)-(23): one initial-value problem per column
    beside the base point, all n + 1 in one vmapped call (one compiled copy of the solve)."""
    h = rel_step * jnp.maximum(jnp.abs(s), 1.0)
    points = jnp.concatenate([s[None, :], s[None, :] + jnp.diag(h)])
    fs, auxs = jax.vmap(lambda y: fn(y, args))(points)
    f = fs[0]
    aux = jax.tree_util.tree_map(lambda x: x[0], auxs)
    if isinstance(aux, Shot):
        aux = eqx.tree_at(lambda a: (a.ok, a.steps), aux, (jnp.all(auxs.ok), jnp.sum(auxs.steps)))
    else:
        aux = jnp.all(auxs)
    return f, aux, ((fs[1:] - f[None, :]) / h[:, None]).T


def secant_update(jac, s, y):
    """Least change of `jac` with jac s = y, eq. (34). A zero step leaves `jac` as it is."""
    ss = jnp.dot(s, s)
    fresh = ss > 0
    return jnp.where(fresh, jac + jnp.outer(y - jac @ s, s) / jnp.where(fresh, ss, 1.0), jac)


def given_jacobian(options, s, f):
    """`options["jacobian"]`, updated by the secant pairs of `options["secant"]` (earlier
    evaluations (k, n), oldest first) and the step from the last of them to s."""
    jac = jnp.asarray(options["jacobian"], f.dtype)
    if "secant" in options:
        points, values = options["secant"]
        points = jnp.concatenate([points, s[None]])
        values = jnp.concatenate([values, f[None]])
        for i in range(points.shape[0] - 1):
            jac = secant_update(jac, points[i + 1] - points[i], values[i + 1] - values[i])
    return jac
