"""Plans with the default body (CentredRule), re-simulated at rtol 1e-11, land on their goals.

With the paper's body-fixed cloud as the default, rotation-heavy plans landed up to 5.8e-3 from
their goals in exact physics (issue 9); with exact friction in the planner they land within the
planner's own tolerance (1e-6) plus the slide's integration error.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RHO, TRIANGLE, UNEVEN, G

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
TIGHT = sj.SolverSettings(rtol=1e-11, atol=1e-11, max_steps=8192)


def make(kind):
    if kind == "triangle":
        return sj.Body.polygon(TRIANGLE, RHO, MU, G)
    if kind == "uneven":
        return sj.Body.regions(UNEVEN, MU, G)
    return sj.Body.polygon(TRIANGLE, lambda x, y: 200.0 * (1 + 3 * x + 2 * y**2 + 0.5 * jnp.sin(20 * x)), MU, G)


@eqx.filter_jit
def plan_and_land(body, goals):
    plans = jax.vmap(lambda g: sj.plan(body, g))(goals)
    landed = jax.vmap(lambda v: sj.simulate(body, v, settings=TIGHT))(plans.velocity)
    return plans.converged, plans.iterations, landed.final_pose, landed.status


@pytest.mark.parametrize("kind", ["uneven", "smooth"])
def test_default_plans_land_on_goal(kind):
    """Newton plans (default settings) for piecewise-constant and smooth density, re-simulated at
    rtol 1e-11, come to rest within 5e-6 (m and rad) of the goal, rotation-heavy goals included."""
    body = make(kind)
    assert isinstance(body.friction, sj.CentredRule)
    converged, iterations, pose, status = map(np.asarray, plan_and_land(body, jnp.asarray(GOALS)))
    assert np.all(converged), iterations
    assert np.all(status == sj.SimulationStatus.STOPPED)
    assert np.abs(pose - GOALS).max() <= 5e-6, np.abs(pose - GOALS).max(axis=1)
