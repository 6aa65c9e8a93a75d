"""Pictures of bodies, trajectories and plans (matplotlib, imported only when drawing).

`draw_*` functions draw onto a given matplotlib Axes and return it; `save_*` functions
build a figure, save it to a file and close it. Figures are made with
`matplotlib.figure.Figure` directly (no pyplot), so saving works without a display and
does not touch pyplot's global state.

    from slidejax import plot
    plot.save_plan(body, p, traj, "plan.png")      # traj = simulate(body, p.velocity, ts=...)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._frames import rotate

# `draw_body` keyword arguments (`Axes.fill` styles, `com`): values of any type
GOAL_STYLE: dict[str, Any] = dict(edgecolor="tab:red", linestyle="--", linewidth=1.5, alpha=1.0)
START_STYLE: dict[str, Any] = dict(facecolor="lightgray", edgecolor="gray")


def _figure(width=6.4, height=4.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def world_outlines(body, pose):
    """Each region's outline (k, 2) placed at `pose` (X, Y, theta) in the world frame."""
    x, y, th = (float(c) for c in np.asarray(pose)[:3])
    return [rotate(np.asarray(o), th) + np.array([x, y]) for o in body.outlines]


def draw_body(ax, body, pose=(0.0, 0.0, 0.0), com=True, **style):
    """Outline of every region of `body` at `pose`, and its COM (a dot) unless `com=False`.

    `style` goes to `Axes.fill` (e.g. `color=`, `alpha=`, `linewidth=`, `fill=False`,
    `label=`); by default a light fill with a dark edge.
    """
    style = {"facecolor": "tab:blue", "edgecolor": "k", "alpha": 0.35, "linewidth": 1.0, **style}
    label = style.pop("label", None)
    for i, outline in enumerate(world_outlines(body, pose)):
        ax.fill(outline[:, 0], outline[:, 1], label=label if i == 0 else None, **style)
    if com:
        edge = style.get("edgecolor", style.get("color", "k"))
        ax.plot([float(pose[0])], [float(pose[1])], "o", color=edge, markersize=3)
    ax.set_aspect("equal", adjustable="datalim")
    return ax


def _samples(traj, index=None):
    """(times, states) of a trajectory with ts, cut at the stop; `index` picks from a batch."""
    if traj.ts is None or traj.states is None:
        raise ValueError("the trajectory has no samples: simulate with ts=... to draw it")
    ts, states, stop = np.asarray(traj.ts), np.asarray(traj.states), np.asarray(traj.stop_time)
    if index is not None:
        ts, states, stop = ts[index], states[index], stop[index]
    # Rows that are not finite carry no sample (defensive: nothing is drawn from them).
    ok = np.all(np.isfinite(states), axis=1)
    ts, states = ts[ok], states[ok]
    if len(ts) == 0:
        raise ValueError("the trajectory has no finite samples to draw")
    stop = float(stop) if np.isfinite(stop) else float(ts[-1])
    moving = ts < stop
    # Keep the samples before the stop and the rest pose itself.
    return np.append(ts[moving], stop), np.concatenate([states[moving], states[-1:]])


def draw_trajectory(ax, body, traj, snapshots=8, color="tab:blue", label=None, index=None):
    """The COM path of `traj` (from `simulate(..., ts=...)`) with `snapshots` outlines of the
    body along it, evenly spaced in time, the first and the rest pose included."""
    ts, states = _samples(traj, index)
    ax.plot(states[:, 0], states[:, 1], "-", color=color, linewidth=1.2, label=label)
    if snapshots:
        times = np.linspace(ts[0], ts[-1], max(int(snapshots), 2))
        for k, t in enumerate(times):
            i = min(int(np.searchsorted(ts, t)), len(ts) - 1)
            last = k == len(times) - 1
            draw_body(ax, body, states[i, :3], facecolor=color, edgecolor=color, alpha=0.6 if last else 0.15)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    return ax


def draw_goal(ax, body, goal, label="goal"):
    draw_body(ax, body, goal, fill=False, com=False, label=label, **GOAL_STYLE)
    return ax


def draw_residual_history(ax, plan, tolerance=True):
    """max |scaled residual| (residual / tolerance) per iteration of `plan`, log scale; 1 is
    the convergence threshold."""
    h = np.asarray(plan.history, dtype=float)
    h = h[: int(np.asarray(plan.iterations)) + 1]
    ax.semilogy(np.arange(len(h)), np.maximum(h, 1e-300), "o-", color="tab:purple", label="residual")
    if tolerance:
        ax.axhline(1.0, color="gray", linestyle=":", label="tolerance")
    ax.set_xlabel("iteration")
    ax.set_ylabel("max |residual| / tolerance")
    ax.set_xticks(np.arange(len(h)))
    ax.legend(loc="upper right", fontsize="small")
    return ax


def draw_iterations(ax, body, trajs, count, goal=None, start=(0.0, 0.0, 0.0), legend=True):
    """The body at the final pose reached at each iteration and its path (like the paper's
    Figs. 2-5). `trajs` is a batch of trajectories (leading axis = iterate, with ts), of
    which the first `count` are drawn."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    draw_body(ax, body, start, label="start", **START_STYLE)
    for i in range(count):
        color = cmap(0.9 * i / max(count - 1, 1))
        _, states = _samples(trajs, i)
        ax.plot(states[:, 0], states[:, 1], "-", color=color, linewidth=1.0)
        style: dict[str, Any] = dict(facecolor=color, edgecolor=color, alpha=0.5, label=f"iteration {i}")
        draw_body(ax, body, states[-1, :3], **style)
    if goal is not None:
        draw_goal(ax, body, goal)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    if legend:
        ax.legend(loc="upper left", fontsize="small")
    return ax


def save_simulation(body, traj, path, snapshots=8, dpi=110):
    """Save a picture of one simulated slide (needs `traj` from `simulate(..., ts=...)`)."""
    fig = _figure()
    ax = fig.add_subplot()
    ts, states = _samples(traj)
    draw_body(ax, body, states[0, :3], label="start", **START_STYLE)
    draw_trajectory(ax, body, traj, snapshots)
    x, y, th = states[-1, :3]
    ax.set_title(f"stops at ({x:.3f}, {y:.3f}, {th:.3f}) after {ts[-1]:.3f} s")
    ax.legend(loc="best", fontsize="small")
    fig.savefig(path, dpi=dpi)
    return path


def save_plan(body, plan, traj, path, goal=None, snapshots=8, dpi=110):
    """Save the planned slide (`traj`, simulated with ts from the plan's velocity) beside the
    residual history of the plan; the `goal` outline too when given."""
    fig = _figure(11.0, 4.6)
    ax, ax_h = fig.subplots(1, 2, width_ratios=[1.6, 1.0])
    draw_body(ax, body, _samples(traj)[1][0, :3], label="start", **START_STYLE)
    draw_trajectory(ax, body, traj, snapshots, label="planned path")
    if goal is not None:
        draw_goal(ax, body, goal)
    v = np.asarray(plan.velocity)
    ax.set_title(f"v0 = ({v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f}); {plan.message.split(':')[0]}")
    ax.legend(loc="best", fontsize="small")
    draw_residual_history(ax_h, plan)
    ax_h.set_title(f"{int(plan.iterations)} iterations, {int(plan.ode_solves)} initial-value problems")
    fig.savefig(path, dpi=dpi)
    return path


def save_iterations(body, trajs, count, goal, path, title=None, landing=None, dpi=110):
    """Save `draw_iterations` as a figure (used by `slidejax reproduce`): the whole scene
    and, beside it, a zoom on the goal; `landing`: a pose to mark with a dotted outline
    (where the paper's answer comes to rest)."""
    fig = _figure(11.0, 5.2)
    ax, zoom = fig.subplots(1, 2, width_ratios=[1.4, 1.0])
    for a in (ax, zoom):
        draw_iterations(a, body, trajs, count, goal, legend=False)
        if landing is not None:
            style: dict[str, Any] = dict(
                fill=False, com=False, edgecolor="k", linestyle=":", linewidth=1.5, alpha=1.0
            )
            draw_body(a, body, landing, label="paper's answer lands", **style)
    r = 2.5 * float(body.radius)
    zoom.set_aspect("equal", adjustable="box")
    zoom.set(xlim=(goal[0] - r, goal[0] + r), ylim=(goal[1] - r, goal[1] + r), title="near the goal")
    ax.indicate_inset_zoom(zoom, edgecolor="gray")
    ax.legend(loc="upper left", fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium")
    fig.savefig(path, dpi=dpi)
    return path


def save_animation(body, traj, path, frames=60, fps=20, dpi=80):
    """Save the slide as an animated GIF (matplotlib's PillowWriter)."""
    from matplotlib.animation import PillowWriter

    ts, states = _samples(traj)
    fig = _figure(5.0, 4.0)
    ax = fig.add_subplot()
    ax.plot(states[:, 0], states[:, 1], ":", color="gray", linewidth=1.0)
    draw_body(ax, body, states[0, :3], facecolor="lightgray", edgecolor="gray")
    draw_body(ax, body, states[-1, :3], fill=False, com=False, edgecolor="gray", linestyle="--")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    outlines = world_outlines(body, states[0])
    patches = [ax.fill(o[:, 0], o[:, 1], color="tab:blue", alpha=0.6)[0] for o in outlines]
    (dot,) = ax.plot([], [], "o", color="k", markersize=3)
    text = ax.set_title("")
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for t in np.linspace(ts[0], ts[-1], frames):
            i = min(int(np.searchsorted(ts, t)), len(ts) - 1)
            for patch, outline in zip(patches, world_outlines(body, states[i])):
                patch.set_xy(outline)
            dot.set_data([states[i, 0]], [states[i, 1]])
            text.set_text(f"t = {ts[i]:.2f} s")
            writer.grab_frame()
    return path


def draw_strike(ax, body, strike, pose=(0.0, 0.0, 0.0), **style):
    """An arrow along the impulse of `strike` (from `slidejax.plan_strike`) ending at its
    contact point, with the body drawn at `pose` (normally the plan's start pose).

    `style`: `color`, `linewidth`, `length` (arrow length in m, default 0.8 body radii),
    `label`. Raises ValueError for a strike without a contact (an infeasible one that
    misses the body: see `strike.reason`).
    """
    point = np.asarray(strike.point, dtype=float)
    if not np.all(np.isfinite(point)):
        raise ValueError(f"the strike has no contact point to draw ({getattr(strike, 'reason', '')})")
    color = style.pop("color", "tab:red")
    width = style.pop("linewidth", 2.0)
    length = float(style.pop("length", 0.8 * float(body.radius)))
    label = style.pop("label", None)
    if style:
        raise ValueError(f"draw_strike takes color, linewidth, length and label; got {sorted(style)}")
    x, y, th = (float(c) for c in np.asarray(pose)[:3])
    tip = rotate(point, th) + np.array([x, y])
    tail = tip - length * rotate(np.asarray(strike.direction, dtype=float), th)
    ax.annotate("", xy=tip, xytext=tail, arrowprops=dict(arrowstyle="-|>", color=color, lw=width))
    # annotate does not move the data limits; the line does, and carries the legend label.
    ax.plot([tail[0], tip[0]], [tail[1], tip[1]], "-", color=color, linewidth=width, label=label)
    ax.plot([tip[0]], [tip[1]], "o", color=color, markersize=4)
    return ax
