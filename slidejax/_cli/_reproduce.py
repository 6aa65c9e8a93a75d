"""The paper's four examples (Li & Payandeh, Sec. V), solved again and compared.

`run_examples` plans each example with each solver, at the paper's g = 9.8 and at 9.81,
from the paper's initial guesses (the triangle's is not given: the automatic guess), and
simulates the paper's own answers to see where they land. `markdown` turns the result into
the table that `slidejax reproduce` prints and saves; `save_figures` redraws Figs. 2-5.

Compilation dominates the run time, so everything goes through compiled functions that the
command line (`slidejax plan`, `simulate`) shares: `plan_shared` (one planner per method
and formulation, for given and automatic guesses alike) and `simulate_shared`, whose
executables the CLI keeps on disk (`_aot`), and `slides` for pictures. Bodies are padded to
a common shape (`bucket`) in a way that adds exactly zero friction, so those functions
compile once for all four bodies, both values of g and any other body file of up to that
size.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import slidejax._cli._shared as _shared

from .._dynamics._simulate import simulate, time_bound
from .._frames import velocity_to_world
from .._friction import CentredRule, GaussQuadrature
from .._status import PlanStatus
from ._io import load_body

# (method, formulation); the last is the paper's own algorithm (Alg. 2 on eqs. 13-18).
SOLVERS = (("newton", "event"), ("broyden", "event"), ("fd_newton", "event"), ("broyden", "tpbv"))
QUICK_SOLVERS = (("newton", "event"),)
GRAVITIES = (9.8, 9.81)
N_TIMES = 160  # samples per re-simulated trajectory
NODE_BUCKET = 576  # nodes of the paper's largest body (4 triangles x 144 at the default rule)
SLIDE_ROWS = 8  # velocities per compiled call in `slides` (the iterates of a typical plan)


@dataclasses.dataclass(frozen=True)
class Example:
    name: str
    figure: str
    goal: tuple
    guess: tuple | None  # None: the paper gives none, use the automatic guess
    paper: tuple  # the paper's answer (Xd, Yd, w)
    paper_iterations: int | None  # as stated in the paper (None: not stated)

    def body(self):
        path = importlib.resources.files("slidejax") / "examples" / f"{self.name}.toml"
        return load_body(Path(str(path)))


EXAMPLES = (
    Example("triangle", "Fig. 2", (1.5, 2.0, 1.0), None, (2.9686, 3.9595, 1.7257), 4),
    Example("rectangle", "Fig. 3", (1.5, 2.0, 1.0), (3.2, 2.3, 2.8), (2.88, 1.9, 2.77), 4),
    Example("pentagon", "Fig. 4", (1.8, 0.9, 2.0), (4.5, 2.5, 3.5), (3.97, 1.98, 3.18), None),
    Example("uneven_rectangle", "Fig. 5", (1.8, 1.0, 2.0), (4.5, 2.5, 3.5), (3.93, 2.19, 3.46), None),
)


@dataclasses.dataclass
class Row:
    """One plan: example x solver x g."""

    example: str
    method: str
    formulation: str
    g: float
    velocity: np.ndarray
    converged: bool
    iterations: int
    ode_solves: int
    residual: float
    status: str
    rel_diff: np.ndarray  # |ours - paper| / |paper| per component
    plan: object = dataclasses.field(repr=False, default=None)


@dataclasses.dataclass
class Landing:
    """Where the paper's own answer comes to rest when simulated."""

    example: str
    g: float
    velocity: np.ndarray
    final_pose: np.ndarray
    error: np.ndarray  # final pose - goal


@dataclasses.dataclass
class Reproduction:
    rows: list
    landings: list
    bodies: dict  # name -> the (unpadded) body at g = 9.8


def pad_nodes(body, n: int, edge_bucket: int = 8):
    """The same body for the dynamics with `n` nodes: extra nodes at the COM, zero mass.

    The boundary edges (when the friction reads them) are padded to a multiple of
    `edge_bucket` with zero-length edges at the COM of zero density, whose fan triangles
    and edge integrals are exactly 0. Only the node cloud, the edges and the mass
    properties enter the right-hand side; the fields that differ in shape between bodies
    and are used only to rebuild or draw them are emptied, so the result must not be drawn
    or `replace`d.
    """
    k = n - body.nodes.shape[0]
    e = body.edges.shape[0]
    extra = (-(-e // edge_bucket) * edge_bucket - e) if e else 0
    return dataclasses.replace(
        body,
        nodes=jnp.concatenate([body.nodes, jnp.zeros((k, 2))]),
        node_mass=jnp.concatenate([body.node_mass, jnp.zeros(k)]),
        node_smoothing2=jnp.concatenate([body.node_smoothing2, jnp.zeros(k)]),
        edges=jnp.concatenate([body.edges, jnp.zeros((extra, 2, 2))]),
        edge_density=jnp.concatenate([body.edge_density, jnp.zeros(extra)]),
        outlines=(),
        triangles=jnp.zeros((0, 3, 2)),
        triangle_region=jnp.zeros((0,), int),
        edge_layout=jnp.zeros((0, 4), int),
        region_density=jnp.zeros((0,)),
    )


def bucket(body, centred_nodes: int = 144):
    """`body` padded so that every body file of up to a bucket's size shares one compiled
    planner and simulator, in this process and through the persistent compilation cache:
    `GaussQuadrature` bodies to a multiple of `NODE_BUCKET` nodes, `CentredRule` bodies
    (the default) to a multiple of `centred_nodes` far-field nodes (the paper's largest
    body has 144) and of 8 edges. `EdgeIntegrals` and `PointSupports` bodies are left as
    they are."""
    if isinstance(body.friction, GaussQuadrature):
        size = NODE_BUCKET
    elif isinstance(body.friction, CentredRule):
        size = centred_nodes
    else:
        return body
    n = body.nodes.shape[0]
    return pad_nodes(body, -(-n // size) * size)


def plan_shared(body, goal, start=(0.0, 0.0, 0.0), method="newton", formulation="event", guess=None, **kw):
    """`plan` through one compiled planner per body shape, method and formulation, for given
    and automatic guesses alike (`_shared`; the CLI keeps it on disk).

    **Returns:** a `Plan` of numpy arrays; its `ode_solves`
    include the automatic guess's simulations.
    """
    max_iterations = kw.pop("max_iterations", 40)
    if kw:
        raise ValueError(f"plan_shared takes only max_iterations besides the plan's inputs, got {sorted(kw)}")
    return _shared.plan_shared(_shared.prepare(body), goal, start, guess, method, formulation, max_iterations)


def simulate_shared(body, velocity, start=(0.0, 0.0, 0.0)):
    """`simulate` to the stop (no samples) through one compiled function per body shape."""
    return _shared.simulate_shared(_shared.prepare(body), velocity, start)


@eqx.filter_jit
def _slides(body, velocities, start, n_times: int):
    # One slide serves both the samples and the exact stop: diffrax interpolates the samples
    # and does not step onto them, so the stop is the one without samples, to the bit (and
    # the compiled function is half the size).
    def one(v):
        ts = jnp.linspace(0.0, 1.0, n_times) * time_bound(body, v)
        return simulate(body, v, start, ts=ts)

    return jax.vmap(one)(velocities)


def slides(body, velocities, start=(0.0, 0.0, 0.0), n_times: int = N_TIMES):
    """Simulate k initial velocities (k, 3) from `start`.

    **Returns:** (ends, samples): batched `Trajectory`s with leading axis k, `ends` without
    samples (exact stop), `samples` with `n_times` samples up to a bound on the stop time.
    Velocities go in blocks of `SLIDE_ROWS` (the last padded), so one compilation serves any k.
    """
    v = np.atleast_2d(np.asarray(velocities, dtype=float))
    k = len(v)
    blocks = -(-k // SLIDE_ROWS)
    padded = np.concatenate([v, np.repeat(v[-1:], blocks * SLIDE_ROWS - k, axis=0)])
    start = jnp.asarray(start, dtype=float)
    parts = [
        _slides(body, jnp.asarray(padded[i : i + SLIDE_ROWS]), start, n_times)
        for i in range(0, k, SLIDE_ROWS)
    ]
    samples = jax.tree.map(lambda *xs: jnp.concatenate(xs)[:k], *parts)
    return dataclasses.replace(samples, ts=None, states=None), samples


def row_of(trajs, index):
    """Trajectory `index` of a batch, as an unbatched `Trajectory`."""
    return jax.tree.map(lambda x: x[index], trajs)


def _rel_diff(v, paper):
    paper = np.asarray(paper)
    return np.abs(np.asarray(v) - paper) / np.abs(paper)


def run_examples(solvers=SOLVERS, gravities=GRAVITIES, examples=EXAMPLES, max_iterations: int = 40):
    """Plan every example with every (method, formulation) at every g; simulate the paper's answers.

    **Returns:** a `Reproduction` with `rows` (one `Row` per example x solver x g, the `Plan`
    kept in `Row.plan`), `landings` (one `Landing` per example x g) and `bodies`.
    """
    bodies = {ex.name: ex.body() for ex in examples}
    n = max(bucket(b).nodes.shape[0] for b in bodies.values())  # one shape for all four
    rows, landings = [], []
    for ex in examples:
        for g in gravities:
            body = pad_nodes(bodies[ex.name].replace(g=g), n)
            for method, formulation in solvers:
                p = plan_shared(
                    body,
                    ex.goal,
                    (0.0, 0.0, 0.0),
                    method,
                    formulation,
                    ex.guess,
                    max_iterations=max_iterations,
                )
                rows.append(_row(ex, method, formulation, g, p))
            pose = np.asarray(simulate_shared(body, ex.paper).final_pose)
            landings.append(Landing(ex.name, g, np.asarray(ex.paper), pose, pose - np.asarray(ex.goal)))
    return Reproduction(rows, landings, bodies)


def _row(ex, method, formulation, g, p) -> Row:
    v = np.asarray(p.velocity)
    return Row(
        example=ex.name,
        method=method,
        formulation=formulation,
        g=g,
        velocity=v,
        converged=bool(p.converged),
        iterations=int(p.iterations),
        ode_solves=int(p.ode_solves),
        residual=float(p.residual),
        status=PlanStatus(int(p.status)).name,
        rel_diff=_rel_diff(v, ex.paper),
        plan=p,
    )


def friction_name(body) -> str:
    """The friction strategy of `body` as code, e.g. `CentredRule()` or `GaussQuadrature(order=2)`."""
    return repr(body.friction)


def _fmt(v, digits=4):
    return "(" + ", ".join(f"{x:.{digits}f}" for x in np.asarray(v)) + ")"


def markdown(result: Reproduction, examples=EXAMPLES) -> str:
    """The comparison as markdown: our plans beside the paper's, and the paper's answers simulated."""
    out = ["# Li & Payandeh, Sec. V, reproduced", ""]
    out.append(
        "Ours: velocity planned for the stated goal (world frame, m/s and rad/s); *rel. diff*: "
        "max over components of |ours - paper| / |paper|; *IVPs*: initial-value problems solved "
        "(automatic guess and final check included). The paper reports 4 iterations of its "
        "Alg. 2 (Broyden on the boundary-value form, `broyden/tpbv` here) for the triangle and "
        "the rectangle and no count for the others."
    )
    for ex in examples:
        rows = [r for r in result.rows if r.example == ex.name]
        lands = [x for x in result.landings if x.example == ex.name]
        if not rows:
            continue
        guess = "automatic (the paper gives none)" if ex.guess is None else _fmt(ex.guess, 2)
        iters = "not stated" if ex.paper_iterations is None else f"{ex.paper_iterations} iterations"
        out += ["", f"## {ex.name} ({ex.figure})", ""]
        out.append(f"Goal {_fmt(ex.goal, 2)}, guess {guess}; paper: {_fmt(ex.paper)} ({iters}).")
        out.append(f"Friction rule: `{friction_name(result.bodies[ex.name])}`.")
        head = "| solver | g | ours (vx, vy, w) | rel. diff | iterations | IVPs | landing error | status |"
        out += ["", head]
        out.append("|---|---|---|---|---|---|---|---|")
        for r in rows:
            diff = 100 * r.rel_diff.max()
            out.append(
                f"| {r.method}/{r.formulation} | {r.g:g} | {_fmt(r.velocity)} | {diff:.2f} % "
                f"| {r.iterations} | {r.ode_solves} | {r.residual:.1e} | {r.status} |"
            )
        out += ["", "Paper's answer simulated:", "", "| g | lands at (X, Y, theta) | error vs goal |"]
        out.append("|---|---|---|")
        for x in lands:
            out.append(f"| {x.g:g} | {_fmt(x.final_pose)} | {_fmt(x.error)} |")
        if ex.name == "rectangle":
            out += [
                "",
                "The paper's rectangle answer does not belong to its stated goal: simulated, it stops "
                "at the pose above, far from the goal. Our rows solve the stated goal.",
            ]
    return "\n".join(out) + "\n"


def iterate_trajectories(body, p, start=(0.0, 0.0, 0.0), n_times: int = N_TIMES):
    """Re-simulate the velocity of every accepted iterate of plan `p`, for drawing.

    **Returns:** `slides`' (ends, samples) over the distinct iterates (a rejected trial step
    repeats the iterate, which is drawn once). Iterates are in the start frame.
    """
    its = np.asarray(p.iterates)[:, :3]
    count = int(p.iterations) + 1
    keep = [0] + [i for i in range(1, count) if not np.array_equal(its[i], its[i - 1])]
    v_local = its[keep]
    v = np.asarray(jax.vmap(velocity_to_world, in_axes=(0, None))(v_local, jnp.asarray(start, dtype=float)))
    return slides(body, v, start, n_times)


def save_figures(result: Reproduction, out_dir, prefer=("broyden", "tpbv"), examples=EXAMPLES):
    """One figure per example, like the paper's Figs. 2-5: the body at the final pose reached
    at each iteration, its path, and the goal. Uses the `prefer` solver's plan at g = 9.8
    (the first solver run when that one was not). Returns the paths written."""
    from .. import plot

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for ex in examples:
        rows = [r for r in result.rows if r.example == ex.name and r.g == GRAVITIES[0]]
        if not rows:
            continue
        row = next((r for r in rows if (r.method, r.formulation) == tuple(prefer)), rows[0])
        body = result.bodies[ex.name]
        ends, samples = iterate_trajectories(bucket(body), row.plan)
        path = out_dir / f"{ex.name}.png"
        solver = f"{row.method}/{row.formulation}"
        title = f"{ex.name}: final pose at each iteration ({solver}; cf. paper {ex.figure})"
        landing = next(x.final_pose for x in result.landings if x.example == ex.name and x.g == row.g)
        plot.save_iterations(body, samples, len(ends.stop_time), ex.goal, path, title=title, landing=landing)
        paths.append(path)
    return paths
