"""Sketches of a scene's layout for an episode (today: the plain top-down drawing)."""

from skena_bench.sketch.topdown import SketchImage, View, draw_layout, draw_markers, layout_sketch

__all__ = ["SketchImage", "View", "draw_layout", "draw_markers", "layout_sketch"]
