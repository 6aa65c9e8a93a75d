"""The protocol every friction strategy follows, and that the body and the dynamics rely on.

Like diffrax's `AbstractSolver`, a strategy is a small immutable `eqx.Module` holding only
its settings (hashable numbers: it is a static field of `Body`). The body asks it, once when
it is built, what to precompute (`node_rule` / `rule`, `node_smoothing`, `needs_edges`, `mass_from_cloud`,
`accepts_density_function`); the dynamics then call `body_frame` at every right-hand-side
evaluation. Nothing else about a strategy is used outside its own module.

What a built `Body` offers `body_frame` (body frame, COM at the origin): `mu`, `g`, `mass`,
`inertia`, `radius`, `com` (as-given frame), the node cloud `nodes`, `node_mass`,
`node_smoothing2`, and when `needs_edges()` the boundary `edges` (E, 2, 2), counter-clockwise
per region, with `edge_density` (E,), plus `density_fn` / `density_params` (as-given frame).
Bodies padded to share a compiled planner (`_reproduce.bucket`) carry extra nodes of zero
mass and extra edges of zero length and zero density: both must contribute exactly 0.
"""

from __future__ import annotations

import abc

import equinox as eqx
from jaxtyping import Array, Float


class AbstractFriction(eqx.Module):
    """Force and torque of Coulomb friction spread over a body's support, in the body frame.

    Subclasses implement `body_frame` and say what the body must precompute for them.
    """

    @property
    def rule(self) -> tuple[int, int]:
        """(order, subdivisions) of the body-fixed collapsed-Gauss node cloud the body builds
        for this strategy (`Body.nodes`, `Body.node_mass`). Default: none needed beyond
        the smallest rule."""
        return 2, 1

    def node_rule(self, smooth: bool) -> tuple[int, ...]:
        """The `rule` the body builds, knowing whether it has a density function (`smooth`);
        a third entry True asks for the symmetric rule of the same degree where there is one
        (`_quadrature.triangle_rule`)."""
        return self.rule

    @property
    def node_smoothing(self) -> float:
        """delta / (h_i |w|) of the smoothed node sum (see `GaussQuadrature`); 0: exact."""
        return 0.0

    @property
    def mass_from_cloud(self) -> bool:
        """True: the mass, COM and inertia of a density function come from the node cloud
        (`rule`) itself, as in the paper's App. A; False (default): from a high-order rule
        of their own (`_mass.MASS_RULE`), exact to rounding. Constant pieces are exact either way."""
        return False

    def accepts_density_function(self) -> bool:
        """False when the strategy serves only piecewise-constant density."""
        return True

    def needs_edges(self) -> bool:
        """True when `body_frame` reads `Body.edges` and `Body.edge_density`."""
        return False

    @abc.abstractmethod
    def body_frame(
        self, body, vb: Float[Array, 2], w: Float[Array, ""]
    ) -> tuple[Float[Array, 2], Float[Array, ""]]:
        """Friction on `body` moving with body-frame COM velocity `vb` and spin `w`.

        **Returns:** (F (2,), T): the body-frame force and the torque about the COM, already
        multiplied by -mu g (paper eqs. 1-7). Must be finite, with finite derivatives in
        both modes, for every finite (vb, w), zero velocity included.
        """
