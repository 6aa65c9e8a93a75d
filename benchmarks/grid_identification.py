"""Identify a 3 x 3 density grid and mu from slides: trajectories against rest poses only.

The truth: a 0.2 m square, nine cells of 120-300 kg/m^2, mu = 0.5, exact friction
(`EdgeIntegrals`). K slides with spin, observed in the as-given frame at 50 Hz. For the same
trials: the identifiability at the truth (rank, condition, smallest singular value of J) of
rest poses and of trajectories; a noise-free fit of each from densities 20 % off and mu = 0.45;
and R fits with fresh 2 mm / 0.01 rad Gaussian noise on every observed pose, reporting the
spread (RMS over repeats) of the relative errors of mu and of each cell's density beside the
spread predicted from sigma^2 (J^T J)^-1.

    .venv/bin/python benchmarks/grid_identification.py [--trials 5] [--repeats 8]

Writes benchmarks/results/grid_identification.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax.numpy as jnp
import numpy as np

import slidejax as sj

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from provenance import commit, uptime  # noqa: E402

HERE = pathlib.Path(__file__).parent
RHO = np.array([[120.0, 200.0, 160.0], [260.0, 180.0, 300.0], [140.0, 220.0, 240.0]])
SIGMA = np.array([0.002, 0.002, 0.01])
PARAMS = ("mu", "region_density")


def errors(fit):
    rho = np.asarray(fit.body.region_density) / RHO.ravel() - 1.0
    return float(fit.body.mu) / 0.5 - 1.0, rho


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--name", default="grid_identification", help="results file stem")
    args = parser.parse_args()
    truth = sj.Body.grid((0.2, 0.2), 3, 3, RHO, 0.5, 9.8, friction=sj.EdgeIntegrals(fallback_order=3))
    rng = np.random.default_rng(1)
    k = args.trials
    velocities = np.c_[rng.uniform(0.5, 1.5, k), rng.uniform(-0.5, 0.5, k), rng.uniform(-12.0, 12.0, k)]
    times = np.arange(0.0, 0.4, 0.02)
    ev = dict(params=PARAMS, steps=0, refine=False, frame="as_given")
    poses = np.asarray(sj.identify(truth, velocities, [(times, np.zeros((len(times), 3)))] * k, **ev).poses)
    observe = {"trajectories": lambda p: [(times, x) for x in p], "rest poses": lambda p: p[:, -1]}
    guess = truth.replace(
        mu=0.45, region_density=jnp.asarray(RHO.ravel() * np.exp(rng.uniform(-0.2, 0.2, 9)))
    )
    fit_args = dict(params=PARAMS, steps=0, refine_steps=40, frame="as_given", mass=float(truth.mass))
    out = {"meta": {"trials": k, "repeats": args.repeats, "uptime": uptime(), "commit": commit()}}
    for name, obs in observe.items():
        at_truth = sj.identify(truth, velocities, obs(poses), **ev).identifiability
        clean = sj.identify(guess, velocities, obs(poses), **fit_args)
        mu_e, rho_e = errors(clean)
        noisy, predicted = [], []
        for _ in range(args.repeats):
            fit = sj.identify(
                guess, velocities, obs(poses + rng.normal(size=poses.shape) * SIGMA), **fit_args
            )
            noisy.append(np.concatenate([[errors(fit)[0]], errors(fit)[1]]))
            predicted.append(np.asarray(fit.identifiability.standard_error))
        noisy = np.array(noisy)
        out[name] = {
            "rank": at_truth.rank,
            "condition": at_truth.condition,
            "singular_values": np.asarray(at_truth.singular_values).tolist(),
            "noise_free_mu_error": mu_e,
            "noise_free_max_density_error": float(np.abs(rho_e).max()),
            "noisy_rms_mu_error": float(np.sqrt(np.mean(noisy[:, 0] ** 2))),
            "noisy_rms_density_error": np.sqrt(np.mean(noisy[:, 1:] ** 2, axis=0)).tolist(),
            "predicted_std_log_params": np.median(predicted, axis=0).tolist(),
        }
        print(name, json.dumps(out[name])[:300], flush=True)
    res = HERE / "results"
    res.mkdir(exist_ok=True)
    (res / f"{args.name}.json").write_text(json.dumps(out, indent=1))
    lines = [
        "# 3 x 3 grid and mu from slides: trajectories vs rest poses",
        "",
        f"{k} slides, as-given frame, 50 Hz; noise 2 mm / 0.01 rad on every pose, {args.repeats} repeats. "
        f"Commit {out['meta']['commit']}. Load: `{out['meta']['uptime']}`.",
        "",
        "| observations | rank | cond(J) | smallest sv | noise-free mu err | noise-free max density err "
        "| noisy RMS mu err | noisy RMS density err (mean over cells) "
        "| predicted std (log mu, mean log ratio) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in observe:
        r = out[name]
        p = r["predicted_std_log_params"]
        lines.append(
            f"| {name} | {r['rank']} | {r['condition']:.3g} | {r['singular_values'][-1]:.3g} | "
            f"{abs(r['noise_free_mu_error']):.1e} | {r['noise_free_max_density_error']:.1e} | "
            f"{r['noisy_rms_mu_error']:.1e} | {np.mean(r['noisy_rms_density_error']):.2f} | "
            f"{p[0]:.1e}, {np.mean(p[1:]):.2f} |"
        )
    (res / f"{args.name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
