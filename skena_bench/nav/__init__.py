"""Navigation: geodesic distances and the shortest-path expert."""

from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from skena_bench.nav.expert import ShortestPathExpert
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField, geodesic_distance, shortest_path

__all__ = [
    "MOVE_FORWARD",
    "STOP",
    "TURN_LEFT",
    "TURN_RIGHT",
    "GeodesicCache",
    "GeodesicField",
    "ShortestPathExpert",
    "geodesic_distance",
    "shortest_path",
]
