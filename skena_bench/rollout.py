"""Roll out a simple policy in freshly sampled episodes and collect per-episode metrics.

This is the main job until the benchmark runner lands: it exercises the whole
stack (scene, world, camera, geodesics, env, metrics) and writes a JSON file
with every episode's record and the aggregates.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

import skena_bench
from skena_bench.env import SkeNaEnv
from skena_bench.metrics import aggregate
from skena_bench.nav.expert import ShortestPathExpert

PolicyName = Literal["expert", "random"]


@dataclass(frozen=True)
class RolloutConfig:
    """Options of ``skena-bench rollout``."""

    agent: PolicyName = "expert"
    """``expert`` (privileged shortest-path follower) or ``random`` (uniform over the four actions)."""
    episodes: int = 5
    """How many fresh episodes to play."""
    seed: int = 0
    """Episode ``i`` is reset with seed ``seed + i``."""
    resolution: int = 128
    """Depth camera resolution, pixels."""
    renderer: Literal["tiny", "egl"] = "tiny"
    """PyBullet renderer."""


def _policy(name: PolicyName, env: SkeNaEnv, seed: int) -> Callable[[dict[str, Any]], int]:
    if name == "expert":
        assert env.scene is not None
        expert = ShortestPathExpert(env.scene.navigability(env.task.agent_radius, env.task.grid_cell), env.task)
        return lambda obs: expert.act(env.geodesic, *env.position, env.yaw)
    if name == "random":
        rng = np.random.default_rng(seed)
        return lambda obs: int(rng.integers(4))
    raise ValueError(f"unknown policy {name!r}; choose 'expert' or 'random'")


def run_rollouts(config: RolloutConfig, progress: bool = True) -> dict[str, Any]:
    """Play ``config.episodes`` episodes; the per-episode records and their aggregates."""
    if config.episodes < 1:
        raise ValueError("episodes must be at least 1")
    env = SkeNaEnv(resolution=config.resolution, renderer=config.renderer)
    records = []
    started = datetime.now(timezone.utc)
    bar = tqdm(range(config.episodes), desc=f"{config.agent}", disable=not progress, unit="ep")
    for i in bar:
        t0 = time.perf_counter()
        obs, info = env.reset(seed=config.seed + i)
        act = _policy(config.agent, env, config.seed + i)
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                break
        assert env.episode is not None
        record = {
            "episode_id": env.episode.episode_id,
            "scene_id": env.episode.scene_id,
            **{k: info[k] for k in ("success", "spl", "soft_spl", "dtg", "geodesic_distance", "path_length")},
            **{k: info[k] for k in ("steps", "collisions", "called_stop", "success_at")},
            "wall_time": time.perf_counter() - t0,
        }
        records.append(record)
        sr = 100 * np.mean([r["success"] for r in records])
        spl = 100 * np.mean([r["spl"] for r in records])
        bar.set_postfix(SR=f"{sr:.1f}", SPL=f"{spl:.1f}")
    env.close()
    return {
        "kind": "skena-bench rollout",
        "skena_bench_version": skena_bench.__version__,
        "task_version": env.task.version,
        "task": env.task.to_dict(),
        "agent": config.agent,
        "seed": config.seed,
        "renderer": config.renderer,
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "start_time": started.isoformat(),
        "end_time": datetime.now(timezone.utc).isoformat(),
        "aggregates": aggregate(records),
        "episodes": records,
    }


def write_json_atomic(data: dict[str, Any], path: str | Path) -> Path:
    """Write JSON to ``path`` through a temporary file and a rename, so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, default=float)
        f.write("\n")
    os.replace(tmp, path)
    return path
