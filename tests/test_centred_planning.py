"""Plans with the default body (CentredRule) land on their goals when re-simulated by an
integrator independent of diffrax and of slidejax's friction code (`independent.py`: SciPy
DOP853 at rtol 1e-11).

With the paper's body-fixed cloud as the default, rotation-heavy plans landed up to 5.8e-3 from
their goals in exact physics (issue 9); with exact friction in the planner they land within the
planner's own tolerance (1e-6) plus the slide's integration error.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RHO, TRIANGLE, UNEVEN, G
from independent import landing_offsets, reference_body

import slidejax as sj

GOALS = np.array(
    [
        [1.5, 2.0, 1.0],  # the paper's triangle goal
        [0.05, 0.0, 3.0],  # rotation-heavy: 5 cm and 3 rad
        [0.0, 0.0, 3.0],  # pure spin
        [-0.3, 0.4, -2.5],
        [0.8, -0.2, 0.5],
    ]
)


def make(kind):
    if kind == "triangle":
        return sj.Body.polygon(TRIANGLE, RHO, MU, G)
    if kind == "uneven":
        return sj.Body.regions(UNEVEN, MU, G)
    return sj.Body.polygon(
        TRIANGLE, lambda x, y: 200.0 * (1 + 3 * x + 2 * y**2 + 0.5 * jnp.sin(20 * x)), MU, G
    )


@pytest.mark.parametrize("kind", ["uneven", "smooth"])
def test_default_plans_land_on_goal(kind):
    """Newton plans (`plan`'s defaults) for piecewise-constant and smooth density, re-simulated
    independently, come to rest within 5e-6 (m and rad) of the goal, rotation-heavy goals included."""
    body = make(kind)
    assert isinstance(body.friction, sj.CentredRule)
    plans = [sj.plan(body, goal) for goal in GOALS]
    assert all(bool(p.converged) for p in plans), [int(p.iterations) for p in plans]
    velocities = np.stack([np.asarray(p.velocity) for p in plans])
    off, stopped = landing_offsets(reference_body(body), velocities, GOALS, None)
    assert np.all(stopped)
    assert np.abs(off).max() <= 5e-6, np.abs(off).max(axis=1)
