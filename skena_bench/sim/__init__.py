"""The simulator: PyBullet collision world, the agent body and its cameras."""

from skena_bench.sim.camera import Camera, Frame
from skena_bench.sim.world import World

__all__ = ["Camera", "Frame", "World"]
