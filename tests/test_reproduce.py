"""The paper's Sec. V examples, solved at test time and compared with the PAPER's numbers.

The numbers below are copied from the paper (Li & Payandeh, Sec. V), not from slidejax.
"""

import jax
import matplotlib.image
import numpy as np
import pytest

import slidejax as sj
from slidejax._cli import _reproduce as rep

# example: (paper's answer (Xd, Yd, w), allowed relative difference per component)
PAPER = {
    "triangle": ((2.9686, 3.9595, 1.7257), 0.002),
    "pentagon": ((3.97, 1.98, 3.18), 0.003),
    "uneven_rectangle": ((3.93, 2.19, 3.46), 0.012),
}
PAPER_RECTANGLE = (2.88, 1.9, 2.77)
GOALS = {
    "triangle": (1.5, 2, 1),
    "rectangle": (1.5, 2, 1),
    "pentagon": (1.8, 0.9, 2),
    "uneven_rectangle": (1.8, 1, 2),
}


@pytest.fixture(scope="module")
def result():
    # Newton only (one compilation for all four bodies), at both values of g.
    return rep.run_examples(rep.QUICK_SOLVERS, gravities=(9.8, 9.81))


def row(result, name, g=9.8):
    (r,) = [r for r in result.rows if r.example == name and r.g == g]
    return r


@pytest.mark.parametrize("name", sorted(PAPER))
def test_matches_the_paper(result, name):
    paper, rtol = PAPER[name]
    r = row(result, name)
    assert r.converged and r.status == "CONVERGED"
    rel = np.abs(r.velocity - np.asarray(paper)) / np.abs(np.asarray(paper))
    assert np.all(rel <= rtol), (name, r.velocity, rel)


def test_rectangle_solves_the_stated_goal_and_the_paper_answer_misses_it(result):
    """The paper's rectangle answer is inconsistent with its goal: simulated, it stops more
    than 1 m away; ours, for the stated goal, lands on it (and differs from the paper's)."""
    r = row(result, "rectangle")
    assert r.converged and r.residual <= 1e-6
    landing = next(x for x in result.landings if x.example == "rectangle" and x.g == 9.8)
    np.testing.assert_allclose(landing.velocity, PAPER_RECTANGLE)
    assert np.hypot(*landing.error[:2]) > 1.0
    assert np.max(np.abs(r.velocity - np.asarray(PAPER_RECTANGLE)) / np.asarray(PAPER_RECTANGLE)) > 0.5


def test_paper_answers_land_near_their_goals(result):
    """The paper's other answers, given to 3-5 digits, stop within 1 cm and 0.04 rad of the
    goal in our simulation: our dynamics agree with the paper's."""
    for x in result.landings:
        if x.example != "rectangle":
            np.testing.assert_allclose(x.final_pose - x.error, GOALS[x.example])
            assert np.all(np.abs(x.error) <= [0.01, 0.01, 0.04]), (x.example, x.g, x.error)


def test_gravity_scaling_law(result):
    """Friction forces scale with g, so a plan for g' is the plan for g times sqrt(g'/g):
    the same path is travelled faster (time scaled by sqrt(g/g'))."""
    for name in GOALS:
        v98, v981 = row(result, name, 9.8).velocity, row(result, name, 9.81).velocity
        np.testing.assert_allclose(v981, v98 * np.sqrt(9.81 / 9.8), rtol=2e-6, atol=1e-9)


def test_padding_adds_no_friction():
    """The massless padding nodes change neither mass properties nor friction."""
    ex = rep.EXAMPLES[0]
    body = ex.body()
    padded = rep.pad_nodes(body, 3 * body.nodes.shape[0])
    v = np.array([[1.0, 0.5, 2.0], [0.1, -2.0, -0.5], [0.0, 0.0, 3.0], [2.0, 1.0, 0.0]])
    th = np.array([0.3, -1.0, 2.0, 0.5])
    forces = jax.jit(jax.vmap(sj.friction, in_axes=(None, 0, 0)))
    np.testing.assert_allclose(forces(padded, v, th), forces(body, v, th), rtol=1e-13, atol=1e-15)
    assert float(padded.mass) == float(body.mass) and float(padded.inertia) == float(body.inertia)


def test_table_and_figures(result, tmp_path):
    text = rep.markdown(result)
    for ex in rep.EXAMPLES:
        assert f"## {ex.name} ({ex.figure})" in text
    assert text.count("| newton/event | 9.8 |") == 4 and text.count("| newton/event | 9.81 |") == 4
    assert "4 iterations" in text  # the paper's count is shown beside ours
    for ex in rep.EXAMPLES:  # the friction rule each example used, as code
        assert f"Friction rule: `{result.bodies[ex.name].friction!r}`." in text
    paths = rep.save_figures(result, tmp_path)
    assert [p.name for p in paths] == [f"{ex.name}.png" for ex in rep.EXAMPLES]
    for p in paths:
        img = matplotlib.image.imread(p)
        assert p.stat().st_size > 20000 and float(np.var(img[..., :3])) > 1e-3


def test_iterate_trajectories_end_where_the_plan_does(result):
    """The figures' last iterate is the converged plan: re-simulated, it stops at the goal."""
    r = row(result, "pentagon")
    ends, samples = rep.iterate_trajectories(rep.bucket(result.bodies["pentagon"]), r.plan)
    count = len(ends.stop_time)
    assert 2 <= count <= r.iterations + 1  # repeats (rejected trial steps) are drawn once
    np.testing.assert_allclose(ends.final_pose[-1], GOALS["pentagon"], atol=1e-5)
    states = np.asarray(samples.states[-1])
    np.testing.assert_allclose(
        states[np.all(np.isfinite(states), axis=1)][-1, :3], GOALS["pentagon"], atol=1e-5
    )
