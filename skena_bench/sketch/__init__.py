"""The sketch pipeline: occupancy -> layout -> route region -> low/high style -> markers -> checks."""

from skena_bench.core import SketchStyle
from skena_bench.sketch.markers import GOAL_COLOR, START_COLOR
from skena_bench.sketch.pipeline import Sketch, SketchConfig, SketchQualityError, SketchStages, draw_sketch, stages

__all__ = [
    "GOAL_COLOR",
    "START_COLOR",
    "Sketch",
    "SketchConfig",
    "SketchQualityError",
    "SketchStages",
    "SketchStyle",
    "draw_sketch",
    "stages",
]
