"""Certified landings: every plan reported as converged lands within its tolerance when
re-simulated by an integrator independent of diffrax and of slidejax's friction code
(`independent.py`: SciPy DOP853 at rtol 1e-11, closed-form or polar-Gauss friction,
restarts where the friction is not smooth), on the three goal distributions of `cases.py`
and three bodies: a paper body, a non-convex body and a smooth rho(x, y) body. The same
for `plan`. The full-size check (>= 2,000 rows) is `benchmarks/landing_check.py`.
"""

import numpy as np
import pytest
from cases import DISTRIBUTIONS, make_body, make_goals
from independent import landing_offsets, reference_body

import slidejax as sj
from slidejax._plan import _certify

PER_DISTRIBUTION = 3
TOL = sj.Tolerance()


def goal_sample(seed):
    rng = np.random.default_rng(seed)
    pairs = [make_goals(kind, PER_DISTRIBUTION, rng) for kind in DISTRIBUTIONS]
    return np.concatenate([g for g, _ in pairs]), np.concatenate([s for _, s in pairs])


def assert_lands(body, plan, goals, starts):
    """Converged rows land within the tolerance, per world component, independently."""
    assert np.all(plan.converged), sj.PlanStatus.describe(plan.status)
    off, stopped = landing_offsets(reference_body(body), np.asarray(plan.velocity), goals, starts)
    assert np.all(stopped)
    assert np.all(np.abs(off) <= TOL.pose_scale()), np.abs(off).max(axis=0)
    # the reported residual bounds the true landing error
    assert np.all(np.max(np.abs(off), axis=1) <= np.asarray(plan.residual) * (1 + 1e-9))


@pytest.mark.parametrize("name", ["triangle", "L", "smooth"])
def test_batch_rows_land_within_tolerance(name):
    body = make_body(name)
    goals, starts = goal_sample(1)
    out = sj.plan_batch(
        body, goals, starts, chunk_size=2
    )  # test_batch's width: the triangle's lanes are shared
    assert_lands(body, out, goals, starts)


def test_single_plans_land_within_tolerance():
    body = make_body("triangle")
    goals, starts = goal_sample(2)
    plans = [sj.plan(body, g, s) for g, s in zip(goals, starts)]
    stacked = sj.Plan(**{k: np.stack([getattr(p, k) for p in plans]) for k in sj.Plan.__dataclass_fields__})
    assert_lands(body, stacked, goals, starts)


def test_a_miss_is_corrected_and_a_check_too_coarse_for_the_tolerance_does_not_certify():
    """A velocity that lands 1e-4 off is corrected into the tolerance; with a
    certifying simulation too coarse to vouch for the tolerance, the plan is UNCERTIFIED, not
    converged (a row never claims what its check cannot show)."""
    body = make_body("triangle")
    v = np.array([1.2, 0.3, 4.0])
    reached = np.asarray(sj.simulate(body, v, settings=_certify.CERTIFY).final_pose)
    goal = reached + np.array([1e-4, -1e-4, 1e-4])
    jac = np.asarray(sj.plan(body, goal, method="newton").jacobian)
    check = _certify.certify(body, goal, v, jac, TOL)
    assert bool(check.certified) and int(check.shots) >= 2
    off, _ = landing_offsets(
        reference_body(body), np.asarray(check.velocity)[None], goal[None], np.zeros((1, 3))
    )
    assert np.all(np.abs(off) <= 1e-6)

    # a certifying simulation too coarse to vouch for 1e-6 (each step may move the landing 1e-5)
    coarse = sj.SolverSettings(solver=_certify.CERTIFY.solver, rtol=1e-5, atol=1e-5, landing_control=True)
    p = sj.plan(body, goal, method="newton", check_settings=coarse)
    assert not bool(p.converged)
    assert int(p.status) == sj.PlanStatus.UNCERTIFIED, p.message
