"""Geometry of the base layer: regular grids over boxes and the tiling helpers on them."""

from safe_explore.geometry.grid import INDEX_TOL, Grid

__all__ = ["INDEX_TOL", "Grid"]
