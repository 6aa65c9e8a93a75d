"""A slidejax body as a Drake hydroelastic model: mesh, plant and one launch.

The body is a prism: its contact face tessellated into triangles no longer than `cell` (a
rigid hydroelastic mesh, friction at each polygon's centroid), on a compliant hydroelastic
half-space; the COM `com_height` above the contact face. Only `benchmarks/drake_crosscheck.py`
imports this (it needs `pip install "slidejax[crosscheck]"`).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import slidejax._body._geometry as geo

# The settings: TAMSI at dt 1e-4, stiction tolerance 1e-4 m/s, modulus 1e7 Pa.
SETTINGS = dict(
    time_step=1e-4,
    discrete_contact_approximation="tamsi",
    stiction_tolerance=1e-4,
    hydroelastic_modulus=1e7,
    slab_thickness=0.1,  # m: pressure = modulus * depth / slab (the half-space's field)
    # s/m: Hunt-Crossley damping of the settling. Drake's dissipation also brakes the slide
    # of a pitched body, in proportion to it (0.6 % at 5 s/m with a 5 mm COM height).
    hunt_crossley_dissipation=1.0,
    cell=0.01,  # m: the contact face's grid (a 0.2 x 0.1 box: 20 x 10 squares, 400 triangles)
    settle=0.03,  # s at rest before each launch, from the static penetration
)
STOP_SPEED = 1e-4  # m/s: slidejax's stop speed; Drake's stop is where its speed crosses it


def _grid_pieces(tri: np.ndarray, cell: float) -> list[np.ndarray]:
    """The convex counter-clockwise polygon `tri` cut by the square grid of spacing `cell`
    (the body frame's axes, as a 20 x 10 box), each piece fanned into triangles."""
    lo, hi = tri.min(axis=0), tri.max(axis=0)
    out = []
    for i in range(int(math.floor(lo[0] / cell)), int(math.ceil(hi[0] / cell))):
        for j in range(int(math.floor(lo[1] / cell)), int(math.ceil(hi[1] / cell))):
            x0, y0 = i * cell, j * cell
            square = np.array([[x0, y0], [x0 + cell, y0], [x0 + cell, y0 + cell], [x0, y0 + cell]])
            piece = geo._clip(square, tri)
            if len(piece) >= 3 and abs(geo.signed_area(piece)) > 1e-12 * cell**2:
                out += [np.array([piece[0], piece[k], piece[k + 1]]) for k in range(1, len(piece) - 1)]
    return out


def prism_mesh(outlines, cell: float, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Vertices and faces (0-based) of the prism over the union of `outlines` (body frame,
    counter-clockwise), the contact face at z0 tessellated to `cell`, and its triangle count."""
    verts, faces = [], []

    def add(tri3):
        base = len(verts)
        verts.extend(tri3)
        faces.append([base, base + 1, base + 2])

    bottom = 0
    edges = {}
    for o in outlines:
        o = np.asarray(o, dtype=float)
        if geo.signed_area(o) < 0:
            o = o[::-1]
        tris = o[geo.triangulate(o)]
        for part in [o] if geo._is_convex(o) else tris:  # convex: fewer, larger pieces
            for small in _grid_pieces(part, cell):  # facing down: clockwise seen from above
                add([(*small[0], z0), (*small[2], z0), (*small[1], z0)])
                bottom += 1
        for tri in tris:
            add(
                [(*tri[0], z1), (*tri[1], z1), (*tri[2], z1)]
                if geo.signed_area(tri) > 0
                else [(*tri[0], z1), (*tri[2], z1), (*tri[1], z1)]
            )
        for k in range(len(o)):
            a, b = tuple(np.round(o[k], 12)), tuple(np.round(o[(k + 1) % len(o)], 12))
            if (b, a) in edges:
                del edges[(b, a)]  # shared by two regions: no wall inside the body
            else:
                edges[(a, b)] = (o[k], o[(k + 1) % len(o)])
    for a, b in edges.values():
        add([(*a, z0), (*b, z0), (*b, z1)])
        add([(*a, z0), (*b, z1), (*a, z1)])
    return np.array(verts), np.array(faces), bottom


@dataclasses.dataclass
class DrakeSlide:
    """A built Drake diagram for one body at one COM height, relaunched from rest."""

    simulator: object
    plant: object
    body: object
    settled: np.ndarray
    triangles: int
    radius_of_gyration: float
    # the last launch's slowest stretch: (its simulated start, wall seconds per simulated ms),
    # to find where a pathologically slow launch spends its time; creep_s: the wall seconds of
    # its last 10 ms, the creep after the stop
    slowest: tuple[float, float] = (0.0, 0.0)
    creep_s: float = 0.0

    def launch(self, velocity, t_max: float, path: list | None = None):
        """Final pose (x, y, theta) and the stop time of one launch from rest at the origin;
        `path`, when given, collects (t, x, y, theta) every millisecond."""
        from pydrake.all import SpatialVelocity

        ctx = self.simulator.get_mutable_context()
        ctx.SetTime(0.0)
        pctx = self.plant.GetMyMutableContextFromRoot(ctx)
        self.plant.SetPositions(pctx, self.settled)
        vx, vy, w = (float(v) for v in velocity)
        self.plant.SetFreeBodySpatialVelocity(self.body, SpatialVelocity(w=[0, 0, w], v=[vx, vy, 0]), pctx)
        self.simulator.Initialize()
        dt = SETTINGS["time_step"]
        t, s_prev, t_stop = 0.0, self._speed(pctx), None
        self.slowest = (0.0, 0.0)
        while t < t_max:
            # 1 ms chunks while fast, single steps near the stop to time it
            chunk = dt if s_prev < 5e-3 else 10 * dt
            wall = time.perf_counter()
            self.simulator.AdvanceTo(t + chunk)
            wall = (time.perf_counter() - wall) * 1e-3 / chunk  # per ms simulated
            if wall > self.slowest[1]:
                self.slowest = (t, wall)
            t += chunk
            s = self._speed(pctx)
            if path is not None:
                path.append((t, *self._pose(pctx)))
            if s < STOP_SPEED:
                t_stop = t - chunk * (STOP_SPEED - s) / (s_prev - s) if s_prev > s else t
                break
            s_prev = s
        wall = time.perf_counter()
        self.simulator.AdvanceTo(t + 0.01)  # the rest of the creep below the stop speed
        self.creep_s = time.perf_counter() - wall
        return self._pose(pctx), (math.nan if t_stop is None else t_stop)

    def _pose(self, pctx) -> np.ndarray:
        pose = self.plant.EvalBodyPoseInWorld(pctx, self.body)
        xyz = pose.translation()
        return np.array([xyz[0], xyz[1], pose.rotation().ToRollPitchYaw().yaw_angle()])

    def _speed(self, pctx) -> float:
        v = self.plant.EvalBodySpatialVelocityInWorld(pctx, self.body)
        lin, ang = v.translational(), v.rotational()
        return math.sqrt(lin[0] ** 2 + lin[1] ** 2 + (self.radius_of_gyration * ang[2]) ** 2)


def build(body, com_height: float, thickness: float | None = None) -> DrakeSlide:
    """The Drake model of a slidejax `body` (its mass, inertia, shape, mu, g) with its COM
    `com_height` above the contact face, the prism `thickness` thick (default max(2h, 1 cm))."""
    from pydrake.all import (
        AddCompliantHydroelasticPropertiesForHalfSpace,
        AddContactMaterial,
        AddMultibodyPlant,
        AddRigidHydroelasticProperties,
        CoulombFriction,
        DiagramBuilder,
        HalfSpace,
        Mesh,
        MultibodyPlantConfig,
        ProximityProperties,
        RigidTransform,
        RotationalInertia,
        Simulator,
        SpatialInertia,
    )

    s = SETTINGS
    thickness = max(2 * com_height, 0.01) if thickness is None else thickness
    z0, z1 = -com_height, thickness - com_height
    verts, faces, triangles = prism_mesh([np.asarray(o) for o in body.outlines], s["cell"], z0, z1)
    path = Path(tempfile.mkdtemp()) / "body.obj"
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in verts] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces
    ]
    path.write_text("\n".join(lines) + "\n")

    builder = DiagramBuilder()
    config = MultibodyPlantConfig(
        time_step=s["time_step"],
        contact_model="hydroelastic",
        discrete_contact_approximation=s["discrete_contact_approximation"],
        stiction_tolerance=s["stiction_tolerance"],
    )
    plant, _ = AddMultibodyPlant(config, builder)
    mass, g, mu = float(body.mass), float(body.g), float(body.mu)
    nodes, nm = np.asarray(body.nodes), np.asarray(body.node_mass)
    jxx, jyy, jxy = (float(np.sum(nm * a * b)) for a, b in ((nodes[:, 0],) * 2, (nodes[:, 1],) * 2, nodes.T))
    dz2 = mass * (thickness**2 / 12 + (thickness / 2 - com_height) ** 2)  # prism's own z spread
    inertia = RotationalInertia(jyy + dz2, jxx + dz2, float(body.inertia), -jxy, 0.0, 0.0)
    obj = plant.AddRigidBody("object", SpatialInertia.MakeFromCentralInertia(mass, np.zeros(3), inertia))
    props = ProximityProperties()
    AddContactMaterial(s["hunt_crossley_dissipation"], None, CoulombFriction(mu, mu), props)
    AddRigidHydroelasticProperties(props)
    plant.RegisterCollisionGeometry(obj, RigidTransform(), Mesh(str(path)), "object", props)
    ground = ProximityProperties()
    AddContactMaterial(s["hunt_crossley_dissipation"], None, CoulombFriction(mu, mu), ground)
    AddCompliantHydroelasticPropertiesForHalfSpace(s["slab_thickness"], s["hydroelastic_modulus"], ground)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "table", ground)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -g])
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ctx = simulator.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    area = float(body.area)
    depth = mass * g * s["slab_thickness"] / (s["hydroelastic_modulus"] * area)  # static penetration
    plant.SetFreeBodyPose(pctx, obj, RigidTransform([0.0, 0.0, com_height - depth]))
    simulator.Initialize()
    simulator.AdvanceTo(s["settle"])
    settled = plant.GetPositions(pctx).copy()
    settled[4:6] = 0.0  # back over the origin (quaternion, then x, y, z)
    l = math.sqrt(float(body.inertia) / mass)
    return DrakeSlide(simulator, plant, obj, settled, triangles, l)
