"""The sliding body: geometry, density, friction coefficients and mass properties.

Coordinates: a body is given by polygon vertices in its own "as-given" frame; the body
frame is that frame shifted so that the centre of mass (COM) is the origin. Every array a
simulation needs (node cloud, edges, mass properties) is computed here, once, so that the
right-hand side of the ODE is a few vectorised reductions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

import slidejax._body._geometry as geo

from .._friction import AbstractFriction, CentredRule, LimitSurface, PointSupports
from ._assemble import assemble, assemble_compiled
from ._com_height import at_height as _at_height
from ._edges import edge_layout
from ._geometry import check_positive, is_concrete
from ._grid import grid
from ._points import point_fields


class Body(eqx.Module):
    """A flat rigid body sliding on a plane under Coulomb friction.

    Build one with `Body.polygon(...)` or `Body.regions(...)`, a standard shape
    (`rectangle`, `regular_polygon`, `disk`, `annulus`), or `Body.points(...)` for a body
    resting on discrete supports (friction at the feet only; `radius` is then a bound).
    All fields are arrays in the body frame (COM at the origin) unless named otherwise;
    `com` is in the as-given frame.

    **Fields:** `mu`, `g`, `mass`, `com` (2,), `inertia` (about the COM), `radius` (largest
    distance from the COM to a vertex), the node cloud `nodes` (N, 2) with `node_mass` (N,)
    and `node_smoothing2` (N,), the edges `edges` (E, 2, 2) with `edge_density` (E,) (an edge
    two regions share once, rho_i - rho_j: `edge_layout`, `_edges`), the region `outlines`,
    the `friction` strategy and `com_height` (m above the table: load transfer). The node
    cloud is the one the strategy asks for (`node_rule`); with a density function the mass
    properties come from a rule of their own (`_mass.MASS_RULE`), unless the strategy's
    `mass_from_cloud` says to take them from its cloud (`GaussQuadrature`).
    """

    mu: Float[Array, ""]
    g: Float[Array, ""]
    mass: Float[Array, ""]
    com: Float[Array, 2]
    inertia: Float[Array, ""]
    radius: Float[Array, ""]
    nodes: Float[Array, "n 2"]
    node_mass: Float[Array, " n"]
    node_smoothing2: Float[Array, " n"]
    edges: Float[Array, "e 2 2"]
    edge_density: Float[Array, " e"]
    outlines: tuple[Float[Array, "k 2"], ...]
    # What it takes to rebuild the body with new parameters (`replace`).
    triangles: Float[Array, "t 3 2"]
    triangle_region: Int[Array, " t"]
    region_density: Float[Array, " r"]
    density_params: Any
    density_fn: Callable | None = eqx.field(static=True)
    friction: AbstractFriction = eqx.field(static=True)
    com_height: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    load_transfer: bool = eqx.field(default=False, static=True)  # False: the paper's planar model
    edge_layout: Int[Array, "e 4"] = eqx.field(default_factory=lambda: jnp.zeros((0, 4), dtype=int))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def polygon(
        cls,
        vertices: Sequence[Sequence[float]] | np.ndarray,
        density: float | Callable = 200.0,
        mu: float = 0.5,
        g: float = 9.81,
        friction: AbstractFriction | None = None,
        density_params: Any = None,
        com_height: float = 0.0,
    ) -> Body:
        """A simple polygon, convex or not, vertices in either orientation.

        **Arguments:**
        - `vertices`: (n, 2) corners in the as-given frame, in boundary order.
        - `density`: mass per area (kg/m^2), a constant or a JAX-traceable function
          `rho(x, y)` of as-given coordinates (`rho(x, y, density_params)` when
          `density_params` is given, so that the parameters can be fitted).
        - `mu`, `g`: friction coefficient and gravity (m/s^2).
        - `friction`: a friction strategy; default `CentredRule()` (exact for any density).
          `GaussQuadrature()` is the paper's body-fixed cloud (App. B), `EdgeIntegrals()`
          the closed form for constant density.
        - `com_height`: the COM's height above the table (m); > 0 tilts the pressure with the
          friction (load transfer, `_friction._load_transfer`); 0 is the paper's planar model.
        """
        if callable(density):
            body = cls._build([(vertices, 1.0)], mu, g, friction, density, density_params)
        else:
            body = cls._build([(vertices, density)], mu, g, friction, None, None)
        return _at_height(body, com_height)

    @classmethod
    def regions(
        cls,
        regions: Sequence[tuple[Sequence[Sequence[float]], float]],
        mu: float = 0.5,
        g: float = 9.81,
        friction: AbstractFriction | None = None,
        com_height: float = 0.0,
    ) -> Body:
        """Piecewise-constant density over non-overlapping polygons `[(vertices, rho), ...]`.

        Example, the paper's uneven rectangle:
        `Body.regions([([(0, 0), (.1, 0), (.1, .1), (0, .1)], 100.0),
                       ([(.1, 0), (.2, 0), (.2, .1), (.1, .1)], 200.0)])`
        """
        if isinstance(regions, (str, bytes)) or len(regions) == 0:
            raise ValueError("regions must be a non-empty list of (vertices, density) pairs")
        return _at_height(cls._build(regions, mu, g, friction, None, None), com_height)

    @classmethod
    def grid(
        cls, outline_or_size, nx: int, ny: int, densities=200.0, mu=0.5, g=9.81, friction=None, com_height=0.0
    ) -> Body:
        """nx x ny cells of constant density over a `(w, h)` rectangle or a polygon outline, one
        region each (`_grid.grid`); `region_density` holds the cells' densities, row by row."""
        return _at_height(grid(cls, outline_or_size, nx, ny, densities, mu, g, friction), com_height)

    # ------------------------------------------------------------------ standard shapes
    # density, mu, g, friction and com_height are those of `Body.polygon`.
    @classmethod
    def rectangle(
        cls, w: float, h: float, density=200.0, mu=0.5, g=9.81, friction=None, com_height=0.0
    ) -> Body:
        """A w x h rectangle, as-given corners (0, 0), (w, 0), (w, h), (0, h) (the paper's)."""
        _check_size("rectangle width w", w)
        _check_size("rectangle height h", h)
        return cls.polygon(
            [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)], density, mu, g, friction, None, com_height
        )

    @classmethod
    def regular_polygon(
        cls, n: int, radius: float, density=200.0, mu=0.5, g=9.81, friction=None, com_height=0.0
    ) -> Body:
        """A regular n-gon of circumradius `radius`, centred on the origin, a vertex at angle 0."""
        return cls.polygon(_ngon(n, radius, "regular_polygon"), density, mu, g, friction, None, com_height)

    @classmethod
    def disk(
        cls, radius: float, sides: int = 64, density=200.0, mu=0.5, g=9.81, friction=None, com_height=0.0
    ) -> Body:
        """A disk as the inscribed regular polygon of `sides` sides, centred on the origin.

        Its area falls short of pi r^2 by the relative amount 1 - sin(2 pi/n) n/(2 pi), about
        (2 pi/n)^2/6 (1.6e-3 for 64 sides), and its inertia about the COM by about twice that.
        """
        return cls.polygon(_ngon(sides, radius, "disk", "sides"), density, mu, g, friction, None, com_height)

    @classmethod
    def annulus(
        cls, r_in: float, r_out: float, sides=64, density=200.0, mu=0.5, g=9.81, friction=None, com_height=0.0
    ) -> Body:
        """A ring r_in < r < r_out centred on the origin: `sides` trapezoid regions between
        two inscribed regular polygons. Area and inertia fall short of the round ring's as
        for `disk`, by about (2 pi/n)^2/6 and twice that."""
        _check_size("annulus r_in", r_in)
        outer = _ngon(sides, r_out, "annulus", "sides")
        if not float(r_in) < float(r_out):
            raise ValueError(f"annulus needs r_in < r_out, got r_in={r_in}, r_out={r_out}")
        inner = outer * (float(r_in) / float(r_out))
        nxt = np.roll(np.arange(len(outer)), -1)
        regions = [([inner[k], outer[k], outer[nxt[k]], inner[nxt[k]]], density) for k in range(len(outer))]
        return cls.regions(regions, mu, g, friction, com_height)

    @classmethod
    def points(
        cls,
        points,
        loads=None,
        mass: float = 1.0,
        inertia=None,
        mu: float = 0.5,
        g: float = 9.81,
        *,
        com=None,
        outline=None,
        friction: PointSupports | None = None,
        com_height: float = 0.0,
    ) -> Body:
        """A body resting on discrete supports (feet), friction acting only there.

        **Arguments:**
        - `points`: (n, 2) supports, n >= 2, in the as-given frame.
        - `loads`: fractions f_i > 0 of the weight on each support, summing to 1 (newtons:
          divide by m g). None: from `com` for up to 3 supports (statics), or equal loads.
        - `mass` (kg); `inertia` about the COM (kg m^2), None: the mass at the supports,
          m sum f_i |p_i - com|^2.
        - `com`: None means the load-weighted centroid sum f_i p_i, which is where a flat
          body's COM must be for it to rest on the supports; given with loads it must agree.
        - `outline`: the object's shape for striking and plotting (as-given frame), None:
          the supports' convex hull.
        - `friction`: `PointSupports(smoothing)`, the regularised Coulomb law at the feet;
          `com_height` (m), as `polygon`'s: the loads then tilt with the friction.

        Example, a tripod: `Body.points([(0, 0), (0.3, 0), (0.1, 0.2)], [0.3, 0.3, 0.4], 2.0, 0.02)`
        """
        fields = point_fields(points, loads, mass, inertia, mu, g, com, outline, friction)
        body = cls(
            **fields,
            node_smoothing2=jnp.zeros(len(fields["nodes"])),
            edges=jnp.zeros((0, 2, 2)),
            edge_density=jnp.zeros((0,)),
            triangles=jnp.zeros((0, 3, 2)),
            triangle_region=jnp.zeros((0,), dtype=int),
            region_density=jnp.zeros((0,)),
            density_params=None,
            density_fn=None,
        )
        return _at_height(body, com_height)

    @classmethod
    def _build(cls, regions, mu, g, friction, density_fn, density_params) -> Body:
        friction = CentredRule() if friction is None else friction
        if not isinstance(friction, AbstractFriction) or isinstance(friction, PointSupports):
            raise ValueError(
                "friction must be a strategy for a contact area, e.g. CentredRule() (the default), "
                f"GaussQuadrature(...) or EdgeIntegrals(), got {friction!r} "
                "(PointSupports is for Body.points)"
            )
        if density_fn is not None and not friction.accepts_density_function():
            raise ValueError(
                f"{type(friction).__name__} needs piecewise-constant density; use CentredRule() "
                "(the default) for a density function, or Body.regions for constant pieces"
            )
        check_positive("mu", mu, "the friction coefficient is positive")
        check_positive("g", g, "gravity is positive, in m/s^2")
        outlines, tris, tri_region, rhos = [], [], [], []
        for k, region in enumerate(regions):
            try:
                verts, rho = region
            except (TypeError, ValueError):
                raise ValueError(f"region {k} must be a (vertices, density) pair, got {region!r}") from None
            what = "vertices" if len(regions) == 1 else f"region {k} vertices"
            v = geo.validate_polygon(geo.as_vertices(verts, what), what)
            name = "density" if len(regions) == 1 else f"region {k} density"
            check_positive(name, rho, "density is mass per area in kg/m^2")
            outlines.append(v)
            idx = geo.triangulate(v)
            tris.append(v[idx])
            tri_region += [k] * len(idx)
            rhos.append(rho)
        for i in range(len(tris)):
            for j in range(i + 1, len(tris)):
                shared = geo.overlap_area(tris[i], tris[j])
                if shared > 1e-9 * min(abs(geo.signed_area(outlines[i])), abs(geo.signed_area(outlines[j]))):
                    raise ValueError(
                        f"regions {i} and {j} overlap (shared area {shared:.3g} m^2); "
                        "regions must only touch along their edges"
                    )
        layout = edge_layout(outlines)
        if density_fn is None and all(map(is_concrete, (mu, g, *rhos))):
            # through an executable kept on disk: a new process loads it and traces nothing
            fields = assemble_compiled(
                triangles=np.concatenate(tris),
                triangle_region=np.array(tri_region),
                region_density=np.asarray(rhos, dtype=float),
                outlines=outlines,
                mu=mu,
                g=g,
                friction=friction,
                layout=layout,
            )
            body = Body(**fields, density_params=None, density_fn=None, friction=friction)
        else:
            body = _assemble(
                triangles=jnp.asarray(np.concatenate(tris)),
                triangle_region=jnp.asarray(np.array(tri_region)),
                region_density=jnp.asarray(rhos, dtype=jnp.result_type(float)),
                outlines=tuple(jnp.asarray(o) for o in outlines),
                mu=jnp.asarray(mu, dtype=float),
                g=jnp.asarray(g, dtype=float),
                friction=friction,
                density_fn=density_fn,
                params=density_params,
                layout=jnp.asarray(layout),
            )
        if density_fn is not None and is_concrete(body.node_mass):
            if not np.all(np.isfinite(body.node_mass)) or not np.all(body.node_mass > 0):
                raise ValueError(
                    "the density function must be finite and > 0 over the whole polygon "
                    "(it is not at some quadrature node)"
                )
        return body

    # ------------------------------------------------------------------ derived bodies
    def replace(self, *, mu=None, g=None, region_density=None, density_params=None, com_height=None) -> Body:
        """The same shape with new parameters, traceable (for gradients and fitting). A
        `com_height`, 0 included, turns load transfer on (its derivative at 0 exists)."""
        if com_height is not None:
            body = self.replace(mu=mu, g=g, region_density=region_density, density_params=density_params)
            return _at_height(body, com_height, always=True)
        if isinstance(self.friction, PointSupports):
            return self._replace_points(mu, g, region_density, density_params)
        rebuilt = _assemble(
            triangles=self.triangles,
            triangle_region=self.triangle_region,
            region_density=self.region_density if region_density is None else jnp.asarray(region_density),
            outlines=tuple(o + self.com for o in self.outlines),
            mu=self.mu if mu is None else jnp.asarray(mu, dtype=float),
            g=self.g if g is None else jnp.asarray(g, dtype=float),
            friction=self.friction,
            density_fn=self.density_fn,
            params=self.density_params if density_params is None else density_params,
            layout=self.edge_layout,
        )
        return dataclasses.replace(rebuilt, com_height=self.com_height, load_transfer=self.load_transfer)

    def with_friction(self, friction) -> Body:
        """This body (shape, density, mu, g, mass properties) with another friction strategy,
        e.g. a fitted limit surface: `body.with_friction(LimitSurface.fit(body, "quartic"))`."""
        if not isinstance(friction, AbstractFriction):
            raise ValueError(f"friction must be a friction strategy (AbstractFriction), got {friction!r}")
        if isinstance(self.friction, PointSupports) and not isinstance(
            friction, (PointSupports, LimitSurface)
        ):
            raise ValueError("a Body.points body has no contact area: use PointSupports or a LimitSurface")
        # A limit surface reads only mu, g, mass and inertia: keep every precomputed array.
        body = dataclasses.replace(self, friction=friction)
        if not (isinstance(self.friction, PointSupports) or isinstance(friction, LimitSurface)):
            body = body.replace()  # rebuild what it precomputes
        return _at_height(body, self.com_height, always=True) if self.load_transfer else body

    def _replace_points(self, mu, g, region_density, density_params) -> Body:
        if region_density is not None or density_params is not None:
            raise ValueError("a Body.points body has no density; replace(mu=..., g=...) only")
        mu = self.mu if mu is None else jnp.asarray(mu, dtype=self.mu.dtype)
        g = self.g if g is None else jnp.asarray(g, dtype=self.g.dtype)
        return eqx.tree_at(lambda b: (b.mu, b.g), self, (mu, g))

    @property
    def radius_of_gyration(self) -> Float[Array, ""]:
        """L = sqrt(I / m): converts spin to a speed in the stop criterion."""
        return jnp.sqrt(self.inertia / self.mass)

    @property
    def area(self) -> Float[Array, ""] | int:
        """The area of the outlines (0 for a `Body.points` body without one)."""
        return sum(
            0.5 * jnp.sum(o[:, 0] * jnp.roll(o[:, 1], -1) - jnp.roll(o[:, 0], -1) * o[:, 1])
            for o in self.outlines
        )


def _check_size(name: str, value):
    if isinstance(value, jax.core.Tracer):
        raise ValueError(f"{name} must be a concrete number: the shape is built once, in NumPy")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in m, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0 (in m), got {value!r}")


def _ngon(n, radius, what: str, count: str = "n") -> np.ndarray:
    """Regular polygon vertices, counter-clockwise, vertex 0 at angle 0."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3:
        raise ValueError(f"{what} {count} must be an integer >= 3 (sides of the polygon), got {n!r}")
    _check_size(f"{what} radius", radius)
    t = 2 * np.pi * np.arange(n) / n
    return float(radius) * np.stack([np.cos(t), np.sin(t)], axis=-1)


@eqx.filter_jit  # one compile per shape: eager dispatch of these small ops costs seconds
def _assemble(*, friction, density_fn, params, **arrays) -> Body:
    """The body of `_assemble.assemble`'s arrays, as traceable code."""
    fields = assemble(friction=friction, density_fn=density_fn, params=params, **arrays)
    return Body(**fields, density_params=params, density_fn=density_fn, friction=friction)
