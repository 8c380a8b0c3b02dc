"""Episode pictures: the path walked over the true layout beside the sketch; optionally a depth GIF.

For an agent with the optional ``trace()`` method (see ``skena_bench.agents.Agent``) the recorder also writes
``DIR/<episode stem>.json`` (``TRACE_FORMAT``: the walked path, the true goal, the agent's per-step trace) and
draws the trace's predicted goals and the walked path on the layout, both coloured by step.
``goal_error_by_step`` reads a directory of such files back: the mean goal error at chosen steps.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from skena_bench.core import file_stem
from skena_bench.env import SkeNaEnv, wrap_angle
from skena_bench.errors import InvalidArgument
from skena_bench.sketch.topdown import View, draw_episode_markers, draw_layout

TRACE_FORMAT = "skena-bench agent trace v1"
"""``format`` of a trace file; ``goal_error_by_step`` reads only files that carry it."""
GOAL_KEY = "goal"
"""The trace key of predicted goals: one (x forward, y left) pair in metres in the start frame, or None, per act()."""
TIME_COLORMAP = cv2.COLORMAP_PLASMA
TIME_RAMP_TOP = 215
"""The colour of the last step is the colormap at this value of 255: plasma's orange, not its pale yellow,
which would not show on the white layout."""
TRUE_GOAL_COLOR = (0, 0, 0)


def _jsonable(value: Any, where: str) -> Any:
    """``value`` as plain JSON (numpy arrays and scalars unpacked, NaN and infinities as None); ValueError else."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ValueError(f"{where} is a {type(value).__name__}; give numbers, lists or None")


def _goal_point(value: Any) -> list[float] | None:
    """A predicted goal as [x, y], or None for no prediction; ValueError for anything but a finite pair."""
    if value is None:
        return None
    point = np.asarray(value, dtype=float).reshape(-1)
    if point.shape != (2,):
        raise ValueError(f"{value!r} is not an (x, y) pair")
    return [float(v) for v in point] if np.isfinite(point).all() else None


def normalize_trace(trace: Any) -> tuple[dict[str, list[Any]], list[str]]:
    """(the trace as JSON-ready per-step lists, the problems found): what a trace file stores.

    ``trace`` must be a dict of per-step lists (numpy arrays are fine). A key whose value cannot be stored is
    dropped, and a ``"goal"`` entry that is not an (x, y) pair becomes None; each is named in the problems.
    """
    if not isinstance(trace, Mapping):
        return {}, [
            f"trace() returned a {type(trace).__name__}; return a dict of per-step lists, e.g. "
            "{'goal': [[x, y], ...]} (metres, start frame, one per act() call)"
        ]
    out: dict[str, list[Any]] = {}
    problems = []
    for key, steps in trace.items():
        where = f"trace()[{key!r}]"
        if isinstance(steps, np.ndarray):
            steps = list(steps)
        if not isinstance(steps, (list, tuple)):
            problems.append(f"{where} is a {type(steps).__name__}, not a list with one entry per act() call")
            continue
        if str(key) == GOAL_KEY:
            points = []
            for i, value in enumerate(steps):
                try:
                    points.append(_goal_point(value))
                except (TypeError, ValueError) as exc:
                    points.append(None)
                    problems.append(f"{where}[{i}]: {exc}")
            out[GOAL_KEY] = points
            continue
        try:
            out[str(key)] = _jsonable(list(steps), where)
        except ValueError as exc:
            problems.append(str(exc))
    return out, problems


def _time_colors(n: int) -> np.ndarray:
    """(n, 3) RGB colours from early (dark blue) to late (orange), one per step."""
    ramp = np.linspace(0, TIME_RAMP_TOP, max(n, 1)).round().astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(ramp, TIME_COLORMAP)[:, 0, ::-1].copy()


def _rgb(color: np.ndarray) -> tuple[int, int, int]:
    return int(color[0]), int(color[1]), int(color[2])


class EpisodeRecorder:
    """Writes ``DIR/<episode_id>.png`` (and ``.gif`` with ``gif=True``) after every episode; for an agent with a
    ``trace()``, also ``DIR/<episode_id>.json`` (``TRACE_FORMAT``) and the trace drawn on the layout."""

    def __init__(self, directory: str | Path, gif: bool = False, size: int = 512):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.gif = gif
        self.size = size

    def __call__(
        self,
        env: SkeNaEnv,
        record: dict[str, Any],
        depth_frames: list[np.ndarray],
        poses: Sequence[tuple[float, float, float]] | None = None,
        trace: Any = None,
        trace_error: str | None = None,
    ) -> None:
        """Record one finished episode; ``poses`` (world x, y, yaw before each act() and at the end), ``trace``
        (what the agent's ``trace()`` returned) and ``trace_error`` come from ``episodes.play_episode``."""
        name = file_stem(record["episode_id"])
        lines = [
            f"{record['episode_id']}  {self._verdict(record)}  SPL {record['spl']:.2f}  DTG {record['dtg']:.2f} m  "
            f"steps {record['steps']}  collisions {record['collisions']}"
        ]
        if env.sketch_shuffle and env.sketch_episode is not None:
            lines.append(f"sketch-shuffle control: the sketch shown is that of {env.sketch_episode.episode_id}")
        legend = None
        if trace is None and trace_error is None:
            layout = env.topdown(self.size)
        else:
            data = self.write_trace(env, record, poses, trace, trace_error)
            layout, legend = self._traced_layout(env, data)
            legend["bar_line"] = len(lines)  # the legend's first line starts with the colour bar
            lines += legend["lines"]
        sketch = cv2.resize(env.sketch_observation["sketch"], (self.size, self.size), interpolation=cv2.INTER_AREA)
        panel = np.concatenate([layout, np.full((self.size, 8, 3), 255, np.uint8), sketch], axis=1)
        banner = self._banner(lines, panel.shape[1], legend)
        image = np.concatenate([banner, panel], axis=0)
        cv2.imwrite(str(self.directory / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        if self.gif and depth_frames:
            from PIL import Image

            lo, hi = env.task.camera.min_depth, env.task.camera.max_depth
            frames = []
            for depth in depth_frames:
                gray = np.uint8(255 * (np.clip(depth[..., 0], lo, hi) - lo) / (hi - lo))
                frames.append(Image.fromarray(cv2.applyColorMap(gray, cv2.COLORMAP_VIRIDIS)[..., ::-1]))
            frames[0].save(
                self.directory / f"{name}.gif", save_all=True, append_images=frames[1:], duration=120, loop=0
            )

    @staticmethod
    def _verdict(record: dict[str, Any]) -> str:
        return "SUCCESS" if record["success"] else ("ERROR" if record["error"] else "failure")

    def _banner(self, lines: list[str], width: int, legend: dict[str, Any] | None) -> np.ndarray:
        """White rows of text above the panel: 40 px for the one line of an untraced episode, as always."""
        if len(lines) == 1:
            banner = np.full((40, width, 3), 255, np.uint8)
            cv2.putText(banner, lines[0], (10, 27), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (20, 20, 20), 1, cv2.LINE_AA)
            return banner
        banner = np.full((14 + 26 * len(lines), width, 3), 255, np.uint8)
        for i, line in enumerate(lines):
            scale = 0.6 if i == 0 else 0.5
            x = 10
            if legend is not None and i == legend["bar_line"]:  # "step 0 [colour bar] step N: ..."
                x = self._colour_bar(banner, 10, 26 * i + 10, legend["steps"])
            cv2.putText(banner, line, (x, 26 * i + 27), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 1, cv2.LINE_AA)
        return banner

    @staticmethod
    def _colour_bar(banner: np.ndarray, x: int, y: int, steps: int) -> int:
        """Draw ``step 0 [bar] step N`` at (x, y); the x where the rest of the line starts."""
        font, grey = cv2.FONT_HERSHEY_SIMPLEX, (20, 20, 20)
        cv2.putText(banner, "step 0", (x, y + 17), font, 0.5, grey, 1, cv2.LINE_AA)
        x += 62
        bar = np.repeat(_time_colors(160)[None], 16, axis=0)
        banner[y + 4 : y + 20, x : x + 160] = bar
        x += 168
        label = f"step {steps}"
        cv2.putText(banner, label, (x, y + 17), font, 0.5, grey, 1, cv2.LINE_AA)
        return x + cv2.getTextSize(label, font, 0.5, 1)[0][0] + 6

    def write_trace(
        self,
        env: SkeNaEnv,
        record: dict[str, Any],
        poses: Sequence[tuple[float, float, float]] | None,
        trace: Any,
        trace_error: str | None,
    ) -> dict[str, Any]:
        """Write ``DIR/<episode stem>.json`` (``TRACE_FORMAT``) and return what it holds."""
        episode = env.episode
        assert episode is not None
        if not poses:  # a caller that kept no poses: where the episode started and where it ended
            poses = [(*episode.start_position, episode.start_heading), (*env.position, env.yaw)]
        steps, problems = normalize_trace(trace) if trace is not None else ({}, [])
        if trace_error is not None:
            problems.insert(0, f"trace() failed: {trace_error}")
        for problem in problems:
            warnings.warn(f"{record['episode_id']}: {problem}", stacklevel=2)
        start_frame = []
        for x, y, yaw in poses:
            fx, fy = env.to_start_frame(x, y)
            start_frame.append([fx, fy, wrap_angle(yaw - episode.start_heading)])
        data = {
            "format": TRACE_FORMAT,
            "episode_id": episode.episode_id,
            "index": record["index"],
            "scene_id": episode.scene_id,
            "seed": record["seed"],
            "sketch_shuffle": env.sketch_shuffle,
            "sketch_episode_id": env.sketch_episode.episode_id if env.sketch_episode is not None else None,
            "record": record,
            "start": {"world": [*episode.start_position], "heading": episode.start_heading},
            "goal": {"world": [*episode.goal_position], "start_frame": [*env.to_start_frame(*episode.goal_position)]},
            "path": {
                "world": [[float(x), float(y), wrap_angle(yaw)] for x, y, yaw in poses],
                "start_frame": start_frame,
            },
            "trace": steps,
            "trace_error": "; ".join(problems) or None,
        }
        data = _jsonable(data, "trace file")
        path = self.directory / f"{file_stem(episode.episode_id)}.json"
        path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        return data

    def _traced_layout(self, env: SkeNaEnv, data: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        """The true layout with the walked path and the predicted goals coloured by step, and the true goal."""
        episode, scene = env.episode, env.scene
        assert episode is not None and scene is not None
        view = View.fit(scene.bounds(), self.size)
        img = draw_layout(scene, view, furniture=True)
        path = np.asarray(data["path"]["world"], dtype=float)[:, :2]
        goals = data["trace"].get(GOAL_KEY)
        steps = max(len(path) - 1, len(goals or []) - 1, 1)
        colors = _time_colors(steps + 1)
        cols, rows = view.px(path[:, 0], path[:, 1])
        pts = np.stack([cols, rows], axis=1).round().astype(np.int32)
        for k in range(1, len(pts)):
            if (pts[k] != pts[k - 1]).any():
                cv2.line(img, tuple(map(int, pts[k - 1])), tuple(map(int, pts[k])), _rgb(colors[k]), 3, cv2.LINE_AA)
        draw_episode_markers(img, view, episode)
        lines = ["walked path (line) and predicted goals (dots), coloured by step"]
        if goals is not None:
            c, s = math.cos(episode.start_heading), math.sin(episode.start_heading)
            (sx, sy), off = episode.start_position, 0
            for k, goal in enumerate(goals):
                if goal is None:
                    continue
                gx, gy = sx + c * goal[0] - s * goal[1], sy + s * goal[0] + c * goal[1]
                col, row = (int(round(float(v))) for v in view.px(gx, gy))
                if not (0 <= col < self.size and 0 <= row < self.size):
                    off += 1
                    continue
                cv2.circle(img, (col, row), 4, (60, 60, 60), -1, cv2.LINE_AA)
                cv2.circle(img, (col, row), 3, _rgb(colors[k]), -1, cv2.LINE_AA)
            true = np.asarray(data["goal"]["start_frame"], dtype=float)
            last = next((g for g in reversed(goals) if g is not None), None)
            error = f"final predicted goal {math.dist(last, true):.2f} m off" if last is not None else "no prediction"
            lines.append(f"true goal: black cross in its {env.task.success_distance:g} m success ring; {error}"
                         + (f"; {off} predictions off the map" if off else ""))  # fmt: skip
        else:
            lines.append(f"the trace has no '{GOAL_KEY}' key: no predicted goals to draw (see the .json file)")
        gc, gr = (int(round(float(v))) for v in view.px(*episode.goal_position))
        ring = max(int(round(env.task.success_distance * view.scale)), 6)
        cv2.circle(img, (gc, gr), ring, TRUE_GOAL_COLOR, 2, cv2.LINE_AA)
        cv2.drawMarker(img, (gc, gr), TRUE_GOAL_COLOR, cv2.MARKER_CROSS, 18, 3, cv2.LINE_AA)
        return img, {"lines": lines, "steps": steps}


def _checked_steps(steps: Iterable[int]) -> list[int]:
    out = []
    for step in steps:
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise InvalidArgument(f"step {step!r}: give whole numbers of act() calls from 0 (the first one)")
        out.append(int(step))
    return out


def goal_error_by_step(directory: str | Path, steps: Iterable[int] = (0, 25, 50, 100, 200)) -> list[dict[str, Any]]:
    """The mean goal error at each of ``steps`` over the trace files (``TRACE_FORMAT``) in ``directory``.

    Step ``k`` is the agent's ``k``-th act() call, counted from 0; the error is the Euclidean distance in metres,
    in the start frame, between the trace's ``"goal"`` entry ``k`` and the true goal. An episode counts at step
    ``k`` when its trace has a prediction there (an episode that ended earlier, or gave None, does not). One dict
    per step, in the order given: ``{"step": k, "episodes": n, "mean_error": metres or None when n is 0}``.
    Files of another format (the results file, a picture) are ignored.
    """
    wanted = _checked_steps(steps)
    root = Path(directory)
    if not root.is_dir():
        raise InvalidArgument(f"{root} is not a directory; give the --record DIR of a run with a tracing agent")
    errors: dict[int, list[float]] = {k: [] for k in wanted}
    for path in sorted(root.glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(data, dict) or data.get("format") != TRACE_FORMAT:
            continue
        goals = data["trace"].get(GOAL_KEY) or []
        true = data["goal"]["start_frame"]
        for k in wanted:
            if k < len(goals) and goals[k] is not None:
                errors[k].append(math.dist(goals[k], true))
    return [
        {"step": k, "episodes": len(errors[k]), "mean_error": float(np.mean(errors[k])) if errors[k] else None}
        for k in wanted
    ]
