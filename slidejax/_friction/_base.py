"""The protocol every friction strategy follows, and that the body and the dynamics rely on.

Like diffrax's `AbstractSolver`, a strategy is a small immutable `eqx.Module` holding only
its settings. The body asks it, once when it is built, what to precompute (`rule`,
`node_smoothing`, `needs_edges`); the dynamics then call `body_frame` at every
right-hand-side evaluation. Nothing else about a strategy is used outside its own module.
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

    @property
    def node_smoothing(self) -> float:
        """delta / (h_i |w|) of the smoothed node sum (see `GaussQuadrature`); 0: exact."""
        return 0.0

    def needs_edges(self) -> bool:
        """True when `body_frame` reads `Body.edges` and `Body.edge_density`."""
        return False

    @abc.abstractmethod
    def body_frame(self, body, vb: Float[Array, 2], w: Float[Array, ""]) -> tuple[Float[Array, 2], Float[Array, ""]]:
        """Friction on `body` moving with body-frame COM velocity `vb` and spin `w`.

        **Returns:** (F (2,), T): the body-frame force and the torque about the COM, already
        multiplied by -mu g (paper eqs. 1-7). Must be finite, with finite derivatives in
        both modes, for every finite (vb, w), zero velocity included.
        """
