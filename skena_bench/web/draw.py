"""``skena-bench draw``: a person draws an episode's sketch in a browser, stored as a user sketch the env plays.

The page has a drawing canvas beside what the person may look at: the episode's true top-down layout with the
route (the default), or, with ``--from-views``, only a walk-through of the depth and RGB frames the shortest-path
expert sees from start to goal. The start marker (a blue disc with a heading arrow) and the goal marker (a purple
disc) are placed by the system and cannot be erased. Saving sends the strokes (pen and eraser polylines, in order),
which the server draws onto white paper at the canvas size, puts the markers on top of, and stores through the
same import as ``skena-bench sketch import`` (``skena_bench.sketch.user.import_user_sketch``), with the strokes
kept beside it as JSON. ``gymnasium.make("skena/SkeNa-v1", split=..., user_sketches=STORE)`` then plays the
episode with the drawn sketch.

The server (FastAPI) binds 127.0.0.1 unless told otherwise, serves only its fixed routes (no path comes from the
request), and refuses strokes that are malformed or outside the canvas with 422, and a body larger than the largest
drawing its limits allow with 413 before reading it (``skena_bench.web.server.PageGuard``). The page itself is
``static/draw.html`` with its CSS and JavaScript beside it.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, Field, FiniteFloat

from skena_bench.core import Episode, file_stem
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.types import Scene
from skena_bench.sketch.markers import MarkerStyle, draw_markers
from skena_bench.sketch.topdown import View, draw_layout
from skena_bench.web.server import depth_image, page_app, png_base64, png_bytes, start_server

CANVAS = 512
"""Side of the drawing canvas in pixels (the stored sketch is resized to the env's sketch size)."""
INK = (30, 30, 30)
"""RGB of the pen, as the page draws it."""
MAX_STROKES = 5000
MAX_POINTS = 20000
"""Most points of one stroke."""
MAX_DRAWING_POINTS = MAX_POINTS * 10
"""Most points of a whole drawing."""
MAX_BODY = MAX_DRAWING_POINTS * 32 + MAX_STROKES * 64
"""The largest body ``POST /api/save`` takes, in bytes: the largest drawing the limits allow, a point as up to 32
bytes (``[1023.123456,-511.123456],``; the page sends tenths of a pixel, half that) and a stroke's other fields as
up to 64 (``{"tool":"eraser","width":24.5,"points":[]},``). About 6.7 MB."""


class Stroke(BaseModel):
    """One pen or eraser polyline, in canvas pixels."""

    tool: Literal["pen", "eraser"]
    width: FiniteFloat = Field(ge=1, le=64)
    points: list[tuple[FiniteFloat, FiniteFloat]] = Field(min_length=1, max_length=MAX_POINTS)


class Drawing(BaseModel):
    """The body of ``POST /api/save``: the strokes in the order they were drawn."""

    strokes: list[Stroke] = Field(max_length=MAX_STROKES)


@dataclass
class DrawTask:
    """One episode to draw: what the page may show, and where the markers go on the canvas."""

    split: str
    episode: Episode
    store: Path
    from_views: bool
    start: tuple[float, float]
    """Start marker on the canvas, pixels (column, row)."""
    goal: tuple[float, float]
    heading: float
    """Start heading on the canvas: radians counter-clockwise from the canvas +x, as displayed."""
    reference: np.ndarray | None = None
    """The top-down layout shown beside the canvas (None with ``from_views``)."""
    frames: list[dict[str, str]] = field(default_factory=list)
    """The walk-through (with ``from_views``): base64 PNG depth and RGB per step of the expert."""
    saved: list[str] = field(default_factory=list)
    """Paths of the metadata stored by each save of this session."""
    heading_arrow: bool = False
    """Draw the start heading's arrow at the start marker: only for a task v1 dataset, whose sketches show it (on a
    task v2 dataset the drawing shows the two discs, as its own sketches do; task v1 draws the arrow at load)."""

    @property
    def meta_path(self) -> Path:
        return self.store / self.split / f"{file_stem(self.episode.episode_id)}.json"

    @property
    def mode(self) -> str:
        """What the person draws from: "views" or "layout"."""
        return "views" if self.from_views else "layout"

    def draw_markers(self, image: np.ndarray) -> None:
        """The start and goal markers, where this task places them, onto ``image`` (RGB, canvas-sized)."""
        style = MarkerStyle(heading_arrow=self.heading_arrow)
        draw_markers(image, np.asarray(self.start), self.heading, np.asarray(self.goal), style)


def canvas_with_markers(task: DrawTask, size: int = CANVAS) -> np.ndarray:
    """White paper with the system's start and goal markers (RGB)."""
    paper = np.full((size, size, 3), 255, dtype=np.uint8)
    task.draw_markers(paper)
    return paper


def marker_layer(task: DrawTask, size: int = CANVAS) -> np.ndarray:
    """The markers alone on a transparent layer (RGBA), laid over the page's canvas so they cannot be erased."""
    paper = canvas_with_markers(task, size)
    alpha = np.where((paper != 255).any(axis=2), 255, 0).astype(np.uint8)
    return np.dstack([paper, alpha])


def render_drawing(task: DrawTask, drawing: Drawing, size: int = CANVAS) -> np.ndarray:
    """The strokes in order (pen ink, eraser white) on white paper, then the markers on top: RGB uint8."""
    paper = np.full((size, size, 3), 255, dtype=np.uint8)
    for stroke in drawing.strokes:
        color = INK if stroke.tool == "pen" else (255, 255, 255)
        width = max(1, int(round(stroke.width)))
        pts = np.round(np.asarray(stroke.points, dtype=np.float64) * 16).astype(np.int32)
        if len(pts) == 1:
            cv2.circle(paper, tuple(int(v) for v in pts[0]), max(1, width // 2) * 16, color, -1, cv2.LINE_AA, shift=4)
        else:
            cv2.polylines(paper, [pts.reshape(-1, 1, 2)], False, color, width, cv2.LINE_AA, shift=4)
    task.draw_markers(paper)
    return paper


def _check_strokes(drawing: Drawing, size: int = CANVAS) -> str | None:
    """Why a drawing cannot be stored, or None."""
    if not any(s.tool == "pen" for s in drawing.strokes):
        return "nothing is drawn: draw the walls and rooms with the pen before saving"
    if sum(len(s.points) for s in drawing.strokes) > MAX_DRAWING_POINTS:
        return f"the drawing has more than {MAX_DRAWING_POINTS} points; simplify it"
    for i, s in enumerate(drawing.strokes):
        p = np.asarray(s.points, dtype=np.float64)
        if (p < -size).any() or (p > 2 * size).any():
            return f"stroke {i} has points outside the {size} x {size} canvas"
    return None


def prepare(
    split: str,
    episode: str,
    store: str | Path,
    from_views: bool = False,
    data: str | None = None,
    renderer: str = "tiny",
    resolution: int = 128,
    overwrite: bool = False,
    max_frames: int = 300,
) -> DrawTask:
    """Load the episode and prepare what the page shows; refuses to draw over a stored sketch without ``overwrite``."""
    from skena_bench.dataset.store import Dataset

    dataset = Dataset(data)
    view = dataset.split(split)
    index = view.index_of(episode)
    ep = view.episodes[index]
    scene = dataset.scene(ep.scene_id)
    task = DrawTask(split=split, episode=ep, store=Path(store), from_views=from_views, start=(0, 0), goal=(0, 0),
                    heading=0.0, heading_arrow=dataset.manifest.task_version == "1")  # fmt: skip
    if task.meta_path.exists() and not overwrite:
        raise InvalidArgument(f"a sketch for {ep.episode_id} is already stored at {task.meta_path}; pass --overwrite "
                              "to draw it again, or give another --store")  # fmt: skip
    if from_views:
        _place_in_start_frame(task)
        task.frames = walkthrough(split, index, data, renderer, resolution, max_frames)
    else:
        view = View.fit(scene.bounds(), CANVAS)
        task.start = tuple(float(v) for v in view.px(*ep.start_position))
        task.goal = tuple(float(v) for v in view.px(*ep.goal_position))
        task.heading = float(ep.start_heading)
        task.reference = layout_reference(scene, ep, view, task)
    return task


def _place_in_start_frame(task: DrawTask) -> None:
    """Markers for a drawing made from views only: the start low in the canvas facing up, the goal where it lies
    relative to the start (forward is up), both well inside the paper."""
    ep = task.episode
    dx, dy = ep.goal_position[0] - ep.start_position[0], ep.goal_position[1] - ep.start_position[1]
    c, s = math.cos(ep.start_heading), math.sin(ep.start_heading)
    forward, left = c * dx + s * dy, -s * dx + c * dy
    pts = np.array([[0.0, 0.0], [-left, forward]])  # canvas x right, canvas y up (before flipping rows)
    margin = max(2.0, 0.35 * float(np.hypot(forward, left)))
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    scale = CANVAS / float(max(hi - lo))
    mid = (lo + hi) / 2
    px = [(CANVAS / 2 + (p[0] - mid[0]) * scale, CANVAS / 2 - (p[1] - mid[1]) * scale) for p in pts]
    task.start, task.goal = tuple(float(v) for v in px[0]), tuple(float(v) for v in px[1])
    task.heading = math.pi / 2


def layout_reference(scene: Scene, episode: Episode, view: View, task: DrawTask) -> np.ndarray:
    """The true layout with furniture, the shortest route dotted, and the markers where the canvas has them."""
    from skena_bench.nav.geodesic import GeodesicField, shortest_path

    img = draw_layout(scene, view, furniture=True)
    try:
        route = shortest_path(GeodesicField(scene.navigability(), episode.goal_position), episode.start_position)
    except ValueError:
        route = np.zeros((0, 2))
    cols, rows = view.px(route[:, 0], route[:, 1]) if len(route) else (np.zeros(0), np.zeros(0))
    for k in range(0, len(cols), 3):
        cv2.circle(img, (int(round(float(cols[k]))), int(round(float(rows[k])))), 2, (235, 140, 40), -1, cv2.LINE_AA)
    task.draw_markers(img)
    return img


def walkthrough(split: str, index: int, data: str | None, renderer: str, resolution: int, max_frames: int):
    """The frames the shortest-path expert sees from the start to the goal: [{"depth": b64, "rgb": b64 | None}]
    (RGB where ``renderer`` draws it)."""
    from skena_bench.env import SkeNaEnv
    from skena_bench.sim.renderer import renderer_class

    rgb = renderer_class(renderer).supports_rgb  # depth alone with a depth-only renderer
    env = SkeNaEnv(split=split, renderer=renderer, resolution=resolution, rgb=rgb, data=data, expert_labels=True)
    try:
        obs, info = env.reset(options={"episode_index": index})
        frames = []
        for _ in range(max_frames):
            frames.append({"depth": png_base64(depth_image(obs["depth"])),
                           "rgb": png_base64(obs["rgb"]) if "rgb" in obs else None})  # fmt: skip
            action = int(info["expert_action"])
            if action == 0:
                break
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        return frames
    finally:
        env.close()


def save(task: DrawTask, drawing: Drawing, sketch_size: int = 256) -> Path:
    """Store the drawing as the episode's user sketch (and its strokes as JSON beside it); the metadata path."""
    from skena_bench.sketch.user import import_user_sketch

    image = render_drawing(task, drawing)
    out = task.store / task.split
    out.mkdir(parents=True, exist_ok=True)
    stem = file_stem(task.episode.episode_id)
    strokes = out / f"{stem}.strokes.json"
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        drawn = Path(tmp) / f"{stem}.drawn.png"
        cv2.imwrite(str(drawn), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        meta_path = import_user_sketch(drawn, task.store, task.split, task.episode.episode_id,
                                       heading_degrees=math.degrees(task.heading), size=sketch_size,
                                       keep_original=True, extra={"source": "skena-bench draw",
                                       "drawn_from": task.mode, "strokes_file": strokes.name})  # fmt: skip
    strokes.write_text(json.dumps({"canvas": CANVAS, "mode": task.mode,
                                   "strokes": [s.model_dump() for s in drawing.strokes]}) + "\n")  # fmt: skip
    task.saved.append(str(meta_path))
    return meta_path


def make_app(task: DrawTask):
    """The FastAPI app of one drawing session."""
    from fastapi import HTTPException
    from fastapi.responses import Response

    from skena_bench.errors import UserError

    app = page_app("skena-bench draw", "draw", MAX_BODY)

    @app.get("/api/info")
    def info() -> dict[str, Any]:
        return {"episode_id": task.episode.episode_id, "split": task.split, "canvas": CANVAS,
                "mode": task.mode, "frames": len(task.frames),
                "saved": task.saved[-1] if task.saved else None}  # fmt: skip

    @app.get("/markers.png")
    def markers() -> Response:
        return Response(png_bytes(marker_layer(task)), media_type="image/png")

    @app.get("/reference.png")
    def reference() -> Response:
        if task.reference is None:  # drawing from views: the layout is not the person's to see
            raise HTTPException(404, "this session draws from the walk-through only; no layout is shown")
        return Response(png_bytes(task.reference), media_type="image/png")

    @app.get("/api/frames")
    def frames() -> list[dict[str, str]]:
        if not task.from_views:
            raise HTTPException(404, "this session draws from the layout; start it with --from-views for frames")
        return task.frames

    @app.post("/api/save")
    def store(body: Drawing) -> dict[str, Any]:
        problem = _check_strokes(body)
        if problem:
            raise HTTPException(422, problem)
        try:
            meta_path = save(task, body)
        except UserError as exc:
            raise HTTPException(422, str(exc)) from None
        return {"stored": str(meta_path), **json.loads(meta_path.read_text())}

    @app.get("/stored.png")
    def stored() -> Response:
        if not task.saved:
            raise HTTPException(404, "nothing saved yet")
        meta = json.loads(Path(task.saved[-1]).read_text())
        return Response((Path(task.saved[-1]).parent / meta["sketch_file"]).read_bytes(), media_type="image/png")

    return app


def run_draw(task: DrawTask, host: str = "127.0.0.1", port: int = 8766, open_browser: bool = True, stay: bool = True,
             on_ready=None) -> None:  # fmt: skip
    """Serve the page until Ctrl-C (or, with ``stay=False``, until ``on_ready(url)`` returns)."""
    import time
    import webbrowser

    server, thread = start_server(make_app(task), host, port, "draw-server")
    url = f"http://{host}:{port}/"
    where = "the walk-through" if task.from_views else "the layout"
    print(f"draw {task.episode.episode_id} from {where} at {url}; Save stores it in {task.store} (Ctrl-C stops)",
          flush=True)  # fmt: skip
    try:
        if on_ready is not None:
            on_ready(url)
        if open_browser:
            webbrowser.open(url)
        while stay:
            time.sleep(1)
    except KeyboardInterrupt:
        pass
    finally:
        server.should_exit = True
        thread.join(timeout=10)
    if task.saved:
        print(f"stored {task.saved[-1]}; play it with gymnasium.make('skena/SkeNa-v1', split={task.split!r}, "
              f"user_sketches={str(task.store)!r})")  # fmt: skip
