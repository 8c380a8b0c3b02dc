"""Speed benchmark: env steps/s beside the raw renderer's frames/s, worker scaling, memory per env."""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import skena_bench
from skena_bench.core import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from skena_bench.env import SkeNaEnv
from skena_bench.scenes.types import Mesh, Scene


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def dense_mesh_scene(seed: int = 0, min_triangles: int = 100_000) -> Scene:
    """The procedural apartment ``seed`` as triangle meshes (``mesh_scene``), every mesh subdivided (each triangle
    into four, trimesh's ``subdivide``) until the meshes hold at least ``min_triangles``: the same surfaces and
    the same navigable floor, a real geometry load for a renderer."""
    import trimesh

    from skena_bench.scenes.meshes import mesh_scene
    from skena_bench.scenes.procedural import generate_apartment

    scene = mesh_scene(generate_apartment(seed))
    meshes = list(scene.meshes)
    while sum(len(m.faces) for m in meshes) < min_triangles:
        meshes = [Mesh(*trimesh.remesh.subdivide(m.vertices, m.faces), color=m.color, label=m.label) for m in meshes]
    return dataclasses.replace(scene, meshes=tuple(meshes), source={**scene.source, "subdivided_to": min_triangles})


def _reset(env: SkeNaEnv, seed: int, scene: Scene | None) -> None:
    """``env.reset(seed=seed)``: a fresh episode in a procedural scene, or one sampled in ``scene`` when given."""
    if scene is None:
        env.reset(seed=seed)
        return
    from skena_bench.dataset.sampling import sample_episode
    from skena_bench.sketch.pipeline import SketchQualityError

    t = env.task
    grid = scene.navigability(t.agent_radius, t.grid_cell, t.agent_height)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        episode = sample_episode(scene, grid, rng, episode_id=f"{scene.name}:bench-{int(rng.integers(2**32)):08x}")
        try:
            env.reset(seed=seed, options={"episode": episode, "scene": scene})
            return
        except SketchQualityError:
            continue
    raise RuntimeError(f"20 episodes in a row in scene {scene.name!r} could not be sketched")


def bench_resolution(
    resolution: int, steps: int, seed: int, renderer: str = "tiny", scene: Scene | None = None
) -> dict[str, Any]:
    """Env steps/s (random moves, resets excluded) and the raw renderer's frames/s at the same poses.

    Each env step is timed, then the raw render of the pose it reached, so both
    measurements see the same machine load; the second render of a pose finds warm
    caches, which if anything overstates the env overhead. Episodes lie in the 60 seen
    procedural scenes, or all in ``scene`` when given (its world is built once, before the timing).
    """
    env = SkeNaEnv(resolution=resolution, renderer=renderer)
    rng = np.random.default_rng(seed)
    _reset(env, seed, scene)
    assert env.renderer is not None
    env.renderer.render_raw(*env.position, env.yaw)  # compile / warm up outside the timing
    step_time = render_time = 0.0
    for _ in range(steps):
        action = int(rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]))
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        t1 = time.perf_counter()
        env.renderer.render_raw(*env.position, env.yaw)
        t2 = time.perf_counter()
        step_time += t1 - t0
        render_time += t2 - t1
        if terminated or truncated:
            _reset(env, int(rng.integers(2**31)), scene)
    env.close()
    env_sps = steps / step_time
    render_fps = steps / render_time
    return {
        "resolution": resolution,
        "renderer": renderer,
        **({"scene": scene.name} if scene is not None else {}),
        "steps": steps,
        "env_steps_per_s": env_sps,
        "raw_render_fps": render_fps,
        "env_overhead": render_fps / env_sps - 1.0,
    }


def renderer_agreement(scenes: int = 20, poses: int = 25, seed: int = 0, resolution: int = 128) -> dict[str, Any]:
    """Render the same random navigable poses with ``tiny`` and ``fast`` on procedural scenes; agreement stats."""
    from skena_bench.config import TaskConfig
    from skena_bench.scenes.procedural import generate_apartment
    from skena_bench.sim.renderer import make_renderer
    from skena_bench.sim.world import World

    camera = TaskConfig().with_resolution(resolution).camera
    rng = np.random.default_rng(seed)
    within, medians, maxima = [], [], []
    for k in range(scenes):
        scene = generate_apartment(int(rng.integers(2**31)) if k else seed)
        world = World(scene)
        tiny, fast = make_renderer("tiny", world, camera), make_renderer("fast", world, camera)
        grid = scene.navigability()
        cells = np.argwhere(grid.navigable)
        for _ in range(poses):
            r, c = cells[rng.integers(len(cells))]
            x, y = (float(v) for v in grid.to_world(r, c))
            yaw = float(rng.uniform(-np.pi, np.pi))
            diff = np.abs(tiny.render(x, y, yaw).depth - fast.render(x, y, yaw).depth)
            within.append(float((diff <= 0.03).mean()))
            medians.append(float(np.median(diff)))
            maxima.append(float(diff.max()))
        world.close()
    return {
        "scenes": scenes,
        "poses": scenes * poses,
        "resolution": resolution,
        "pixels_within_3cm_mean": float(np.mean(within)),
        "pixels_within_3cm_worst_pose": float(np.min(within)),
        "median_abs_diff_m": float(np.median(medians)),
        "max_abs_diff_m": float(np.max(maxima)),
    }


def bench_workers(episodes: int, workers: tuple[int, ...], renderer: str, repeats: int = 2) -> list[dict[str, Any]]:
    """Episodes per minute of the runner with the random agent on val_seen_low, per worker count.

    Worker start-up is included; the on-disk scene cache is warmed first; each count is
    timed ``repeats`` times and the fastest run kept (the usual guard against a busy machine).
    """
    from skena_bench.dataset.store import Dataset
    from skena_bench.eval.runner import EvalConfig, run_eval

    dataset = Dataset()
    for episode in dataset.split("val_seen_low").episodes[:episodes]:
        dataset.scene(episode.scene_id)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in workers:
            walls = []
            for r in range(repeats):
                config = EvalConfig(agent="random", split="val_seen_low", episodes=episodes, workers=k,
                                    out=str(Path(tmp) / f"w{k}-{r}.json"), renderer=renderer)  # fmt: skip
                t0 = time.perf_counter()
                run_eval(config, progress=False)
                walls.append(time.perf_counter() - t0)
            wall = min(walls)
            rows.append({"workers": k, "episodes": episodes, "seconds": wall, "episodes_per_min": 60 * episodes / wall})
    return rows


# VmHWM (this address space's peak), not ru_maxrss, which Linux carries over from the parent across exec.
_MEMORY_PROBE = """
import json, sys
from skena_bench.env import SkeNaEnv
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status")
before = rss()
envs = []
for k in range(2):
    env = SkeNaEnv(resolution=128, renderer=sys.argv[1])
    env.reset(seed=k)
    for _ in range(100):
        env.step(1 if _ % 3 else 2)
    envs.append(rss())
print(json.dumps({"after_imports_mb": before, "one_env_mb": envs[0], "two_envs_mb": envs[1]}))
"""


def bench_memory(renderer: str) -> dict[str, Any]:
    """Peak resident memory of a fresh process with one and with two envs (128 px, 100 steps each)."""
    out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, renderer], capture_output=True, text=True, check=True)
    mem = json.loads(out.stdout.strip().splitlines()[-1])
    mem["renderer"] = renderer
    mem["per_extra_env_mb"] = mem["two_envs_mb"] - mem["one_env_mb"]
    return mem


def bench_resets(episodes: int = 60, renderer: str = "fast", resolution: int = 128, seed: int = 0,
                 episode_steps: int = 56) -> dict[str, Any]:  # fmt: skip
    """Median reset time on a val split and on the train split, and train steps/s with expert-length episodes.

    The train env first visits every seen scene once (what any training run pays once: each scene's
    layout, grids and world are built on first use), then is timed. ``episode_steps`` random actions
    per episode (the expert needs 56 on average), resets included, give the steps/s a trainer sees.
    """
    from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS

    out: dict[str, Any] = {"renderer": renderer, "resolution": resolution, "episodes": episodes}
    for split in ("val_seen_low", "train"):
        env = SkeNaEnv(split=split, renderer=renderer, resolution=resolution)
        env.reset(seed=seed)
        if split == "train":
            for i in range(len(SEEN_SCENE_SEEDS)):  # train episode i lies in seen scene i mod 60
                env.reset(options={"episode_index": i})
        times = []
        for _ in range(episodes):
            t0 = time.perf_counter()
            env.reset()
            times.append(time.perf_counter() - t0)
        out[f"{split}_reset_ms"] = 1000 * float(np.median(times))
        if split == "train":
            rng = np.random.default_rng(seed)
            steps, t0 = 0, time.perf_counter()
            for _ in range(episodes):
                env.reset()
                for _ in range(episode_steps):
                    _, _, terminated, truncated, _ = env.step(int(rng.choice((MOVE_FORWARD, TURN_LEFT, TURN_RIGHT))))
                    steps += 1
                    if terminated or truncated:
                        break
            out["train_steps_per_s"] = steps / (time.perf_counter() - t0)
            out["train_sketch_replacements"] = env.train_sketch_replacements
        env.close()
    return out


def run_benchmark(
    resolutions: tuple[int, ...] = (64, 128, 256),
    steps: int = 300,
    seed: int = 0,
    renderers: tuple[str, ...] = ("tiny", "fast"),
    worker_episodes: int = 400,
    workers: tuple[int, ...] = (1, 2),
    agreement_scenes: int = 20,
    reset_episodes: int = 60,
    mesh_triangles: int | None = None,
) -> dict[str, Any]:
    """The whole report: renderers x resolutions, resets, runner scaling over workers, memory, renderer agreement.

    ``mesh_triangles``: time the renderers on ``dense_mesh_scene(0, mesh_triangles)`` instead of the procedural
    box scenes (the other measurements keep theirs)."""
    scene = dense_mesh_scene(0, mesh_triangles) if mesh_triangles else None
    rows = [bench_resolution(r, steps, seed, name, scene) for name in renderers for r in resolutions]
    resets = bench_resets(reset_episodes, "fast" if "fast" in renderers else renderers[0]) if reset_episodes else None
    scaling = bench_workers(worker_episodes, workers, renderers[0]) if worker_episodes else []
    agreement = renderer_agreement(agreement_scenes) if agreement_scenes and "fast" in renderers else None
    return {
        "skena_bench_version": skena_bench.__version__,
        "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(), "python": platform.python_version()},
        "scene": None if scene is None else {"name": scene.name, "triangles": sum(len(m.faces) for m in scene.meshes)},
        "rows": rows,
        "resets": resets,
        "workers": scaling,
        "memory": [bench_memory(name) for name in renderers],
        "agreement": agreement,
    }


def _scene_line(scene: dict[str, Any] | None) -> list[str]:
    """The line naming the scene the renderers were timed on, when it was not the procedural box scenes."""
    if not scene:
        return []
    return [f"renderers timed on {scene['name']} as triangle meshes, {scene['triangles']:,} triangles "
            "(plus the floor and ceiling slabs every renderer draws)"]  # fmt: skip


def format_report(report: dict[str, Any]) -> str:
    """The report as Markdown tables."""
    m = report["machine"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}",
        *_scene_line(report.get("scene")),
        "",
        "| renderer | resolution | env steps/s (one process) | raw render frames/s | env overhead |",
        "|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['renderer']} | {r['resolution']}x{r['resolution']} | {r['env_steps_per_s']:.0f} | "
            f"{r['raw_render_fps']:.0f} | {100 * r['env_overhead']:+.1f} % |"
        )
    resets = report.get("resets")
    if resets:
        lines += [
            "",
            f"| resets ({resets['renderer']}, {resets['resolution']} px) | median reset (ms) |",
            "|---|---|",
            f"| val_seen_low | {resets['val_seen_low_reset_ms']:.1f} |",
            f"| train (on demand, after the first visit to each scene) | {resets['train_reset_ms']:.1f} |",
            "",
            f"train, 56-step episodes, resets included: {resets['train_steps_per_s']:.0f} env steps/s "
            f"({resets['train_sketch_replacements']} train episodes replaced because their sketch failed the checks)",
        ]
    if report["workers"]:
        base = report["workers"][0]["episodes_per_min"]
        lines += [
            "",
            "| runner workers | episodes | wall time (s) | episodes/min | speed-up |",
            "|---|---|---|---|---|",
        ]
        for w in report["workers"]:
            lines.append(
                f"| {w['workers']} | {w['episodes']} | {w['seconds']:.1f} | {w['episodes_per_min']:.0f} | "
                f"{w['episodes_per_min'] / base:.2f}x |"
            )
    lines += ["", "| renderer | process after imports (MB) | with one env (MB) | each further env (MB) |",
              "|---|---|---|---|"]  # fmt: skip
    for mem in report["memory"]:
        lines.append(
            f"| {mem['renderer']} | {mem['after_imports_mb']:.0f} | {mem['one_env_mb']:.0f} | "
            f"{mem['per_extra_env_mb']:.0f} |"
        )
    a = report.get("agreement")
    if a:
        lines += [
            "",
            f"fast vs tiny depth on {a['poses']} random poses in {a['scenes']} procedural scenes "
            f"({a['resolution']}x{a['resolution']}): {100 * a['pixels_within_3cm_mean']:.2f} % of pixels within 3 cm "
            f"(worst pose {100 * a['pixels_within_3cm_worst_pose']:.2f} %), median |difference| "
            f"{1000 * a['median_abs_diff_m']:.3f} mm, max {100 * a['max_abs_diff_m']:.1f} cm",
        ]
    return "\n".join(lines)
