"""The `slidejax` command: reproduce the paper, plan, simulate, and plan batches from files.

    slidejax reproduce --out out/reproduce
    slidejax plan --body body.toml --goal 1.5 2 1 --plot plan.png
    slidejax simulate --body body.toml --velocity 3 4 1.7 --animate slide.gif
    slidejax batch --body body.toml --goals goals.csv --out plans.csv --resume

Malformed input (body file, goal file, arguments) ends with one line on stderr and exit
code 2. Compiled code is cached on disk (see `configure_cache`), so a second run of the
same command skips most of the compilation.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

DEFAULT_CACHE = Path("~/.cache/slidejax/jax")
METHOD_CHOICES = ("newton", "broyden", "broyden_exact", "fd_newton")
FORMULATION_CHOICES = ("event", "tpbv")


class InputError(ValueError):
    """Bad input found by the command line itself (shown without a traceback, exit 2)."""


def configure_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for this process; return its folder.

    The folder is `$SLIDEJAX_CACHE_DIR`, else ~/.cache/slidejax/jax; `SLIDEJAX_NO_CACHE=1`
    turns it off. Equinox's runtime checks (`eqx.error_if`) compile to host callbacks, and
    XLA executables holding callbacks are never written to the cache, so unless the user
    chose `EQX_ON_ERROR` themselves it is set to "nan": a failed check then yields NaN, which
    the planner already reports per goal as a NONFINITE status.
    """
    if os.environ.get("SLIDEJAX_NO_CACHE", "") not in ("", "0"):
        return None
    import jax

    folder = Path(os.environ.get("SLIDEJAX_CACHE_DIR") or DEFAULT_CACHE).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home only costs the cache, never the run
    settings = {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)  # for worker processes (`batch --workers`)
    if "EQX_ON_ERROR" not in os.environ:
        # equinox reads the variable when imported (slidejax imports it first), and looks
        # the value up again in `_errors` each time it traces a check.
        import equinox._errors

        os.environ["EQX_ON_ERROR"] = "nan"
        equinox._errors.EQX_ON_ERROR = "nan"
    return str(folder)


def _add_solver_options(p):
    p.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default="newton",
        help="root finder: exact-Jacobian Newton (default), Broyden (paper Alg. 2), "
        "Broyden seeded with the exact Jacobian, finite-difference Newton (Alg. 1)",
    )
    p.add_argument(
        "--formulation",
        choices=FORMULATION_CHOICES,
        default="event",
        help="event: stop event, 3 unknowns (default); tpbv: the paper's boundary-value form, eqs. (13)-(18)",
    )
    p.add_argument("--max-iterations", type=int, default=40, metavar="N", help="root-finder iteration cap")


def _parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="slidejax",
        epilog="exit codes: 0 done; 1 the plan did not converge or the body did not stop; 2 bad input "
        "(one line on stderr); 130 interrupted. Compiled code is cached in $SLIDEJAX_CACHE_DIR "
        "(default ~/.cache/slidejax/jax); SLIDEJAX_NO_CACHE=1 turns the cache off.",
        description="Plan initial velocities that slide a flat object to rest at a goal pose "
        "(Li & Payandeh). Poses are X Y THETA (m, m, rad), velocities VX VY W (world frame).",
    )
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "reproduce",
        help="the paper's four examples (Sec. V): table and figures",
        description="Solve the paper's four examples with every solver at g = 9.8 and "
        "9.81, print the comparison with the paper, and with --out save it as "
        "reproduce.md plus one figure per example (cf. the paper's Figs. 2-5).",
    )
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for reproduce.md and the figures")
    p.add_argument("--quick", action="store_true", help="Newton only (one solver instead of four)")

    body_help = "body file (TOML): vertices/density or [[regions]], mu, g, optional [friction]"
    p = sub.add_parser(
        "plan",
        help="plan the velocity for one goal",
        description="Plan the initial velocity that brings the body to rest at the goal.",
    )
    p.add_argument("--body", type=Path, required=True, help=body_help)
    p.add_argument("--goal", nargs=3, type=float, required=True, metavar=("X", "Y", "THETA"))
    p.add_argument("--start", nargs=3, type=float, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "THETA"))
    p.add_argument(
        "--guess",
        nargs=3,
        type=float,
        metavar=("VX", "VY", "W"),
        help="initial guess (default: automatic, physics-based)",
    )
    _add_solver_options(p)
    p.add_argument("--plot", type=Path, metavar="PNG", help="save the planned slide and residual history")

    p = sub.add_parser(
        "simulate",
        help="slide the body from an initial velocity until it stops",
        description="Simulate the slide until the body stops; print where.",
    )
    p.add_argument("--body", type=Path, required=True, help=body_help)
    p.add_argument("--velocity", nargs=3, type=float, required=True, metavar=("VX", "VY", "W"))
    p.add_argument("--start", nargs=3, type=float, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "THETA"))
    p.add_argument("--plot", type=Path, metavar="PNG", help="save a picture of the slide")
    p.add_argument("--animate", type=Path, metavar="GIF", help="save an animation of the slide")

    p = sub.add_parser(
        "batch",
        help="plan many goals from a file, resumable",
        description="Plan every goal of a CSV (header X,Y,theta and optionally "
        "X0,Y0,theta0) or .npy (N, 3) file. Results are saved chunk by chunk; after "
        "an interruption, the same command with --resume continues where it stopped.",
        epilog="Output columns: X,Y,theta (the goal), vx,vy,w (the planned velocity), stop_time, "
        "converged (true/false), iterations, ode_solves, residual (max |final pose - goal|), status "
        "(CONVERGED, MAX_ITERATIONS, SIMULATION_FAILED, NONFINITE, SINGULAR or NOT_LANDED).",
    )
    p.add_argument("--body", type=Path, required=True, help=body_help)
    p.add_argument("--goals", type=Path, required=True, help="CSV (header X,Y,theta) or .npy (N, 3)")
    p.add_argument("--out", type=Path, required=True, help="output CSV, one row per goal in input order")
    _add_solver_options(p)
    p.add_argument(
        "--chunk-size", type=int, default=256, metavar="N", help="goals per compiled call and saved part"
    )
    p.add_argument("--workers", type=int, default=1, metavar="N", help="CPU processes planning side by side")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run of the same command")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return top


def _cmd_reproduce(args):
    from . import _reproduce as rep

    result = rep.run_examples(rep.QUICK_SOLVERS if args.quick else rep.SOLVERS)
    text = rep.markdown(result)
    print(text, end="")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "reproduce.md").write_text(text)
        figures = rep.save_figures(result, args.out)
        print(f"\nwrote {args.out / 'reproduce.md'} and {len(figures)} figures in {args.out}")
    return 0


def _check_finite(args, *names):
    for name in names:
        value = getattr(args, name)
        if value is not None and not np.all(np.isfinite(value)):
            raise InputError(f"--{name} must be finite numbers, got {' '.join(map(str, value))}")


# `plan` and `simulate` go through the shape-bucketed entry points of `_reproduce`: every
# body file of up to NODE_BUCKET nodes then reuses one compiled planner and simulator, in
# this process and (through the persistent cache) across runs.


def _cmd_plan(args):
    from . import _reproduce as rep
    from ._io import load_body

    _check_finite(args, "goal", "start", "guess")
    body = load_body(args.body)
    options = dict(method=args.method, formulation=args.formulation, max_iterations=args.max_iterations)
    p, guess_solves = rep.plan_shared(rep.bucket(body), args.goal, args.start, guess=args.guess, **options)
    v = np.asarray(p.velocity)
    print(f"velocity    {v[0]:.10g} {v[1]:.10g} {v[2]:.10g}   (vx m/s, vy m/s, w rad/s)")
    print(f"converged   {bool(p.converged)}")
    print(f"iterations  {int(p.iterations)}")
    print(f"ode_solves  {int(p.ode_solves) + guess_solves}")
    print(f"residual    {float(p.residual):.3e}   (max |final pose - goal|, m and rad)")
    print(f"stop_time   {float(p.stop_time):.6g} s")
    print(f"message     {p.message}")
    if args.plot is not None:
        from . import plot

        _, samples = rep.slides(rep.bucket(body), [v], args.start)
        plot.save_plan(body, p, rep.row_of(samples, 0), args.plot, goal=args.goal)
        print(f"wrote {args.plot}")
    return 0 if bool(p.converged) else 1


def _cmd_simulate(args):
    from . import _reproduce as rep
    from ._io import load_body

    _check_finite(args, "velocity", "start")
    body = load_body(args.body)
    ends, samples = rep.slides(rep.bucket(body), [args.velocity], args.start)
    traj = rep.row_of(ends, 0)
    pose = np.asarray(traj.final_pose)
    print(f"final_pose  {pose[0]:.10g} {pose[1]:.10g} {pose[2]:.10g}   (X m, Y m, theta rad)")
    print(f"stop_time   {float(traj.stop_time):.6g} s")
    print(f"steps       {int(traj.steps)}")
    print(f"message     {traj.message}")
    for path, kind in ((args.plot, "save_simulation"), (args.animate, "save_animation")):
        if path is not None:
            from . import plot

            getattr(plot, kind)(body, rep.row_of(samples, 0), path)
            print(f"wrote {path}")
    return 0 if bool(traj.stopped) else 1


def _cmd_batch(args):
    import slidejax as sj

    from ._io import ResultWriter, fingerprint, load_body, read_goals, read_results, result_rows

    for name in ("chunk_size", "workers"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    body = load_body(args.body)
    goals, starts = read_goals(args.goals)
    options = (args.method, args.formulation, args.max_iterations)
    key = fingerprint(goals, starts, args.body.read_bytes(), *options)
    writer = ResultWriter(args.out, len(goals), key, resume=args.resume)
    if writer.resumed:
        print(f"resuming: {writer.n_done} of {len(goals)} goals already done", file=sys.stderr)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        # rate_noinv: always goals/s (tqdm would switch to s/goal below 1 goal/s).
        fmt = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_noinv_fmt}]"
        bar = tqdm(
            total=len(goals),
            initial=writer.n_done,
            unit="goal",
            desc="planning",
            file=sys.stderr,
            bar_format=fmt,
        )
    try:
        for a, b in writer.missing():

            def save(start, chunk, offset=a):
                n = len(np.asarray(chunk.velocity))
                lo = offset + start
                writer.write(lo, result_rows(goals[lo : lo + n], chunk))
                if bar is not None:
                    bar.update(n)

            sj.plan_batch(
                body,
                goals[a:b],
                None if starts is None else starts[a:b],
                args.method,
                args.formulation,
                chunk_size=args.chunk_size,
                workers=args.workers,
                max_iterations=args.max_iterations,
                on_chunk=save,
            )
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        print(
            f"interrupted: {writer.n_done} of {len(goals)} goals saved in {writer.parts}; "
            "run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    if bar is not None:
        bar.close()
    out = writer.finish()
    names, counts = np.unique(read_results(out)["status"], return_counts=True)
    summary = ", ".join(f"{c} {n}" for n, c in zip(names, counts))
    print(f"wrote {len(goals)} plans to {out} ({summary})")
    return 0


COMMANDS = {"reproduce": _cmd_reproduce, "plan": _cmd_plan, "simulate": _cmd_simulate, "batch": _cmd_batch}


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 not converged/stopped, 2 bad input)."""
    args = _parser().parse_args(argv)
    configure_cache()
    try:
        return COMMANDS[args.command](args)
    except ModuleNotFoundError as e:
        if e.name not in ("matplotlib", "tqdm", "PIL") or os.environ.get("SLIDEJAX_DEBUG"):
            raise
        extra = "pip install 'slidejax[plot]'" if e.name != "tqdm" else "pip install tqdm"
        print(f"slidejax {args.command}: error: {e.name} is not installed ({extra})", file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:
        if os.environ.get("SLIDEJAX_DEBUG"):
            raise
        # Bad input: one line, no traceback. OSError covers unreadable and unwritable paths.
        message = str(e) if isinstance(e, ValueError) else f"{e.strerror or e}: {e.filename or ''}".strip()
        print(f"slidejax {args.command}: error: {' '.join(message.split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
