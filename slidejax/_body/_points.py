"""Bodies resting on discrete supports (a tripod, a chair): loads, COM, inertia, outline.

Everything here is NumPy at the Python boundary and checks that the data describe a body in
static equilibrium on a flat table:

- The normal loads are fractions of the weight, N_i = f_i m g, f_i > 0, sum f_i = 1.
- Moment balance about horizontal axes through the COM, sum N_i (p_i - com) = 0, makes the
  COM the load-weighted centroid of the supports. So either one implies the other: loads
  give the COM; a COM over three supports (or fewer) gives the loads; both given must agree.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import slidejax._body._geometry as geo

from .._friction import PointSupports
from ._geometry import check_positive


def _hull(p: np.ndarray) -> np.ndarray | None:
    """Convex hull, counter-clockwise (monotone chain); None when it has no area."""
    pts = np.unique(p, axis=0)
    if len(pts) < 3:
        return None

    def half(seq):
        out = []
        for q in seq:
            while len(out) >= 2 and geo._cross(out[-2], out[-1], q) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(pts), half(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 3 and abs(geo.signed_area(hull)) > 0 else None


def _as_points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points must be a sequence of (x, y) support positions: {e}") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), one (x, y) row per support; got {p.shape}")
    if len(p) < 2:
        raise ValueError(
            "a body needs at least 2 supports: friction at a single support under the COM exerts no "
            "torque about it, so a spin would never stop"
        )
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain non-finite numbers (NaN or inf): give finite coordinates in m")
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.diag(np.full(len(p), np.inf))
    if np.any(d <= 1e-12 * (np.max(np.abs(p)) or 1.0)):
        i, j = np.argwhere(d <= 1e-12 * (np.max(np.abs(p)) or 1.0))[0]
        raise ValueError(
            f"supports {i} and {j} are at the same point {tuple(p[i])}; merge them, adding loads"
        )
    return p


def _loads_from_com(p: np.ndarray, com: np.ndarray) -> np.ndarray:
    """The static loads that hold the COM over the supports (determinate for n <= 3)."""
    n = len(p)
    scale = float(np.max(np.abs(p - com))) or 1.0
    if n > 3:
        raise ValueError(
            f"with {n} supports the loads are statically indeterminate: give loads= (fractions of "
            "the weight on each support) as well as, or instead of, com="
        )
    # Barycentric coordinates: sum f_i p_i = com, sum f_i = 1 (least squares for n < 3).
    a = np.vstack([p.T, np.ones(n)])
    f, *_ = np.linalg.lstsq(a, np.concatenate([com, [1.0]]), rcond=None)
    if np.linalg.norm(a @ f - np.concatenate([com, [1.0]])) > 1e-9 * scale or np.any(f <= 0):
        raise ValueError(
            f"the COM {tuple(com)} is not strictly inside the supports' convex hull, so the body "
            "would tip: move com= or the points="
        )
    return f


def support_model(points, loads, mass, inertia, com, outline) -> dict:
    """Validated supports (as-given frame): points, load fractions, COM, inertia, outline.

    `inertia` None means the mass sits at the supports: I = m sum f_i |p_i - com|^2.
    `outline` None means the supports' convex hull (None when the supports are collinear).
    """
    p = _as_points(points)
    scale = float(np.max(np.abs(p - p.mean(axis=0)))) or 1.0
    if loads is not None:
        f = np.asarray(loads, dtype=np.float64)
        if f.shape != (len(p),):
            raise ValueError(f"loads must have one entry per support, shape ({len(p)},); got {f.shape}")
        if not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ValueError(f"loads must be finite and > 0 (every support carries weight), got {f}")
        if abs(f.sum() - 1.0) > 1e-6:
            raise ValueError(
                f"loads are fractions of the weight carried by each support and must sum to 1 "
                f"(got sum {f.sum():.6g}); loads in newtons: divide them by m g"
            )
        f = f / f.sum()
        centroid = f @ p
        if com is not None:
            c = np.asarray(com, dtype=np.float64)
            if c.shape != (2,) or np.linalg.norm(c - centroid) > 1e-9 * scale:
                raise ValueError(
                    f"com {com} is not the load-weighted centroid of the supports {tuple(centroid)}: "
                    "a flat body on a table is in equilibrium only there; fix loads or com, or give only one"
                )
        com = centroid
    elif com is not None:
        com = np.asarray(com, dtype=np.float64)
        if com.shape != (2,) or not np.all(np.isfinite(com)):
            raise ValueError(f"com must be a finite (x, y) pair, got {com!r}")
        f = _loads_from_com(p, com)
    else:
        f = np.full(len(p), 1.0 / len(p))
        com = p.mean(axis=0)
    hull = None
    if outline is not None:
        hull = geo.validate_polygon(geo.as_vertices(outline, "outline"), "outline")
    elif len(p) >= 3:
        hull = _hull(p)
    r2 = np.sum((p - com) ** 2, axis=-1)
    reach = [np.sqrt(r2.max())] + ([np.max(np.linalg.norm(hull - com, axis=-1))] if hull is not None else [])
    return dict(
        points=p,
        fractions=f,
        com=com,
        moment2=float(f @ r2),  # L_p^2 = sum f_i |r_i|^2
        foot_reach=float(np.sqrt(r2.max())),
        reach=float(max(reach)),
        outline=hull,
    )


def point_fields(points, loads, mass, inertia, mu, g, com, outline, friction) -> dict:
    """The `Body` fields of `Body.points` (see its docstring): the node cloud is the feet,
    node_mass f_i m, and the friction `PointSupports`."""
    friction = PointSupports() if friction is None else friction
    if not isinstance(friction, PointSupports):
        raise ValueError(f"Body.points takes friction=PointSupports(...), got {friction!r}")
    check_positive("mu", mu, "the friction coefficient is positive")
    check_positive("g", g, "gravity is positive, in m/s^2")
    check_positive("mass", mass, "the mass is in kg")
    model = support_model(points, loads, mass, inertia, com, outline)
    mass = jnp.asarray(mass, dtype=jnp.result_type(float))
    if inertia is None:
        inertia = mass * model["moment2"]
    check_positive("inertia", inertia, "the moment of inertia about the COM is in kg m^2")
    inertia = jnp.asarray(inertia, dtype=mass.dtype)
    com = jnp.asarray(model["com"])
    # `time_bound` takes the friction power to be at least m S (L / radius) / sqrt(2). At
    # feet it is at least m S min(1, L_p^2 / (L r_feet)) / sqrt(2), L_p^2 = sum f_i |r_i|^2
    # (the power bounds m |v| and |w| m L_p^2 / r_feet): so radius >= max(L, L^2 r_feet / L_p^2).
    l2 = inertia / mass
    radius = jnp.maximum(
        model["reach"], jnp.maximum(jnp.sqrt(l2), l2 * model["foot_reach"] / model["moment2"])
    )
    hull = model["outline"]
    return dict(
        mu=jnp.asarray(mu, dtype=mass.dtype), g=jnp.asarray(g, dtype=mass.dtype), friction=friction,
        mass=mass, com=com, inertia=inertia, radius=radius,
        nodes=jnp.asarray(model["points"]) - com, node_mass=mass * jnp.asarray(model["fractions"]),
        outlines=() if hull is None else (jnp.asarray(hull) - com,),
    )  # fmt: skip
