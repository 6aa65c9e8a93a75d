"""slidejax against Drake's hydroelastic contact, for bodies with thickness (com_height).

Drake (`pip install "slidejax[crosscheck]"`) is the independent simulator: each body is a
rigid hydroelastic prism mesh, its contact face cut by a 1 cm square grid (a 0.2 x 0.1 m
box: 20 x 10 squares, 400 triangles), on a compliant hydroelastic half-space (modulus
1e7 Pa, slab 0.1 m, Hunt-Crossley dissipation 1 s/m), TAMSI at dt 1e-4, stiction tolerance
1e-4 m/s (`drake_model.SETTINGS`). The COM is `com_height` above the contact face; the prism
is max(2 h, 1 cm) thick.

Bodies: the paper's four (`slidejax/examples/*.toml`), a disk (radius 0.08 m) and a
non-convex L (0.2 x 0.16 m, 6 cm arms), rho 200 kg/m^2, mu 0.5, g 9.8; COM heights 0, 5 and
10 mm. Launches per body (seed 0): straight (0.3-0.8 m/s, w = 0), spinning (4-10 rad/s,
under 5 cm/s) and mixed (0.2-0.6 m/s, 2-8 rad/s). Each launch is replayed by slidejax.simulate
with the body's com_height ("with") and without it ("planar"); the table gives the largest
final-pose and stop-time differences from Drake. At the largest height, plans made by
slidejax.plan with and without com_height are replayed in Drake.

Writes <out>/drake_crosscheck.{json,md} (default benchmarks/results), after every body and
height, so that a partial run is reported.

    python benchmarks/drake_crosscheck.py [--quick] [--bodies rectangle,disk] [--heights 0,5,10]
        [--launches 20] [--plans 2] [--out DIR] [--merge]
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

import slidejax as sj
from slidejax._cli._io import example_path, load_body

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from provenance import commit, uptime  # noqa: E402

L_SHAPE = [(0, 0), (0.2, 0), (0.2, 0.06), (0.06, 0.06), (0.06, 0.16), (0, 0.16)]
BODIES = ("rectangle", "triangle", "L", "disk", "pentagon", "uneven_rectangle")
GOALS = ((0.06, 0.02, 0.4), (-0.03, 0.05, -0.6))  # plans replayed in Drake (m, m, rad)


def make_body(name: str, com_height: float = 0.0):
    if name == "disk":
        return sj.Body.disk(0.08, density=200.0, mu=0.5, g=9.8, com_height=com_height)
    if name == "L":
        return sj.Body.polygon(L_SHAPE, 200.0, 0.5, 9.8, com_height=com_height)
    body = load_body(example_path(name))
    return body.replace(com_height=com_height) if com_height else body


def launches(n: int, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """n launches, a third each straight, spinning and mixed (the first of each come first)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        kind = ("straight", "spinning", "mixed")[k % 3]
        phi, sign = rng.uniform(0, 2 * np.pi), rng.choice([-1.0, 1.0])
        speed, w = {
            "straight": (rng.uniform(0.3, 0.8), 0.0),
            "spinning": (rng.uniform(0.0, 0.05), sign * rng.uniform(4.0, 10.0)),
            "mixed": (rng.uniform(0.2, 0.6), sign * rng.uniform(2.0, 8.0)),
        }[kind]
        out.append((kind, np.array([speed * np.cos(phi), speed * np.sin(phi), w])))
    return out


def _angle(a, b) -> float:
    return float((a - b + np.pi) % (2 * np.pi) - np.pi)


def _miss(pose, ref) -> tuple[float, float]:
    """Position (mm) and angle (mrad) differences."""
    return 1e3 * float(np.hypot(pose[0] - ref[0], pose[1] - ref[1])), 1e3 * abs(_angle(pose[2], ref[2]))


def cell(name: str, h_mm: float, n_launch: int, n_plans: int, largest: bool) -> dict:
    import drake_model as dm

    h = 1e-3 * h_mm
    thick, planar = make_body(name, h), make_body(name)
    t0 = time.perf_counter()
    model = dm.build(planar, h)
    build_s = time.perf_counter() - t0
    rows = []
    for kind, v in launches(n_launch):
        t0 = time.perf_counter()
        pose, t_stop = model.launch(v, t_max=2.0)
        drake_s = time.perf_counter() - t0
        row = dict(
            kind=kind,
            velocity=v.tolist(),
            drake_pose=pose.tolist(),
            drake_stop=t_stop,
            drake_s=drake_s,
            drake_slowest_ms=model.slowest,  # (simulated t, wall s per simulated ms)
            drake_creep_s=model.creep_s,
        )
        for label, body in (("with", thick), ("planar", planar)):
            tr = sj.simulate(body, v)
            mm, mrad = _miss(pose, np.asarray(tr.final_pose))
            row[label] = dict(
                pose=np.asarray(tr.final_pose).tolist(),
                stop=float(tr.stop_time),
                status=int(tr.status),
                mm=mm,
                mrad=mrad,
                ms=1e3 * abs(t_stop - float(tr.stop_time)),
            )
        rows.append(row)
        print(
            f"  {name} h={h_mm:g} mm {kind:8s} with {row['with']['mm']:.3f} mm {row['with']['mrad']:.2f} mrad"
            f" | planar {row['planar']['mm']:.3f} mm {row['planar']['mrad']:.2f} mrad  ({drake_s:.1f} s)",
            flush=True,
        )
    plans = []
    if largest:
        for goal in GOALS[:n_plans]:
            for label, body in (("with", thick), ("planar", planar)):
                p = sj.plan(body, goal)
                path: list = []
                pose, t_stop = model.launch(np.asarray(p.velocity), t_max=2.0, path=path)
                mm, mrad = _miss(pose, goal)
                plans.append(
                    dict(
                        goal=list(goal),
                        planned_with=label,
                        velocity=np.asarray(p.velocity).tolist(),
                        converged=bool(p.converged),
                        drake_pose=pose.tolist(),
                        mm=mm,
                        mrad=mrad,
                        drake_path=np.asarray(path)[::5].tolist(),
                    )
                )
    return dict(
        body=name, com_height_mm=h_mm, triangles=model.triangles, build_s=build_s, launches=rows, plans=plans
    )


def summary(c: dict) -> dict:
    out = {}
    for label in ("with", "planar"):
        r = [row[label] for row in c["launches"]]
        out[label] = {k: max(x[k] for x in r) for k in ("mm", "mrad", "ms")}
    return out


def write(results: dict, out: Path):
    out.mkdir(parents=True, exist_ok=True)
    (out / "drake_crosscheck.json").write_text(json.dumps(results, indent=1))
    lines = [
        "# slidejax against Drake (hydroelastic), bodies with thickness",
        "",
        f"commit {results['commit']}, {results['date']}, Drake {results['drake']}; `{results['uptime']}`",
        "",
        f"Run: `{results['command']}`. Drake settings: {results['settings']}.",
        "",
        *[
            f"- earlier run at {r['commit']}, {r['date']}: `{r['command']}`; `{r['uptime']}`"
            for r in results.get("runs", [])[:-1]
        ],
        *([""] if len(results.get("runs", [])) > 1 else []),
        "Largest differences from Drake over each cell's launches: final position (mm), angle (mrad), "
        "stop time (ms), slidejax with `com_height` and planar (com_height 0).",
        "",
        "| body | COM height (mm) | mesh triangles | launches | with: mm | mrad | ms "
        "| planar: mm | mrad | ms | planar / with (mm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = {name: k for k, name in enumerate(BODIES)}
    cells = sorted(results["cells"], key=lambda c: (order.get(c["body"], len(order)), c["com_height_mm"]))
    for c in cells:
        s = summary(c)
        w, p = s["with"], s["planar"]
        ratio = p["mm"] / w["mm"] if w["mm"] > 0 else math.inf
        lines.append(
            f"| {c['body']} | {c['com_height_mm']:g} | {c['triangles']} | {len(c['launches'])} "
            f"| {w['mm']:.3f} | {w['mrad']:.2f} | {w['ms']:.3f} "
            f"| {p['mm']:.3f} | {p['mrad']:.2f} | {p['ms']:.3f} | {ratio:.1f} |"
        )
    plans = [(c["body"], c["com_height_mm"], p) for c in cells for p in c["plans"]]
    if plans:
        lines += [
            "",
            "Plans replayed in Drake: landing miss from the goal.",
            "",
            "| body | COM height (mm) | goal | planned | converged | miss (mm) | miss (mrad) |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, h, p in plans:
            lines.append(
                f"| {name} | {h:g} | {tuple(p['goal'])} | {p['planned_with']} | {p['converged']} | "
                f"{p['mm']:.3f} | {p['mrad']:.2f} |"
            )
    times = [row["drake_s"] for c in results["cells"] for row in c["launches"]]
    if times:
        lines += ["", f"One Drake launch: median {np.median(times):.1f} s, max {max(times):.1f} s (wall)."]
    (out / "drake_crosscheck.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 launches per cell, one plan, rectangle only")
    ap.add_argument("--bodies", default=",".join(BODIES))
    ap.add_argument("--heights", default="0,5,10", help="COM heights in mm")
    ap.add_argument("--launches", type=int, default=20)
    ap.add_argument("--plans", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument(
        "--merge",
        action="store_true",
        help="keep the cells already in <out>/drake_crosscheck.json (a cell run again replaces its old one)",
    )
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import drake_model as dm

    bodies = ["rectangle"] if a.quick else a.bodies.split(",")
    n_launch, n_plans = (3, 1) if a.quick else (a.launches, a.plans)
    heights = [float(x) for x in a.heights.split(",")]
    results = dict(
        commit=commit(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        uptime=uptime(),
        drake=importlib.metadata.version("drake"),
        settings=dm.SETTINGS,
        command="python benchmarks/drake_crosscheck.py " + " ".join(sys.argv[1:] if argv is None else argv),
        cells=[],
    )
    old = Path(a.out) / "drake_crosscheck.json"
    if a.merge and old.exists():
        results = merged(json.loads(old.read_text()), results)
    for name in bodies:
        for h_mm in heights:
            new = dict(cell(name, h_mm, n_launch, n_plans, h_mm == max(heights)), commit=results["commit"])
            keep = [c for c in results["cells"] if (c["body"], c["com_height_mm"]) != (name, h_mm)]
            results["cells"] = keep + [new]
            results["uptime_end"] = uptime()
            write(results, Path(a.out))


def merged(old: dict, new: dict) -> dict:
    """`new`'s header over `old`'s cells, each old cell tagged with the commit it was run at;
    the runs (command, commit, date, load) listed one after the other."""
    runs = old.get("runs") or [{k: old[k] for k in ("command", "commit", "date", "uptime")}]
    cells = [dict(c, commit=c.get("commit", old["commit"])) for c in old["cells"]]
    run = {k: new[k] for k in ("command", "commit", "date", "uptime")}
    return dict(new, cells=cells, runs=[*runs, run])


if __name__ == "__main__":
    main()
