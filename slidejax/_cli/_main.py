"""The `slidejax` command: reproduce the paper, plan, simulate, and plan batches from files.

    slidejax reproduce --out out/reproduce
    slidejax plan --body triangle --goal 1.5 2 1 --plot plan.png
    slidejax simulate --body body.toml --velocity 3 4 1.7 --animate slide.gif
    slidejax batch --body body.toml --goals goals.csv --out plans.csv --resume
    slidejax batch ... --shard 0/3 --out part0.csv; slidejax merge --out plans.csv part*.csv
    slidejax batch ... --dask local        (or --dask tcp://HOST:8786, --dask scheduler.json)
    slidejax examples

Malformed input (body file, goal file, arguments) ends with one line on stderr and exit
code 2. Compiled code is kept on disk (see `configure_cache`): a second `plan` or
`simulate` loads the compiled executable instead of tracing it again.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

from ._batch import cmd_batch, cmd_merge
from ._single import InputError as InputError  # noqa: F401  (raised by the commands)
from ._single import cmd_examples, cmd_plan, cmd_reproduce, cmd_simulate

METHOD_CHOICES = ("newton", "broyden", "broyden_exact", "fd_newton", "broyden_model")
FORMULATION_CHOICES = ("event", "tpbv")
AOT_COMMANDS = ("plan", "simulate")  # commands that keep whole executables (`_aot`)


def uses_aot(args) -> bool:
    """Whether this run keeps whole executables (`_aot`) rather than JAX's persistent cache:
    the `AOT_COMMANDS`, and a `batch` that continuous batching plans (`_lane_calls`), as
    the engine decides it (`_engine.uses_lanes`) for the `plan_batch` call of `cmd_batch`."""
    if args.command in AOT_COMMANDS:
        return True
    if args.command != "batch":
        return False
    from .._batch._api import _mesh
    from .._batch._engine import uses_lanes
    from .._plan._planner import METHODS

    mesh = _mesh(None, args.workers)  # as `plan_batch` makes it: no devices given
    return uses_lanes(METHODS[args.method](), args.formulation, workers=args.workers, mesh=mesh)


def configure_cache(command: str = "batch", aot: bool | None = None) -> str | None:
    """Keep compiled code on disk for this process; return the folder (None: no cache).

    The folder is the library's (`_cache.folder`): `$SLIDEJAX_CACHE_DIR`, else
    `$XDG_CACHE_HOME/slidejax`, else ~/.cache/slidejax; `SLIDEJAX_NO_CACHE=1` turns it off.
    `plan`, `simulate` and a `batch` that continuous batching plans (`aot` True; default:
    the command is in `AOT_COMMANDS`) keep whole compiled executables in its `aot` subfolder
    (`_aot`), which skips tracing as well as compiling; the other commands use JAX's
    persistent compilation cache in its `jax` subfolder. The two do not mix in one process:
    an executable that the persistent cache handed back serialises incompletely. JAX loads
    executables from its cache too, so it is used only in a folder `_cache.trusted_folder`
    trusts (created 0700); otherwise slidejax warns once and compiles.

    Neither cache can keep equinox's runtime checks as host callbacks: the package face sets
    `EQX_ON_ERROR=nan` unless the user chose a mode (a failed check then reads as NONFINITE).
    """
    from .._compiled import _aot, _cache

    _aot.use_folder(None)
    folder = _cache.folder()
    keep_executables = command in AOT_COMMANDS if aot is None else aot
    sub = "aot" if keep_executables else "jax"
    if folder is None or not _cache.trusted_folder(folder / sub, create=True):
        return None  # off, untrusted (warned) or uncreatable: compile, never cost the run
    import jax

    if keep_executables:
        _aot.use_folder(folder / sub)
        return str(folder)
    settings = {
        "jax_compilation_cache_dir": str(folder / sub),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    if importlib.util.find_spec("filelock") is not None:  # JAX's size bound needs it
        settings["jax_compilation_cache_max_size"] = _cache.max_bytes()
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)  # for worker processes (`batch --workers`)
    return str(folder)


def _add_solver_options(p, method="newton"):
    p.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default=method,
        help=f"root finder (default {method}): exact-Jacobian Newton, Broyden (paper Alg. 2), "
        "Broyden seeded with the exact Jacobian, finite-difference Newton (Alg. 1), Broyden from "
        "the closed-form model Jacobian (no finite differences)",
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
        "(default $XDG_CACHE_HOME/slidejax or ~/.cache/slidejax, kept private: 0700); "
        "SLIDEJAX_NO_CACHE=1 turns the cache off, SLIDEJAX_CACHE_MAX_MB bounds it (default 2048).",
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
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/reproduce"),
        metavar="DIR",
        help="folder for reproduce.md and the figures (default out/reproduce; figures need matplotlib)",
    )
    p.add_argument("--quick", action="store_true", help="Newton only (one solver instead of four)")

    body_help = (
        "body file (TOML: vertices/density or [[regions]], mu, g, optional [friction]) or the name "
        "of a built-in example: triangle, rectangle, pentagon, uneven_rectangle (see slidejax examples)"
    )
    p = sub.add_parser(
        "plan",
        help="plan the velocity for one goal",
        description="Plan the initial velocity that brings the body to rest at the goal.",
    )
    p.add_argument("--body", required=True, metavar="BODY", help=body_help)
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
    p.add_argument("--body", required=True, metavar="BODY", help=body_help)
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
        "converged (true/false), iterations, ode_solves, residual (a bound on the landing error: the "
        "certifying check's miss plus its error estimate), status (CONVERGED, MAX_ITERATIONS, "
        "SIMULATION_FAILED, NONFINITE, SINGULAR, NOT_LANDED or UNCERTIFIED).",
    )
    p.add_argument("--body", required=True, metavar="BODY", help=body_help)
    p.add_argument("--goals", type=Path, required=True, help="CSV (header X,Y,theta) or .npy (N, 3)")
    p.add_argument("--out", type=Path, required=True, help="output CSV, one row per goal in input order")
    _add_solver_options(p, "broyden_model")  # plan_batch's default
    p.add_argument(
        "--chunk-size",
        type=int,
        default=64,
        metavar="N",
        help="rows per compiled call: lanes per thread, or goals per chunk",
    )
    p.add_argument(
        "--threads", type=int, default=None, metavar="N", help="planning threads (default: CPU cores)"
    )
    p.add_argument("--workers", type=int, default=1, metavar="N", help="CPU processes planning side by side")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run of the same command")
    p.add_argument(
        "--shard",
        metavar="K/P",
        help="plan only rows K, K+P, K+2P, ... of the goal file (K from 0; one task of a job array), "
        "into a shard CSV for slidejax merge",
    )
    p.add_argument(
        "--dask",
        metavar="WHERE",
        help="plan on a Dask cluster (pip install 'slidejax[dask]'): 'local' (one worker process per "
        "core), a scheduler address tcp://HOST:PORT, or a scheduler.json file",
    )
    p.add_argument(
        "--shard-size",
        type=int,
        default=None,
        metavar="N",
        help="goals per Dask task (default: one per worker thread, 1000-25000)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser(
        "merge",
        help="assemble the shard CSVs of batch --shard into one CSV",
        description="Put the outputs of slidejax batch --shard K/P (K = 0..P-1) together in input "
        "order, checking that every shard is there once and complete.",
    )
    p.add_argument("--out", type=Path, required=True, help="output CSV, one row per goal in input order")
    p.add_argument("shards", nargs="+", type=Path, metavar="SHARD_CSV", help="the shards' CSV files")

    sub.add_parser(
        "examples",
        help="list the built-in example bodies and goals file",
        description="Print the names of the built-in examples (usable as --body NAME) and their files.",
    )
    return top


COMMANDS = {
    "reproduce": cmd_reproduce,
    "plan": cmd_plan,
    "simulate": cmd_simulate,
    "batch": cmd_batch,
    "merge": cmd_merge,
    "examples": cmd_examples,
}


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 not converged/stopped, 2 bad input)."""
    args = _parser().parse_args(argv)
    configure_cache(args.command, uses_aot(args))
    try:
        return COMMANDS[args.command](args)
    except ModuleNotFoundError as e:
        if e.name not in ("matplotlib", "tqdm", "PIL") or os.environ.get("SLIDEJAX_DEBUG"):
            raise
        extra = "pip install 'slidejax[plot]'" if e.name != "tqdm" else "pip install tqdm"
        why = f"; {e.msg}" if e.msg.startswith("--") else ""  # which option asked for it
        print(f"slidejax {args.command}: error: {e.name} is not installed ({extra}){why}", file=sys.stderr)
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
