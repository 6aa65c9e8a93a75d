"""Broyden (paper Alg. 2) against exact-Jacobian Newton and FD Newton (Alg. 1), event vs tpbv.

For every solver x formulation: the paper's four examples (the paper's guesses; the
triangle from the automatic guess), and random goals (distance 0.05-3 m, any direction,
rotation -3..3 rad) on the triangle and the pentagon, started from the automatic guess and
from the converged answer perturbed by 10 %, 30 % and 60 % (relative, random sign per
component). Reports success rates, mean iterations, mean initial-value problems
(`Plan.ode_solves`, the automatic guess's own solves included), compiled wall time per plan
(one goal per call, and a vmapped batch), and residual-vs-iteration plots of the examples.

    .venv/bin/python benchmarks/broyden_vs_exact.py [--goals 20] [--batch 20] [--single 5] [--basin 11]

Writes benchmarks/results/broyden_vs_exact.{md,json,png}; the notebook
notebooks/02_broyden_vs_exact.ipynb plots the JSON (histories, costs, basins of attraction).
The defaults fit in 10 minutes on a busy 2-core machine, where 16 compilations take about
half of that; `--goals 1000 --batch 1000 --basin 15` is the full-size run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import slidejax as sj
from slidejax._cli._reproduce import pad_nodes
from slidejax._plan._planner import _plan, _resolve_method, initial_guess
from slidejax._solver._residuals import Tolerance

sys.path.insert(0, str(Path(__file__).parent))
from provenance import commit, uptime  # noqa: E402

MU, G, RHO = 0.5, 9.8, 200.0
A = np.pi / 6
SHAPES = {
    "triangle": [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(A), 0.17 * np.sin(A))],
    "rectangle": [(0.0, 0.0), (0.2, 0.0), (0.2, 0.1), (0.0, 0.1)],
    "pentagon": [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)],
}
UNEVEN = [
    ([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)], 100.0),
    ([(0.1, 0), (0.2, 0), (0.2, 0.1), (0.1, 0.1)], 200.0),
]
# name: (goal, paper's guess or None for ours, paper's answer)
EXAMPLES = {
    "triangle": ((1.5, 2.0, 1.0), None, (2.9686, 3.9595, 1.7257)),
    "rectangle": ((1.5, 2.0, 1.0), (3.2, 2.3, 2.8), (2.88, 1.9, 2.77)),
    "pentagon": ((1.8, 0.9, 2.0), (4.5, 2.5, 3.5), (3.97, 1.98, 3.18)),
    "uneven": ((1.8, 1.0, 2.0), (4.5, 2.5, 3.5), (3.93, 2.19, 3.46)),
}
METHODS = ["newton", "broyden", "broyden_exact", "fd_newton"]
FORMULATIONS = ["event", "tpbv"]
PERTURB = [0.1, 0.3, 0.6]
RANDOM_SHAPES = ["triangle", "pentagon"]
ROUNDS = 2  # initial_guess's simulations, added to ode_solves for automatic-guess runs


def paper_bodies(g=G):
    bodies = {k: sj.Body.polygon(v, RHO, MU, g) for k, v in SHAPES.items()}
    bodies["uneven"] = sj.Body.regions(UNEVEN, MU, g)
    return bodies


def common_structure(bodies):
    """Copies of the bodies that share one pytree structure, so that one compiled planner
    serves all four: each node cloud is padded with massless nodes at the COM, which add no
    force or torque (`pad_nodes`; checked here on one velocity)."""
    n = max(b.nodes.shape[0] for b in bodies.values())
    out = {name: pad_nodes(b, n) for name, b in bodies.items()}
    v, th = jnp.array([0.7, -0.3, 4.0]), 0.4
    for name, b in bodies.items():
        assert np.allclose(sj.friction(b, v, th), sj.friction(out[name], v, th), rtol=1e-12, atol=1e-12)
    return out


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def random_goals(n, rng):
    d = rng.uniform(0.05, 3.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([d * np.cos(a), d * np.sin(a), rng.uniform(-3.0, 3.0, n)], axis=1)


def planner(method, formulation, body, goal, guess, batch):
    """Ahead-of-time compiled planners, (one goal per call, a vmapped batch), and the
    seconds their compilation took."""

    def one(body, goal, guess):
        solver = _resolve_method(method)
        return _plan(
            body, goal, jnp.zeros(3), guess, solver, formulation, Tolerance(), 40, sj.SolverSettings()
        )

    t = time.perf_counter()
    single = jax.jit(one).lower(body, goal, guess).compile()
    rows = lambda x: jnp.repeat(x[None], batch, 0)  # noqa: E731
    batched = jax.jit(jax.vmap(one)).lower(jax.tree.map(rows, body), rows(goal), rows(guess)).compile()
    return single, batched, time.perf_counter() - t


def summarise(p, extra_solves=0):
    ok = np.asarray(p.converged)
    it, solves = np.asarray(p.iterations), np.asarray(p.ode_solves) + extra_solves
    mean = lambda x: float(np.mean(x[ok])) if ok.any() else float("nan")  # noqa: E731
    return {
        "success": float(ok.mean()),
        "iterations": mean(it),
        "ode_solves": mean(solves),
        "n": int(ok.size),
    }


def by_shape(p, which, extra_solves=0):
    return {s: summarise(jax.tree.map(lambda x: x[which == s], p), extra_solves) for s in RANDOM_SHAPES}


def run_single(fn, bodies, goals, guesses):
    """One goal per call: stacked plans and the mean wall time per call."""
    out, t = [], time.perf_counter()
    for b, g, s in zip(bodies, goals, guesses):
        out.append(jax.block_until_ready(fn(b, jnp.asarray(g), jnp.asarray(s))))
    return stack(out), (time.perf_counter() - t) / max(len(out), 1)


def run_batched(fn, bodies, goals, guesses, batch):
    """Chunks of `batch` rows (the last padded with copies): stacked plans, time per plan."""
    out, t = [], time.perf_counter()
    for i in range(0, len(goals), batch):
        idx = np.minimum(np.arange(i, i + batch), len(goals) - 1)
        p = fn(stack([bodies[j] for j in idx]), jnp.asarray(goals[idx]), jnp.asarray(guesses[idx]))
        out.append(jax.tree.map(lambda x: x[: min(batch, len(goals) - i)], jax.block_until_ready(p)))
    return jax.tree.map(lambda *x: jnp.concatenate(x), *out), (time.perf_counter() - t) / len(goals)


def example_guesses(real):
    """Each example's starting unknowns (Xd0, Yd0, w0, T_f) and the solves it took."""
    out = {}
    for name, (goal, guess, _) in EXAMPLES.items():
        if guess is None:
            v, t, _ = initial_guess(real[name], jnp.asarray(goal))
            out[name] = (np.append(np.asarray(v), float(t)), ROUNDS)
        else:  # the paper gives no T_f: that of the guess's own simulation, one more solve
            out[name] = (np.append(guess, float(sj.simulate(real[name], guess).stop_time)), 1)
    return out


def solve_examples(single, bodies, guesses):
    out = {}
    for name, (goal, _, _) in EXAMPLES.items():
        guess, extra = guesses[name]
        p = single(bodies[name], jnp.asarray(goal, dtype=float), jnp.asarray(guess))
        k = int(p.iterations)
        out[name] = {
            "velocity": np.asarray(p.velocity).tolist(),
            "stop_time": float(p.stop_time),
            "converged": bool(p.converged),
            "iterations": k,
            "ode_solves": int(p.ode_solves) + extra,
            "history": np.asarray(p.history)[: k + 1].tolist(),
        }
    return out


def full_size_minutes(meta, results):
    """Compilation once, plus everything that scales with the number of goals, at 1000."""
    compile_s = sum(r["compile_s"] for r in results.values())
    return (compile_s + (meta["wall_s"] - compile_s) * 1000 / meta["goals_per_shape"]) / 60


def _pct(r):
    return "/".join(f"{100 * r[s]['success']:.0f}" for s in RANDOM_SHAPES)


def markdown(meta, results):
    n = meta["goals_per_shape"]
    lines = [
        "# Broyden vs exact-Jacobian Newton (and FD Newton), event vs tpbv",
        "",
        f"Generated by `benchmarks/broyden_vs_exact.py --goals {n} --batch {meta['batch']} "
        f"--single {meta['single']} --basin {meta['basin']}` in {meta['wall_s']:.0f} s "
        f"on {meta['device']} ({meta['cpus']} cores), "
        f"mu = {MU}, rho = {RHO} kg/m^2, tolerance 1e-6 m / rad, at most 40 iterations. "
        f"Commit {meta['commit']}; load average {meta['load'][0]:.1f} before, {meta['load'][1]:.1f} after "
        f"(`uptime`: {meta['uptime']}). `ode solves` count the certifying check's simulations too.",
        "",
        f"Random goals: {n} per shape ({', '.join(RANDOM_SHAPES)}), distance 0.05-3 m, any direction, "
        f"rotation -3..3 rad. The brief asks for 1000 per shape; on this machine that would take about "
        f"{full_size_minutes(meta, results):.0f} minutes (`--goals 1000 --batch 1000`), so the default "
        "run is smaller, to finish in 10 minutes.",
        "",
        "## Paper examples (g = 9.8; the triangle from the automatic guess, the others from the paper's)",
        "",
        "| example | method/formulation | velocity (Xd0, Yd0, w0) | iterations | ode solves | converged |",
        "|---|---|---|---|---|---|",
    ]
    for name, (_, _, paper) in EXAMPLES.items():
        lines.append(f"| {name} | paper | ({paper[0]}, {paper[1]}, {paper[2]}) | | | |")
        for key, r in results.items():
            e = r["examples"]["9.8"][name]
            v = ", ".join(f"{x:.4f}" for x in e["velocity"])
            lines.append(
                f"| {name} | {key} | ({v}) | {e['iterations']} | {e['ode_solves']} | {e['converged']} |"
            )
    lines += [
        "",
        "With g = 9.81 (Newton, event):",
        "",
        "| example | velocity | iterations | ode solves |",
        "|---|---|---|---|",
    ]
    for name in EXAMPLES:
        e = results["newton/event"]["examples"]["9.81"][name]
        v = ", ".join(f"{x:.4f}" for x in e["velocity"])
        lines.append(f"| {name} | ({v}) | {e['iterations']} | {e['ode_solves']} |")
    lines += [
        "",
        "## Random goals",
        "",
        "Success in % (triangle/pentagon) from the automatic guess and from the converged answer "
        "perturbed by 10/30/60 % (relative, random sign per component); mean iterations and "
        "initial-value problems over converged plans from the automatic guess (its 2 solves "
        "included); compiled wall time per plan, one goal per call and in vmapped batches of "
        f"{meta['batch']} (fastest of 3 rounds, interleaved over the solvers); compilation time of both.",
        "",
        "| method/formulation | auto | 10 % | 30 % | 60 % | iterations | ode solves | ms/plan single "
        "| ms/plan batched | compile s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, r in results.items():
        a = r["auto"]
        it = np.mean([a[s]["iterations"] for s in RANDOM_SHAPES])
        so = np.mean([a[s]["ode_solves"] for s in RANDOM_SHAPES])
        lines.append(
            f"| {key} | {_pct(a)} | {_pct(r['perturbed_10'])} | {_pct(r['perturbed_30'])} | "
            f"{_pct(r['perturbed_60'])} | {it:.2f} | {so:.1f} | {1e3 * r['time_single_s']:.0f} | "
            f"{1e3 * r['time_batched_s']:.0f} | {r['compile_s']:.0f} |"
        )
    basins = [(k, r["basin"]) for k, r in results.items() if "basin" in r]
    if basins:
        b = basins[0][1]
        lines += [
            "",
            f"Basins of attraction, triangle example, {len(b['scales'])} x {len(b['spins'])} guesses: the "
            "answer's speed scaled by 1/16..16 and its spin replaced by -8..8 times its own "
            "(plotted in notebooks/02_broyden_vs_exact.ipynb):",
            "",
        ]
        for key, b in basins:
            c, it = np.asarray(b["converged"], bool), np.asarray(b["iterations"])
            conv = f"{100 * c.mean():.0f} % converge"
            lines.append(f"- {key}: {conv}, mean {it[c].mean():.1f} / max {it[c].max()} iterations")
    return "\n".join(lines) + "\n"


def plot(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(EXAMPLES), figsize=(4 * len(EXAMPLES), 3.4), sharey=True)
    for ax, name in zip(axes, EXAMPLES):
        for key, r in results.items():
            h = np.maximum(np.asarray(r["examples"]["9.8"][name]["history"]), 1e-12)
            ax.semilogy(np.arange(len(h)), h, "o-" if key.endswith("event") else "s--", ms=3, label=key)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.set_title(name)
        ax.set_xlabel("iteration")
    axes[0].set_ylabel("max |residual| / tolerance")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def basin(single, body, goal, answer, n):
    """Converged? and iterations from an n x n grid of guesses: the answer's speed scaled by
    1/16..16 (log-spaced, stop time alike) and its spin replaced by -8..8 times its own."""
    scales, spins = np.geomspace(1 / 16, 16.0, n), np.linspace(-8.0, 8.0, n)
    guesses = [np.r_[k * answer[:2], f * answer[2], k * answer[3]] for f in spins for k in scales]
    p, _ = run_single(single, [body] * len(guesses), [goal] * len(guesses), guesses)
    shape = (n, n)  # rows: spin factor, columns: speed scale
    return {
        "scales": scales.tolist(),
        "spins": spins.tolist(),
        "converged": np.asarray(p.converged).reshape(shape).astype(int).tolist(),
        "iterations": np.asarray(p.iterations).reshape(shape).tolist(),
    }


def timings(compiled, rb, goals, auto, args, repeats=3):
    """Wall time per plan, one goal per call and vmapped, round-robin over the solvers and
    the fastest of `repeats` rounds, so that a busy machine's drift hits all of them alike."""
    m, best = min(args.single, len(goals)), {}
    idx = np.arange(min(args.batch, len(goals)))
    for _ in range(repeats):
        for key, (single, batched) in compiled.items():
            _, t1 = run_single(single, rb[:m], goals[:m], auto[:m])
            _, t2 = run_batched(batched, [rb[i] for i in idx], goals[idx], auto[idx], args.batch)
            old = best.get(key, (np.inf, np.inf))
            best[key] = (min(old[0], t1), min(old[1], t2))
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--goals", type=int, default=20, help="random goals per shape")
    ap.add_argument("--batch", type=int, default=20, help="rows per vmapped call")
    ap.add_argument("--single", type=int, default=5, help="goals timed one per call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--basin", type=int, default=11, help="basin grid size (triangle example)")
    ap.add_argument("--basin-methods", default="newton/event,broyden/event", help="comma-separated")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset")
    ap.add_argument("--formulations", default=",".join(FORMULATIONS), help="comma-separated subset")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    args = ap.parse_args(argv)
    t_start, load_before = time.perf_counter(), os.getloadavg()[0]
    rng = np.random.default_rng(args.seed)
    real = paper_bodies()
    bodies, bodies_981 = common_structure(real), common_structure(paper_bodies(9.81))
    ex_guess = example_guesses(real)

    # Random goals of both shapes in one list; automatic guesses through one compiled call.
    goals = np.concatenate([random_goals(args.goals, rng) for _ in RANDOM_SHAPES])
    which = np.repeat(RANDOM_SHAPES, args.goals)
    rb = [bodies[k] for k in which]
    v0, t0 = jax.jit(jax.vmap(lambda b, g: initial_guess(b, g)[:2]))(stack(rb), jnp.asarray(goals))
    auto = np.concatenate([np.asarray(v0), np.asarray(t0)[:, None]], axis=1)
    signs = rng.choice([-1.0, 1.0], size=(len(PERTURB), len(goals), 4))

    results, compiled, reference = {}, {}, None
    for formulation in args.formulations.split(","):
        for method in args.methods.split(","):
            key = f"{method}/{formulation}"
            print(f"[{time.perf_counter() - t_start:5.0f} s] {key}", flush=True)
            single, batched, t_compile = planner(method, formulation, rb[0], goals[0], auto[0], args.batch)
            compiled[key] = (single, batched)
            r = {"compile_s": t_compile}
            r["examples"] = {"9.8": solve_examples(single, bodies, ex_guess)}
            r["examples"]["9.81"] = solve_examples(single, bodies_981, ex_guess)
            p_auto, _ = run_batched(batched, rb, goals, auto, args.batch)
            r["auto"] = by_shape(p_auto, which, ROUNDS)
            if reference is None:  # Newton/event from the automatic guess gives the answers
                ok = np.asarray(p_auto.converged)
                reference = np.c_[np.asarray(p_auto.velocity), np.asarray(p_auto.stop_time)]
            for j, frac in enumerate(PERTURB):
                start = reference * (1.0 + frac * signs[j])
                pp, _ = run_single(single, [b for b, o in zip(rb, ok) if o], goals[ok], start[ok])
                r[f"perturbed_{round(frac * 100)}"] = by_shape(pp, which[ok])
            if key in args.basin_methods.split(",") and args.basin > 0:
                ans = results.get("newton/event", r)["examples"]["9.8"]["triangle"]
                answer = np.r_[ans["velocity"], ans["stop_time"]]
                goal = np.asarray(EXAMPLES["triangle"][0], dtype=float)
                r["basin"] = basin(single, bodies["triangle"], goal, answer, args.basin)
            results[key] = r
    print(f"[{time.perf_counter() - t_start:5.0f} s] timing", flush=True)
    for key, (t1, t2) in timings(compiled, rb, goals, auto, args).items():
        results[key]["time_single_s"], results[key]["time_batched_s"] = t1, t2
    meta = {
        "goals_per_shape": args.goals,
        "batch": args.batch,
        "single": args.single,
        "basin": args.basin,
        "seed": args.seed,
        "mu": MU,
        "rho": RHO,
        "device": str(jax.devices()[0]),
        "cpus": os.cpu_count(),
        "wall_s": time.perf_counter() - t_start,
        "commit": commit(),
        "load": [load_before, os.getloadavg()[0]],
        "uptime": uptime(),
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "broyden_vs_exact.json"), "w") as f:
        json.dump({"meta": meta, "results": results}, f, indent=1)
    with open(os.path.join(args.out, "broyden_vs_exact.md"), "w") as f:
        f.write(markdown(meta, results))
    plot(os.path.join(args.out, "broyden_vs_exact.png"), results)
    print(f"done in {meta['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
