"""Pictures a person can look at: coloured PLY clouds and bird's-eye-view PNGs in the paper's colours."""

from __future__ import annotations

from tenext.viz.bev import write_bev_png
from tenext.viz.colors import CLASS_COLORS, point_classes
from tenext.viz.ply import write_colored_ply

__all__ = ["CLASS_COLORS", "point_classes", "write_bev_png", "write_colored_ply"]
