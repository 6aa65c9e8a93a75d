"""The single-shot commands of `slidejax`: reproduce, plan, simulate, examples.

`plan` and `simulate` go through the shape-bucketed, compiled entry points of `_reproduce`
(`plan_shared`, `simulate_shared`), whose executables the CLI keeps on disk (`_aot`): every
body file of the bucket's size reuses them, in this process and across runs, without
tracing. Only pictures (`--plot`, `--animate`) trace `slides`.
"""

from __future__ import annotations

import importlib.util

import numpy as np

PLOT_EXTRA = "pip install 'slidejax[plot]'"


class InputError(ValueError):
    """Bad input found by the command line itself (shown without a traceback, exit 2)."""


def have_matplotlib() -> bool:
    return importlib.util.find_spec("matplotlib") is not None


def _need_matplotlib(args, *names):
    # Fail before planning, not after: an explicitly requested picture is part of the job.
    wanted = [f"--{n}" for n in names if getattr(args, n, None) is not None]
    if wanted and not have_matplotlib():
        verb = "need" if len(wanted) > 1 else "needs"
        raise ModuleNotFoundError(f"{' and '.join(wanted)} {verb} it", name="matplotlib")


def _check_finite(args, *names):
    for name in names:
        value = getattr(args, name)
        if value is not None and not np.all(np.isfinite(value)):
            raise InputError(f"--{name} must be finite numbers, got {' '.join(map(str, value))}")


def cmd_reproduce(args):
    import slidejax._cli._reproduce as rep

    result = rep.run_examples(rep.QUICK_SOLVERS if args.quick else rep.SOLVERS)
    text = rep.markdown(result)
    print(text, end="")
    if args.out is None:
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "reproduce.md").write_text(text)
    if not have_matplotlib():
        # The table is the main job; the figures are an extra that a plain install lacks.
        skipped = f"figures skipped: matplotlib is not installed ({PLOT_EXTRA})"
        print(f"\nwrote {args.out / 'reproduce.md'}; {skipped}")
        return 0
    figures = rep.save_figures(result, args.out)
    print(f"\nwrote {args.out / 'reproduce.md'} and {len(figures)} figures in {args.out}")
    return 0


def _bucketed_body(path):
    from ._io import load_body
    from ._reproduce import bucket

    return bucket(load_body(path))


def _prepared(args):
    """The body of --body, prepared for the shared compiled functions (from disk when warm)."""
    from ._io import resolve_body
    from ._shared import prepared_file

    return prepared_file(resolve_body(args.body), _bucketed_body)


def _samples(args, velocity):
    """The body (unpadded, for drawing) and a sampled slide from `velocity`."""
    import slidejax._cli._reproduce as rep

    from ._io import load_body

    body = load_body(args.body)
    _, samples = rep.slides(rep.bucket(body), [velocity], args.start)
    return body, rep.row_of(samples, 0)


def cmd_plan(args):
    from ._shared import plan_shared

    _check_finite(args, "goal", "start", "guess")
    _need_matplotlib(args, "plot")
    prepared = _prepared(args)
    p = plan_shared(
        prepared, args.goal, args.start, args.guess, args.method, args.formulation, args.max_iterations
    )
    v = np.asarray(p.velocity)
    print(f"velocity    {v[0]:.10g} {v[1]:.10g} {v[2]:.10g}   (vx m/s, vy m/s, w rad/s)")
    print(f"converged   {bool(p.converged)}")
    print(f"iterations  {int(p.iterations)}")
    print(f"ode_solves  {int(p.ode_solves)}")
    print(f"residual    {float(p.residual):.3e}   (max |final pose - goal|, m and rad)")
    print(f"stop_time   {float(p.stop_time):.6g} s")
    print(f"friction    {prepared.friction}")
    print(f"message     {p.message}")
    if args.plot is not None:
        from .. import plot

        body, traj = _samples(args, v)
        plot.save_plan(body, p, traj, args.plot, goal=args.goal)
        print(f"wrote {args.plot}")
    return 0 if bool(p.converged) else 1


def cmd_simulate(args):
    from ._shared import simulate_shared

    _check_finite(args, "velocity", "start")
    _need_matplotlib(args, "plot", "animate")
    traj = simulate_shared(_prepared(args), args.velocity, args.start)
    pose = np.asarray(traj.final_pose)
    print(f"final_pose  {pose[0]:.10g} {pose[1]:.10g} {pose[2]:.10g}   (X m, Y m, theta rad)")
    print(f"stop_time   {float(traj.stop_time):.6g} s")
    print(f"steps       {int(traj.steps)}")
    print(f"message     {traj.message}")
    if args.plot is not None or args.animate is not None:
        from .. import plot

        body, samples = _samples(args, args.velocity)
        for path, kind in ((args.plot, "save_simulation"), (args.animate, "save_animation")):
            if path is not None:
                getattr(plot, kind)(body, samples, path)
                print(f"wrote {path}")
    return 0 if bool(traj.stopped) else 1


def cmd_examples(args):
    from ._io import examples

    found = examples()
    width = max(map(len, found))
    for name, path in found.items():
        print(f"{name:<{width}}  {path}")
    print("\nuse a body by name: slidejax plan --body triangle --goal 1.5 2 1")
    return 0
