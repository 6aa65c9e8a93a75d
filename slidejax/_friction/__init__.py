"""Coulomb friction spread over the contact area: force and torque, paper eqs. (1)-(7).

A family of interchangeable strategies with one abstract base (`AbstractFriction`), chosen
per body with `friction=`; one module each, as diffrax keeps its `_solver/`:

- `CentredRule` (`_centred.py`), the default: Gauss quadrature laid out about the
  instantaneous centre of rotation, exact for constant, piecewise-constant and smooth density.
- `GaussQuadrature` (`_gauss.py`): the paper's App. B, a static body-fixed node cloud.
- `EdgeIntegrals` (`_edges.py`): exact for piecewise-constant density, closed-form edge
  integrals about the instantaneous centre of rotation.
- `PointSupports` (`_supports.py`): regularised Coulomb friction at discrete feet.

All work in the body frame; `friction` (`_world.py`) rotates in and out of the world frame.
"""

from ._base import AbstractFriction as AbstractFriction
from ._centred import CentredRule as CentredRule
from ._edges import EdgeIntegrals as EdgeIntegrals
from ._gauss import GaussQuadrature as GaussQuadrature
from ._gauss import node_sum as node_sum
from ._supports import PointSupports as PointSupports
from ._world import friction as friction
