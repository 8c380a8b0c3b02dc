"""The play page's server (FastAPI): the observation to show, the person's action, finished episodes' pictures.

Routes: ``GET /`` the page; ``GET /api/state`` what to show now (the sketch, depth and RGB of the current step, or
the summary of the episode that just ended, or that the run is over); ``POST /api/action`` one of the four actions,
a JSON integer 0..3 (anything else, ``"1"``, ``true`` or ``1.0`` too, is refused with 422, and an action when none
is awaited with 409); ``GET /records/{name}`` a picture the recorder wrote after an episode (names outside the
record folder are refused with 404, a name holding a NUL byte with 400). Bound to 127.0.0.1 unless ``--host`` says
otherwise; served behind ``skena_bench.web.play.PageGuard``.
"""

from __future__ import annotations

import json
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, Field

from skena_bench.core import file_stem
from skena_bench.web import play

ACTIONS = {0: "STOP", 1: "MOVE_FORWARD", 2: "TURN_LEFT", 3: "TURN_RIGHT"}
MAX_BODY = 1024
"""The largest body the server takes, in bytes: an action is ``{"action": 3}``."""


class Action(BaseModel):
    """The body of ``POST /api/action``."""

    action: Annotated[int, Field(strict=True, ge=0, le=3)]  # strict: "1", true and 1.0 are not actions


@dataclass
class PlayState:
    """What the page is shown, updated by the pump thread from the agent's observations."""

    sidecar: Path
    """The run's sidecar: each finished episode's record, for the summary."""
    records: Path
    """The recorder's folder: a picture per finished episode (its path over the true layout)."""
    results: Path | None = None
    """The results file, where the records are once the run is over (the sidecar is then gone)."""
    current: dict[str, Any] | None = None
    """The observation waiting for an action (None between episodes)."""
    finished: list[str] = field(default_factory=list)
    """Episode ids played to the end in this session, in order."""
    done: bool = False
    """The run is over (every episode played)."""
    lock: threading.Lock = field(default_factory=threading.Lock)

    def pump(self, stop: threading.Event) -> None:
        """Take observations from the agent as they come (a thread)."""
        while not stop.is_set():
            try:
                message = play.observations().get(timeout=0.2)
            except queue.Empty:
                continue
            with self.lock:
                previous = self.current
                if previous is not None and previous["episode_id"] != message["episode_id"]:
                    self.finished.append(previous["episode_id"])
                self.current = message

    def summary(self, episode_id: str) -> dict[str, Any] | None:
        """The sidecar record of a finished episode and its picture's URL; None until the record is written."""
        records: list[dict[str, Any]] = []
        if self.sidecar.is_file():
            records = [json.loads(line) for line in self.sidecar.read_text().splitlines() if line.strip()]
        elif self.results is not None and self.results.is_file():
            records = json.loads(self.results.read_text())["episodes"]
        for record in records:
            if record.get("episode_id") == episode_id:
                keys = ("success", "spl", "soft_spl", "dtg", "steps", "collisions", "called_stop")
                picture = f"/records/{file_stem(episode_id)}.png"
                return {"episode_id": episode_id, **{k: record[k] for k in keys}, "picture": picture}
        return None


def make_app(state: PlayState):
    """The FastAPI app of one play session."""
    from fastapi import HTTPException
    from fastapi.responses import FileResponse, HTMLResponse

    app = play.page_app("skena-bench play", MAX_BODY)

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        return PAGE

    @app.get("/api/state")
    def current() -> dict[str, Any]:
        with state.lock:
            now = dict(state.current) if state.current else None
            last = state.finished[-1] if state.finished else None
        ended = state.summary(now["episode_id"]) if now else None
        if ended is not None:  # the agent's last observation of an episode is answered: it has ended
            last, now = now["episode_id"], None
        return {"observation": now, "last": state.summary(last) if last else None, "done": state.done,
                "finished": len(state.finished)}  # fmt: skip

    @app.post("/api/action")
    def act(body: Action) -> dict[str, Any]:
        with state.lock:
            if state.current is None or state.current.get("answered"):
                raise HTTPException(409, "no step is waiting for an action")
            state.current["answered"] = True
        play.actions().put(body.action)
        return {"action": ACTIONS[body.action]}

    @app.get("/records/{name}")
    def picture(name: str):
        if "\x00" in name:  # Path would raise on it
            raise HTTPException(400, "a picture's name holds no NUL byte (%00)")
        root = state.records.resolve()
        path = (root / name).resolve()
        if path.parent != root or path.suffix != ".png" or not path.is_file():
            raise HTTPException(404, "no such picture")
        return FileResponse(path, media_type="image/png")

    return app


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>skena-bench play</title>
<style>
body { font-family: system-ui, sans-serif; margin: 1.5em; }
.views { display: flex; gap: 1.5em; align-items: flex-start; }
img { image-rendering: pixelated; border: 1px solid #999; }
#depth, #rgb, #sketch { width: 360px; height: 360px; }
figure { margin: 0; }
button { font-size: 1.1em; margin: 0.2em; padding: 0.4em 0.9em; }
#summary img { max-width: 900px; }
</style></head><body>
<h1>skena-bench: reach the purple goal using the sketch</h1>
<p id="status">waiting for the first episode...</p>
<div class="views" id="views">
  <figure><img id="sketch" alt="sketch"><figcaption>the sketch (blue: you at the start, purple: the goal)
  </figcaption></figure>
  <figure><img id="depth" alt="depth"><figcaption>your depth camera (near is bright)</figcaption></figure>
  <figure id="rgbview" hidden><img id="rgb" alt="rgb"><figcaption>your colour camera</figcaption></figure>
</div>
<p>Keys: <b>W</b> forward 0.25 m, <b>A</b> turn left 30&deg;, <b>D</b> turn right 30&deg;, <b>Space</b> STOP (say you
are there).</p>
<div><button id="b1">W forward</button><button id="b2">A left</button><button id="b3">D right</button>
<button id="b0">Space STOP</button></div>
<div id="summary"></div>
<script>
var waiting = false, shown = null;
function send(action) {
  if (!waiting) return;
  waiting = false;
  fetch("/api/action", {method: "POST", headers: {"Content-Type": "application/json"},
                        body: JSON.stringify({action: action})}).then(refresh);
}
function refresh() {
  fetch("/api/state").then(function (r) { return r.json(); }).then(function (s) {
    var status = document.getElementById("status"), summary = document.getElementById("summary");
    if (s.last && shown !== s.last.episode_id) {
      shown = s.last.episode_id;
      summary.innerHTML = "";
      var h = document.createElement("h2");
      h.textContent = "episode " + s.last.episode_id + ": " + (s.last.success ? "success" : "failure") +
        ", SPL " + (100 * s.last.spl).toFixed(1) + " %, " + s.last.steps + " steps, " +
        s.last.dtg.toFixed(2) + " m from the goal";
      var img = document.createElement("img");
      img.src = s.last.picture; img.alt = "the path you walked over the true layout";
      summary.appendChild(h); summary.appendChild(img);
    }
    if (s.observation) {
      var o = s.observation;
      document.getElementById("sketch").src = "data:image/png;base64," + o.sketch;
      document.getElementById("depth").src = "data:image/png;base64," + o.depth;
      var rgb = document.getElementById("rgb");
      if (o.rgb) { rgb.src = "data:image/png;base64," + o.rgb; document.getElementById("rgbview").hidden = false; }
      status.textContent = "episode " + o.episode_id + ", step " + o.step + " of " + o.max_steps;
      waiting = !o.answered;
    } else {
      status.textContent = s.done ? "all episodes played: the results file is written" : "waiting...";
    }
  });
}
document.addEventListener("keydown", function (e) {
  var key = {"w": 1, "a": 2, "d": 3, " ": 0}[e.key.toLowerCase()];
  if (key !== undefined) { e.preventDefault(); send(key); }
});
[0, 1, 2, 3].forEach(function (a) { document.getElementById("b" + a).onclick = function () { send(a); }; });
setInterval(function () { if (!waiting) refresh(); }, 300);
refresh();
</script></body></html>
"""
