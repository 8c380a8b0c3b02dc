"""The value types every layer shares: actions, episodes, sketch styles, file hashes.

The base layer, beside ``config.py``: no simulator, no scene, no drawing, so scenes,
sketches, the dataset, the env and the runner can all use these without importing
each other.
"""

from __future__ import annotations

import enum
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
"""The SkeNa actions (SPEC section 1)."""
ACTION_NAMES = {STOP: "STOP", MOVE_FORWARD: "MOVE_FORWARD", TURN_LEFT: "TURN_LEFT", TURN_RIGHT: "TURN_RIGHT"}


def as_action(value: Any) -> int | None:
    """``value`` as a SkeNa action (an integral scalar 0..3), or None when it is not one."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        a = int(value)
    elif isinstance(value, (bool, str, bytes)) or np.ndim(value) != 0:
        return None
    else:
        try:
            a = int(value)
            if float(value) != a:
                return None
        except (TypeError, ValueError, OverflowError):
            return None
    return a if a in ACTION_NAMES else None


class SketchStyle(str, enum.Enum):
    """Abstraction level of a sketch."""

    LOW = "low"
    HIGH = "high"


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_stem(episode_id: str) -> str:
    """An episode id made safe as a file name (no path separators or colons)."""
    return episode_id.replace("/", "_").replace(":", "_")


@dataclass(frozen=True)
class Episode:
    """One navigation task: a scene, a start pose and a goal."""

    episode_id: str
    """Unique within its split, e.g. ``proc-00017:000042``."""
    scene_id: str
    """Name of the scene (``Scene.name``)."""
    start_position: tuple[float, float]
    """Agent centre at the start, world metres."""
    start_heading: float
    """Start heading, radians, world frame (0 along +x, counter-clockwise)."""
    goal_position: tuple[float, float]
    """Goal point, world metres."""
    geodesic_distance: float
    """Shortest-path distance from start to goal for the agent's radius, metres."""
    euclidean_distance: float
    """Straight-line start-goal distance, metres."""
    rooms: tuple[int, ...] = ()
    """Ids of the rooms the shortest path crosses, in order."""
    scene_seed: int | None = None
    """Seed of the procedural scene (None for imported scenes)."""
    split: str | None = None
    """Dataset split, or None for freshly sampled episodes."""
    info: dict[str, Any] = field(default_factory=dict)
    """Anything else (sketch style, generator versions, ...)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "episode_id": self.episode_id,
            "scene_id": self.scene_id,
            "start_position": [round(v, 6) for v in self.start_position],
            "start_heading": round(self.start_heading, 6),
            "goal_position": [round(v, 6) for v in self.goal_position],
            "geodesic_distance": round(self.geodesic_distance, 6),
            "euclidean_distance": round(self.euclidean_distance, 6),
            "rooms": list(self.rooms),
            "scene_seed": self.scene_seed,
            "split": self.split,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Episode:
        """Inverse of ``to_dict``."""
        return cls(
            episode_id=d["episode_id"],
            scene_id=d["scene_id"],
            start_position=(float(d["start_position"][0]), float(d["start_position"][1])),
            start_heading=float(d["start_heading"]),
            goal_position=(float(d["goal_position"][0]), float(d["goal_position"][1])),
            geodesic_distance=float(d["geodesic_distance"]),
            euclidean_distance=float(d["euclidean_distance"]),
            rooms=tuple(int(r) for r in d.get("rooms", ())),
            scene_seed=d.get("scene_seed"),
            split=d.get("split"),
            info=dict(d.get("info", {})),
        )
