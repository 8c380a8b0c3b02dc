"""The frozen, versioned task configuration (SPEC section 1).

Every number that defines what an episode means lives here. Changing any of
them changes the task: bump ``TASK_VERSION`` so results of different task
versions are never ranked together.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from skena_bench.errors import InvalidArgument

TASK_VERSION = "2"
"""The default task: the paper's, whose sketch shows the start and goal markers only."""
TASK_VERSIONS = ("1", "2")
"""Every task this skena-bench runs. They differ only in the heading: task v1 draws a short arrow at the start
marker and gives its angle as the observation ``sketch_heading``; task v2, the paper's formulation, gives neither,
so the agent must align the sketch with what it sees."""


@dataclass(frozen=True)
class OdometryNoise:
    """Gaussian noise added to the reported odometry only; the true motion is exact."""

    forward_sigma: float = 0.0
    """Std of the error on each forward move, metres."""
    turn_sigma: float = 0.0
    """Std of the error on each turn (and on the heading after a move), radians."""

    @property
    def enabled(self) -> bool:
        """Whether any noise is applied."""
        return self.forward_sigma > 0.0 or self.turn_sigma > 0.0


@dataclass(frozen=True)
class CameraConfig:
    """The egocentric camera; depth and RGB share these intrinsics."""

    height: float = 0.88
    """Camera height above the floor, metres."""
    hfov_degrees: float = 79.0
    """Horizontal field of view, degrees."""
    width: int = 128
    """Image width, pixels (32..640)."""
    image_height: int = 128
    """Image height, pixels (32..640)."""
    min_depth: float = 0.5
    """Depth readings nearer than this read this value, metres."""
    max_depth: float = 5.0
    """Depth readings farther than this read this value, metres."""

    def __post_init__(self) -> None:
        for name in ("width", "image_height"):
            value = getattr(self, name)
            if not 32 <= value <= 640:
                raise InvalidArgument(f"camera {name}={value} is outside 32..640; pick a size in that range")
        if not 0.0 < self.min_depth < self.max_depth:
            raise InvalidArgument(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if not 1.0 <= self.hfov_degrees <= 170.0:
            raise InvalidArgument(f"hfov_degrees={self.hfov_degrees} must lie in 1..170")

    @property
    def vfov_degrees(self) -> float:
        """Vertical field of view implied by the hfov and the aspect ratio."""
        half = math.atan(math.tan(math.radians(self.hfov_degrees) / 2) * self.image_height / self.width)
        return math.degrees(2 * half)

    @property
    def focal_length_px(self) -> float:
        """Pinhole focal length in pixels (square pixels)."""
        return (self.width / 2) / math.tan(math.radians(self.hfov_degrees) / 2)


@dataclass(frozen=True)
class TaskConfig:
    """A SkeNa task (v2 by default, the paper's; v1 gives the start heading): the agent, its actions, the episode
    rules and the sensors."""

    agent_radius: float = 0.18
    """Radius of the agent's cylinder body, metres."""
    agent_height: float = 0.88
    """Height of the agent's cylinder body, metres."""
    forward_step: float = 0.25
    """Length of one MOVE_FORWARD, metres."""
    turn_degrees: float = 30.0
    """Angle of one TURN_LEFT or TURN_RIGHT, degrees."""
    max_steps: int = 500
    """Steps after which an episode is truncated (a failure)."""
    success_distance: float = 1.0
    """Geodesic distance to the goal under which STOP is a success, metres."""
    success_thresholds: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)
    """Extra success radii reported per episode, metres."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The depth (and optional RGB) camera."""
    rgb: bool = False
    """Whether the observation includes an RGB image."""
    sketch_size: int = 256
    """Side of the square sketch image, pixels."""
    odometry_noise: OdometryNoise = field(default_factory=OdometryNoise)
    """Noise on the reported odometry (none by default)."""
    grid_cell: float = 0.05
    """Navigability grid cell size used for geodesics, metres."""
    version: str = TASK_VERSION
    """Task version (``TASK_VERSIONS``); results of different versions are never ranked together."""

    def __post_init__(self) -> None:
        if self.version not in TASK_VERSIONS:
            raise InvalidArgument(f"task version {self.version!r}; this skena-bench runs task " +
                                  " and ".join(f"v{v}" for v in TASK_VERSIONS))  # fmt: skip
        if self.grid_cell > 0.05:
            raise InvalidArgument(f"grid_cell={self.grid_cell} m; SPEC requires cells of at most 0.05 m")
        if 360.0 % self.turn_degrees:
            raise InvalidArgument(f"turn_degrees={self.turn_degrees} must divide 360 so headings repeat exactly")
        if self.max_steps < 1:
            raise InvalidArgument("max_steps must be positive")
        if not 16 <= self.sketch_size <= 1024:
            raise InvalidArgument(f"sketch_size={self.sketch_size} must lie in 16..1024")

    @property
    def heading_given(self) -> bool:
        """Whether the sketch shows the start heading and the observation holds ``sketch_heading`` (task v1)."""
        return self.version == "1"

    @property
    def turns_per_revolution(self) -> int:
        """How many turns make a full circle."""
        return round(360.0 / self.turn_degrees)

    def with_resolution(self, width: int, height: int | None = None) -> TaskConfig:
        """A copy with another camera resolution (the task version is unchanged: resolution is a sensor option)."""
        camera = dataclasses.replace(self.camera, width=width, image_height=height or width)
        return dataclasses.replace(self, camera=camera)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field, for results files (tuples as lists, as JSON reads them back)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))
