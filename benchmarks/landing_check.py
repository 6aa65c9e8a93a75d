"""Do plans reported as converged land within tolerance? An independent re-simulation says.

Bodies: the paper's triangle (`slidejax/examples/triangle.toml`), a non-convex L shape and
a pentagon of smooth density rho = 200 (1 + 3x + 2y^2) (rho 200, mu 0.5, g 9.8 for all).
Goals:
- `benchmark`: from the origin, 0.3-3 m (uniform) in any direction, turn -3..3 rad;
- `broad`: starts uniform in [-2, 2]^2 at any angle, slides 0.02-5 m (log-uniform) in any
  direction, turns -8..8 rad;
- `long`: as broad, slides 5-20 m (log-uniform), turns -20..20 rad.
Planners: `plan_batch(body, goals, starts)` with its defaults on --n goals, and
`jax.jit(jax.vmap(plan))` with `plan`'s defaults on --plan-n goals.

A random sample of each cell's converged rows (--check, --check-smooth for the smooth
body, whose re-simulation is ~4x slower) is re-simulated by `tests/independent.py`
(NumPy/SciPy DOP853 at rtol 1e-11, exact friction, no slidejax code), over --workers
processes; a row lands when |dX|, |dY| <= 1e-6 m and |dtheta| <= 1e-6 rad (the default
`Tolerance`). The run starts with the checker's own accuracy (~20 s; --no-validate skips
it): its friction against the adaptive `tests/centred_reference.py`, its final poses at
rtol 1e-11 against 1e-13 and against slidejax.simulate at rtol 1e-12.

Writes <out>/landing_check.{json,md} (default benchmarks/results).

    python benchmarks/landing_check.py [--n 2000] [--check 700] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from collections import Counter
from multiprocessing import get_context
from pathlib import Path

import jax
import numpy as np

import slidejax as sj

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
import independent as ind  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from cases import BODIES, DISTRIBUTIONS, SMOOTH, make_body, make_goals  # noqa: E402
from provenance import commit, uptime  # noqa: E402

PLANNERS = ("plan_batch", "plan")
TOL = 1e-6  # sj.Tolerance() position and angle


# ---------------------------------------------------------------- checker processes
_REFS, _RTOL = {}, [1e-11]


def _init(names, rtol):
    _RTOL[0] = rtol
    for name in names:
        _REFS[name] = ind.reference_body(make_body(name))


def _check(task):
    """(pose offsets (3,), stopped, seconds) of one row."""
    name, v, goal, start = task
    t = time.perf_counter()
    off, stopped = ind.landing_offsets(_REFS[name], v[None], goal[None], start[None], rtol=_RTOL[0])
    return off[0], bool(stopped[0]), time.perf_counter() - t


# ---------------------------------------------------------------- planning
def plan_cell(planner, body, goals, starts, compiled):
    """(Plan of numpy arrays, wall s, compile s) for one cell; `compiled` caches the vmapped
    `plan` per body and N, so that the distributions share one compilation."""
    compile_s = 0.0
    if planner == "plan_batch":
        t = time.perf_counter()
        out = sj.plan_batch(body, goals, starts)
    else:
        if len(goals) not in compiled:
            t = time.perf_counter()
            f = jax.jit(jax.vmap(lambda g, s: sj.plan(body, g, s)))
            compiled[len(goals)] = f.lower(goals, starts).compile()
            compile_s = time.perf_counter() - t
        t = time.perf_counter()
        out = compiled[len(goals)](goals, starts)
    out = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))
    return out, time.perf_counter() - t, compile_s


def summarise(cell, out, goals, starts, pick, results, n_worst):
    """Fill `cell` with the plans' and the re-simulations' numbers."""
    codes = Counter(sj.PlanStatus(int(c)).name for c in out.status)
    cell.update(converged=float(np.mean(out.converged)), statuses=dict(codes), checked=len(pick))
    if not len(pick):
        return cell
    off = np.array([r[0] for r in results])
    stopped = np.array([r[1] for r in results])
    err = np.where(stopped, np.max(np.abs(off), axis=1), np.inf)
    within = stopped & np.all(np.abs(off) <= TOL, axis=1)
    order = np.argsort(-err)[:n_worst]
    cell.update(
        within=int(np.sum(within)),
        not_stopped=int(np.sum(~stopped)),
        max_error=float(np.max(err)),
        median_error=float(np.median(err)),
        p99_error=float(np.quantile(err, 0.99)),
        own_max_residual=float(np.max(out.residual[pick])),
        sim_s_mean=float(np.mean([r[2] for r in results])),
        worst=[
            dict(
                row=int(pick[k]),
                goal=goals[pick[k]].tolist(),
                start=starts[pick[k]].tolist(),
                velocity=out.velocity[pick[k]].tolist(),
                offset=off[k].tolist(),
                error=float(err[k]),
                own_residual=float(out.residual[pick[k]]),
            )
            for k in order
        ],
    )
    return cell


# ---------------------------------------------------------------- the checker's own accuracy
VELOCITIES = {  # world frame (Xd, Yd, w) from the origin
    "moderate": (1.0, 0.5, 3.0),
    "spin 30": (0.6, -0.8, 30.0),
    "spin -25": (-0.3, 0.9, -25.0),
    "near-pure spin": (0.05, 0.02, 20.0),
    "w = 0": (2.0, 1.0, 0.0),
    "w = 0, along an edge": (0.0, 1.5, 0.0),
    "long 16 m/s": (10.0, 8.0, 5.0),
    "long 13 m/s spin": (-12.0, 6.0, -15.0),
}


def centres(ref):
    """Body-frame centres: the COM, inside, 1e-3 either side of two edges and off a vertex,
    and beyond the body (up to the far rule's FAR radii)."""
    e, out = ref["edges"], [np.zeros(2), 0.3 * ref["edges"][0, 1] + 0.2 * ref["edges"][1, 1]]
    for k in (0, 2):
        a, b = e[k]
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([t[1], -t[0]])
        m = 0.6 * a + 0.4 * b
        out += [m + 1e-3 * n, m - 1e-3 * n, a + 1e-3 * (n - t)]
    r = 0.95 * ind.FAR * ref["radius"]
    return np.array(out + [0.6 * r * np.array([0.6, 0.8]), r * np.array([-1.0, 0.0])])


def validate(log):
    settings = sj.SolverSettings(rtol=1e-12, atol=1e-12, max_steps=100000)
    out = {}
    for name in BODIES:
        body = make_body(name)
        ref = ind.reference_body(body)
        t = time.perf_counter()
        friction = ind.check_friction(ref, centres(ref))
        row = dict(
            friction_vs_adaptive=friction.tolist(),
            friction_check_s=time.perf_counter() - t,
            near_vs_far_rule=dict(zip(("1.5", "2", "3", "5"), ind.check_far(ref, (1.5, 2, 3, 5)).tolist())),
            velocities={},
        )
        sj.simulate(body, VELOCITIES["moderate"], settings=settings).final_pose.block_until_ready()  # compile
        for label, v in VELOCITIES.items():
            t = time.perf_counter()
            pose, stop_time, stopped = ind.simulate(ref, v)
            sim_s = time.perf_counter() - t
            tight = ind.simulate(ref, v, rtol=1e-13, atol=1e-15)[0]
            traj = sj.simulate(body, v, settings=settings)
            row["velocities"][label] = dict(
                velocity=list(v),
                final_pose=pose.tolist(),
                stop_time=stop_time,
                stopped=bool(stopped),
                sim_s=sim_s,
                vs_rtol_1e13=float(np.max(np.abs(pose - tight))),
                vs_slidejax=float(np.max(np.abs(pose - np.asarray(traj.final_pose)))),
                slidejax_steps=int(traj.steps),
            )
        out[name] = row
        worst = max(r["vs_slidejax"] for r in row["velocities"].values())
        log(f"validate {name}: friction {friction.max():.1e}, vs slidejax <= {worst:.1e}")
    return out


# ---------------------------------------------------------------- reporting
def _e(x):
    return "-" if x is None else f"{x:.1e}"


def markdown(res):
    s = res["settings"]
    lines = [
        "# Landing check: converged plans re-simulated independently",
        "",
        f"{res['date']}, commit {res['commit']}, {res['machine']}; load average {res['load_start'][0]:.1f} "
        f"at start, {res['load_end'][0]:.1f} at end (`uptime`: {res['uptime_end']}).",
        "",
        f"Re-simulation: `tests/independent.py` (NumPy/SciPy {s['method']}, rtol {s['rtol']:g}, exact "
        f"friction), {s['workers']} processes. A row lands when |dX|, |dY| <= {TOL:g} m and "
        f"|dtheta| <= {TOL:g} rad. "
        f"Checked: up to {s['check']} converged rows per cell ({s['check_smooth']} for the smooth body). "
        "plans/s: plan_batch's wall time after a warm-up call on the same body, plan's compiled "
        "vmapped call (compile time apart).",
        "",
        "| planner | body | goals | N | converged | plans/s | statuses | checked | landed | not stopped "
        "| max error | median | p99 | own max residual | s/simulate |",
        "|---|---|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in res["cells"]:
        st = ", ".join(f"{k} {v}" for k, v in sorted(c["statuses"].items()))
        landed = f"{c['within']} ({100 * c['within'] / c['checked']:.2f} %)" if c["checked"] else "-"
        lines.append(
            f"| {c['planner']} | {c['body']} | {c['goals']} | {c['n']} | {100 * c['converged']:.2f} % "
            f"| {c['plans_per_s']:.0f} | {st} | {c['checked']} | {landed} | {c.get('not_stopped', '-')} "
            f"| {_e(c.get('max_error'))} | {_e(c.get('median_error'))} | {_e(c.get('p99_error'))} "
            f"| {_e(c.get('own_max_residual'))} | {c.get('sim_s_mean', 0):.3f} |"
        )
    lines += ["", "Worst rows (goal, start, world velocity, final pose - goal):", ""]
    for c in res["cells"]:
        for w in c.get("worst", [])[: res["settings"]["worst_md"]]:
            fmt = ", ".join
            lines.append(
                f"- {c['planner']} / {c['body']} / {c['goals']} row {w['row']}: error {w['error']:.2e} "
                f"(own {w['own_residual']:.1e}); goal ({fmt(f'{x:.6g}' for x in w['goal'])}), start "
                f"({fmt(f'{x:.6g}' for x in w['start'])}), v ({fmt(f'{x:.10g}' for x in w['velocity'])}), "
                f"offset ({fmt(f'{x:.1e}' for x in w['offset'])})"
            )
    if res.get("validation"):
        lines += [
            "",
            "## The checker's own accuracy",
            "",
            "Friction: max |difference| of force / (mu g m) and torque / (mu g m L) from the adaptive "
            "`centred_reference` at the COM, inside, 1e-3 either side of edges, off a vertex and beyond; "
            "near/far: the centred rule against the body-fixed Gauss cloud at 1.5-5 radii. Final poses: "
            "max |difference| against rtol 1e-13 and against slidejax.simulate (rtol 1e-12, Tsit5).",
            "",
            "| body | friction vs adaptive | near vs far rule | velocity | vs rtol 1e-13 | vs slidejax | s |",
            "|---|---:|---|---|---:|---:|---:|",
        ]
        for name, v in res["validation"].items():
            far = ", ".join(f"{k}: {x:.0e}" for k, x in v["near_vs_far_rule"].items())
            for k, (label, r) in enumerate(v["velocities"].items()):
                head = (name, f"{max(v['friction_vs_adaptive']):.1e}", far) if k == 0 else ("", "", "")
                lines.append(
                    f"| {' | '.join(head)} | {label} {tuple(r['velocity'])} | {r['vs_rtol_1e13']:.1e} "
                    f"| {r['vs_slidejax']:.1e} | {r['sim_s']:.2f} |"
                )
    lines += ["", f"Total time {res['total_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000, help="goals per cell for plan_batch")
    p.add_argument("--plan-n", type=int, default=100, help="goals per cell for the vmapped plan")
    p.add_argument("--check", type=int, default=700, help="converged rows re-simulated per cell")
    p.add_argument("--check-smooth", type=int, default=100, help="the same for the smooth body")
    p.add_argument("--bodies", nargs="+", default=list(BODIES), choices=BODIES)
    p.add_argument("--goals", nargs="+", default=list(DISTRIBUTIONS), choices=DISTRIBUTIONS)
    p.add_argument("--planners", nargs="+", default=list(PLANNERS), choices=PLANNERS)
    p.add_argument("--workers", type=int, default=2, help="re-simulation processes")
    p.add_argument("--rtol", type=float, default=1e-11, help="the re-simulation's rtol")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--worst", type=int, default=10, help="worst rows kept per cell (3 in the .md)")
    p.add_argument("--no-validate", action="store_true", help="skip the checker's own accuracy")
    p.add_argument("--validate-only", action="store_true", help="only the checker's own accuracy")
    p.add_argument("--quick", action="store_true", help="smoke run: N 200, plan-n 20, check 50 / 10")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = p.parse_args(argv)
    if a.quick:
        a.n, a.plan_n = min(a.n, 200), min(a.plan_n, 20)
        a.check, a.check_smooth = min(a.check, 50), min(a.check_smooth, 10)
    start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - start:6.0f} s] {msg}", flush=True)

    res = dict(
        date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        commit=commit(),
        machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"jax {jax.__version__} on {jax.devices()[0].platform}",
        load_start=list(os.getloadavg()),
        uptime_start=uptime(),
        settings=dict(vars(a), out=str(a.out), method="DOP853", tol=TOL, worst_md=3),
        cells=[],
    )
    if not a.no_validate or a.validate_only:
        res["validation"] = validate(log)
    rng = np.random.default_rng(a.seed)
    tasks, owners = [], []
    for name in [] if a.validate_only else a.bodies:
        body = make_body(name)
        cap, compiled = (a.check_smooth if name in SMOOTH else a.check), {}
        if "plan_batch" in a.planners:  # compile its programs (waves included) once per body
            t = time.perf_counter()
            sj.plan_batch(body, *make_goals("benchmark", min(a.n, 600), np.random.default_rng(99)))
            log(f"{name}: plan_batch warm-up {time.perf_counter() - t:.1f} s")
        for kind in a.goals:
            for planner in a.planners:
                n = a.n if planner == "plan_batch" else a.plan_n
                goals, starts = make_goals(kind, n, rng)
                out, wall, compile_s = plan_cell(planner, body, goals, starts, compiled)
                conv = np.flatnonzero(out.converged)
                pick = np.sort(rng.choice(conv, size=min(cap, conv.size), replace=False))
                cell = dict(planner=planner, body=name, goals=kind, n=n, plans_per_s=n / wall, wall_s=wall)
                cell["compile_s"] = compile_s
                res["cells"].append(cell)
                owners.append((cell, out, goals, starts, pick))
                tasks += [(name, out.velocity[i], goals[i], starts[i]) for i in pick]
                log(f"{planner} {name} {kind}: {n / wall:.0f} plans/s, converged {conv.size / n:.4f}")
    if tasks:
        log(f"re-simulating {len(tasks)} rows on {a.workers} processes")
        t = time.perf_counter()
        names = sorted({tk[0] for tk in tasks})
        with get_context("spawn").Pool(a.workers, _init, (names, a.rtol)) as pool:
            results = pool.map(_check, tasks, chunksize=4)
        res["check_s"] = time.perf_counter() - t
        k = 0
        for cell, out, goals, starts, pick in owners:
            summarise(cell, out, goals, starts, pick, results[k : k + len(pick)], a.worst)
            k += len(pick)
            if cell["checked"]:
                log(
                    f"{cell['planner']} {cell['body']} {cell['goals']}: {cell['within']}/{cell['checked']} "
                    f"landed, max {cell['max_error']:.2e}"
                )
    res.update(load_end=list(os.getloadavg()), uptime_end=uptime(), total_s=time.perf_counter() - start)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "landing_check.json").write_text(json.dumps(res, indent=1))
    (a.out / "landing_check.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
