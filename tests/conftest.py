"""Tiny scenes built in the tests themselves, so no test ever waits for or skips on data."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile

import cv2
import numpy as np
import pytest

from skena_bench.scenes.types import Box, Mesh, Room, Scene

# The scene cache lives in a directory of this session, never the user's ~/.cache. Set at import
# time, in os.environ, so subprocesses the tests spawn (CLI runs, worker pools) inherit it too.
SCENE_CACHE = tempfile.mkdtemp(prefix="skena-bench-test-cache-")
os.environ["SKENA_BENCH_CACHE"] = SCENE_CACHE


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(SCENE_CACHE, ignore_errors=True)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for the page servers the tests start)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


WALL = 0.1
HEIGHT = 2.5


def box_room(x0: float, y0: float, x1: float, y1: float, room_id: int = 0, kind: str = "living room") -> Room:
    return Room(id=room_id, type=kind, polygon=((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def outer_walls(x0: float, y0: float, x1: float, y1: float) -> list[Box]:
    """Four walls whose inner faces lie on the rectangle's edges."""
    t = WALL
    return [
        Box(x0 - t, y0 - t, 0, x1 + t, y0, HEIGHT, color=(0.9, 0.1, 0.1)),
        Box(x0 - t, y1, 0, x1 + t, y1 + t, HEIGHT, color=(0.1, 0.9, 0.1)),
        Box(x0 - t, y0, 0, x0, y1, HEIGHT, color=(0.1, 0.1, 0.9)),
        Box(x1, y0, 0, x1 + t, y1, HEIGHT, color=(0.9, 0.9, 0.1)),
    ]


@pytest.fixture
def empty_room() -> Scene:
    """One 8 m x 6 m room, nothing inside: open floor."""
    return Scene(name="test-empty", walls=tuple(outer_walls(0, 0, 8, 6)), rooms=(box_room(0, 0, 8, 6),))


@pytest.fixture
def two_rooms() -> Scene:
    """Two 5 m x 4 m rooms side by side; the wall between them (x = 5) has a 0.9 m door at y in [0.3, 1.2]."""
    walls = outer_walls(0, 0, 10, 4)
    walls += [Box(4.95, 0, 0, 5.05, 0.3, HEIGHT), Box(4.95, 1.2, 0, 5.05, 4, HEIGHT)]
    return Scene(
        name="test-two-rooms",
        walls=tuple(walls),
        obstacles=(Box(1.0, 2.5, 0, 2.0, 3.5, 0.5, label="bed"), Box(7.5, 3.0, 0, 9.5, 3.6, 2.0, label="wardrobe")),
        rooms=(box_room(0, 0, 5, 4, 0, "bedroom"), box_room(5, 0, 10, 4, 1, "kitchen")),
    )


@pytest.fixture
def thin_wall_room() -> Scene:
    """A 10 m x 10 m room with a thin wall from (5, 0) up to (5, 6): paths from left to right go round its end."""
    walls = outer_walls(0, 0, 10, 10) + [Box(4.99, 0, 0, 5.01, 6.0, HEIGHT)]
    return Scene(name="test-thin-wall", walls=tuple(walls), rooms=(box_room(0, 0, 10, 10),))


def make_episode(scene: Scene, start: tuple[float, float], heading: float, goal: tuple[float, float]):
    """An episode in a test scene, with its true geodesic distance."""
    import math

    from skena_bench.dataset import Episode
    from skena_bench.nav import geodesic_distance

    grid = scene.navigability()
    return Episode(
        episode_id=f"{scene.name}:test",
        scene_id=scene.name,
        start_position=start,
        start_heading=heading,
        goal_position=goal,
        geodesic_distance=geodesic_distance(grid, start, goal),
        euclidean_distance=math.dist(start, goal),
        rooms=tuple(sorted({grid.room_at(*start), grid.room_at(*goal)})),
    )


def env_at(scene: Scene, start: tuple[float, float], heading: float, goal: tuple[float, float], **kwargs):
    """A ``SkeNaEnv(**kwargs)`` reset on an episode in ``scene``; (env, obs, info)."""
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(**kwargs)
    obs, info = env.reset(seed=0, options={"episode": make_episode(scene, start, heading, goal), "scene": scene})
    return env, obs, info


def centre_depth(obs) -> float:
    """Mean depth of the 2 x 2 pixels at the image centre, metres."""
    d = obs["depth"][..., 0]
    h, w = d.shape
    return float(d[h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1].mean())


def cube_mesh_scene() -> Scene:
    """A 1 m cube as a triangle mesh, beside one wall box."""
    v = np.array([[x, y, z] for z in (0, 1) for y in (1, 2) for x in (1, 2)], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return Scene(name="mesh", meshes=(Mesh(v, f),), walls=(Box(-0.1, -0.1, 0, 4, 0, 2),))


def user_drawing(blue: int = 1, purple: int = 1, arrow: bool = True) -> np.ndarray:
    """A drawing as a user makes one, RGB 400 x 300: two rooms, ``blue`` start discs (arrows up), ``purple`` goals."""
    from skena_bench.sketch import GOAL_COLOR, START_COLOR

    img = np.full((300, 400, 3), 255, np.uint8)
    cv2.rectangle(img, (30, 30), (370, 270), (20, 20, 20), 3)
    cv2.line(img, (200, 30), (200, 120), (20, 20, 20), 3)
    for k in range(blue):
        centre = (80 + 60 * k, 220)
        cv2.circle(img, centre, 9, START_COLOR, -1)
        if arrow:
            cv2.arrowedLine(img, centre, (centre[0], centre[1] - 35), START_COLOR, 4)  # pointing up
    for k in range(purple):
        cv2.circle(img, (320 - 50 * k, 70), 9, GOAL_COLOR, -1)
    return img


def write(directory, name: str, data) -> str:
    """``data`` (text, or JSON-ready) written to ``directory/name``, the folder made if need be; the path."""
    import json

    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


def evaluate(tmp_path, name: str = "r.json", **kwargs):
    """The runner's results for ``EvalConfig(**kwargs)`` on val_unseen_high at 32 px, written to ``tmp_path/name``."""
    from skena_bench.eval.runner import EvalConfig, run_eval

    config = EvalConfig(**{"split": "val_unseen_high", "out": str(tmp_path / name), "resolution": 32, **kwargs})
    return run_eval(config, progress=False)[0]


def write_agent(tmp_path, body: str, name: str = "agent.py"):
    """An agent file written from ``body`` (dedented); its path."""
    import textwrap

    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` is running (not gone, not a zombie), from /proc (Linux)."""
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")
