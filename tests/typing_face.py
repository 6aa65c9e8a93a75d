"""What a user's type checker sees (checked by pyright in `.ci/run`, imported by no test): the
public names resolve, with their signatures and result types."""

import numpy as np

import slidejax as sj

triangle: sj.Body = sj.Body.polygon([(0.0, 0.0), (0.2, 0.0), (0.15, 0.09)], 200.0, 0.5, 9.81)
uneven: sj.Body = sj.Body.regions([([(0.0, 0.0), (0.1, 0.0), (0.1, 0.1), (0.0, 0.1)], 100.0)], 0.5, 9.81)
exact: sj.AbstractFriction = sj.CentredRule()
cloud: sj.AbstractFriction = sj.GaussQuadrature()

one: sj.Plan = sj.plan(triangle, (1.5, 2.0, 1.0), method=sj.Broyden(), tol=sj.Tolerance())
many: sj.Plan = sj.plan_batch(triangle, np.zeros((4, 3)) + (1.0, 0.5, 0.2))
slide: sj.Trajectory = sj.simulate(triangle, one.velocity, settings=sj.SolverSettings())
code: int = int(one.status)
message: str = sj.PlanStatus(code).message
messages: str | list[str] = many.message  # one message per row
strike: sj.StrikePlan = sj.plan_strike(triangle, (1.5, 2.0, 1.0))
solvers: list[sj.Newton | sj.Broyden | sj.FDNewton] = [sj.Newton(), sj.Broyden(), sj.FDNewton()]
