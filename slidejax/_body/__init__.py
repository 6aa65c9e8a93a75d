"""The body: geometry, density regions, mass properties, grids, point supports and boundary."""

from ._body import Body

__all__ = ["Body"]
