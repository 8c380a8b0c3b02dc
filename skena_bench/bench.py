"""Speed benchmark: env steps/s beside the raw renderer's frames/s, so env overhead is visible."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np

import skena_bench
from skena_bench.env import SkeNaEnv
from skena_bench.nav.expert import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bench_resolution(resolution: int, steps: int, seed: int, renderer: str = "tiny") -> dict[str, Any]:
    """Env steps/s (random moves, resets excluded) and the raw renderer's frames/s at the same poses.

    Each env step is timed, then the raw render of the pose it reached, so both
    measurements see the same machine load; the second render of a pose finds warm
    caches, which if anything overstates the env overhead.
    """
    env = SkeNaEnv(resolution=resolution, renderer=renderer)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    step_time = render_time = 0.0
    for _ in range(steps):
        action = int(rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]))
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        t1 = time.perf_counter()
        assert env._camera is not None
        env._camera.render_raw(*env.position, env.yaw)
        t2 = time.perf_counter()
        step_time += t1 - t0
        render_time += t2 - t1
        if terminated or truncated:
            env.reset(seed=int(rng.integers(2**31)))
    env.close()
    env_sps = steps / step_time
    render_fps = steps / render_time
    return {
        "resolution": resolution,
        "renderer": renderer,
        "steps": steps,
        "env_steps_per_s": env_sps,
        "raw_render_fps": render_fps,
        "env_overhead": render_fps / env_sps - 1.0,
    }


def run_benchmark(
    resolutions: tuple[int, ...] = (64, 128, 256), steps: int = 300, seed: int = 0, renderer: str = "tiny"
) -> dict[str, Any]:
    """The benchmark report: one row per resolution and a description of the machine."""
    rows = [bench_resolution(r, steps, seed, renderer) for r in resolutions]
    return {
        "skena_bench_version": skena_bench.__version__,
        "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(), "python": platform.python_version()},
        "rows": rows,
    }


def format_report(report: dict[str, Any]) -> str:
    """The report as a Markdown table."""
    m = report["machine"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; one process, one core",
        "",
        "| renderer | resolution | env steps/s | raw render frames/s | env overhead |",
        "|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['renderer']} | {r['resolution']}x{r['resolution']} | {r['env_steps_per_s']:.0f} | "
            f"{r['raw_render_fps']:.0f} | {100 * r['env_overhead']:+.1f} % |"
        )
    return "\n".join(lines)
