"""Which parameters a set of slides determines: the Gauss-Newton (Fisher) matrix at the fit.

With residuals r(theta) of independent Gaussian noise of one standard deviation sigma per
weighted coordinate, the Fisher information is J^T J / sigma^2, J = dr/dtheta, the same
matrix Gauss-Newton uses. Its singular directions say what the data pin down:
theta -> theta + eps v leaves every residual unchanged to first order when J v = 0. So the
report gives the singular values of J, the numerical rank, the condition number, and the
combinations v of the log-parameters that are not determined, instead of quoting a value
for them that the optimiser chose arbitrarily.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float


class Identifiability(eqx.Module):
    """Identifiability of the fitted parameters (module docstring), in the log-parameters.

    **Fields:** `names` (one per fitted log-parameter, e.g. `"log mu"`,
    `"log rho[3]/rho[0]"`); `singular_values` of J, largest first; `rank` (singular values
    above `rank_tol` times the largest); `condition` (largest / smallest singular value,
    inf when rank deficient; the Fisher matrix's is its square); `undetermined` (rows: unit
    combinations of the log-parameters that the data do not fix, the null space of J);
    `determined` (per parameter: no component along `undetermined`); `standard_error` (of
    each log-parameter, i.e. relative error of mu and of each density ratio, from
    sigma^2 (J^T J)^+ with sigma^2 estimated from the residual; NaN where undetermined).
    """

    # numpy arrays: `identifiability` computes on the host
    names: tuple[str, ...] = eqx.field(static=True)
    singular_values: Float[Array | np.ndarray, " p"]
    rank: int = eqx.field(static=True)
    condition: float = eqx.field(static=True)
    undetermined: Float[Array | np.ndarray, "q p"]
    determined: Bool[Array | np.ndarray, " p"]
    standard_error: Float[Array | np.ndarray, " p"]

    @property
    def identifiable(self) -> bool:
        return self.rank == len(self.names)

    def describe(self, digits: int = 3) -> str:
        """The report as text: rank, condition and each undetermined combination."""
        lines = [f"rank {self.rank} of {len(self.names)}, condition {self.condition:.3g}"]
        for v in np.asarray(self.undetermined):
            terms = [f"{c:+.{digits}f} {n}" for c, n in zip(v, self.names) if abs(c) > 10.0**-digits]
            lines.append("undetermined: " + " ".join(terms))
        return "\n".join(lines)


def identifiability(jac, residual, names, rank_tol: float = 1e-6) -> Identifiability:
    """Analyse J (m, p) at the fit, with the residual r (m,) to estimate the noise level."""
    jac, residual = np.asarray(jac, dtype=np.float64), np.asarray(residual, dtype=np.float64)
    p = jac.shape[1]
    if not np.all(np.isfinite(jac)):
        nan = np.full(p, np.nan)
        return Identifiability(tuple(names), nan, 0, np.inf, np.eye(p), np.zeros(p, bool), nan)
    _, s, vt = np.linalg.svd(jac, full_matrices=True)
    s = np.concatenate([s, np.zeros(p - len(s))])
    rank = int(np.sum(s > rank_tol * max(s[0], 1e-300)))
    null = vt[rank:]
    determined = np.linalg.norm(null, axis=0) < 1e-3 if rank < p else np.ones(p, bool)
    dof = max(jac.shape[0] - rank, 1)
    sigma2 = float(residual @ residual) / dof
    inv = (vt[:rank].T / s[:rank] ** 2) @ vt[:rank]  # (J^T J)^+ on the determined subspace
    se = np.where(determined, np.sqrt(np.maximum(sigma2 * np.diag(inv), 0.0)), np.nan)
    condition = float(s[0] / s[-1]) if s[-1] > 0 and rank == p else np.inf
    return Identifiability(tuple(names), s, rank, condition, null, determined, se)
