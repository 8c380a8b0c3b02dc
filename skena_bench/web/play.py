"""``skena-bench play``: a person plays val episodes in a browser, and the runner scores them like any agent.

The person is an agent (``HumanAgent``, registered as ``human``, not privileged), so the whole runner applies:
the same env, every finished episode appended to the sidecar as it ends (a closed browser or a killed server loses
nothing; ``--resume`` continues), and a normal results file that ``validate`` and ``leaderboard`` take. The agent
runs in the runner's worker process; it hands each observation to the page's server (in the ``play`` process)
through a ``multiprocessing`` manager's queues and waits for the person's action. The page's server (FastAPI,
made by ``make_app``) accepts only the four actions, and sends the true layout only after an episode has ended: the
recorder's picture of the walked path over it, with the episode's metrics.

Routes: ``GET /`` the page (``static/play.html``, its CSS and JavaScript beside it); ``GET /api/state`` what to
show now (the sketch, depth and RGB of the current step, or the summary of the episode that just ended, or that the
run is over); ``POST /api/action`` one of the four actions, a JSON integer 0..3 (anything else, ``"1"``, ``true`` or
``1.0`` too, is refused with 422, and an action when none is awaited with 409); ``GET /records/{name}`` a picture
the recorder wrote after an episode (names outside the record folder are refused with 404, a name holding a NUL byte
with 400). Served behind ``skena_bench.web.server.PageGuard``.
"""

# No ``from __future__ import annotations`` here: FastAPI reads the type of ``act``'s body from its annotation, and
# that type (``Action``) is made inside ``make_app``, where a postponed, string annotation could not find it. It is
# made there so that the agent's process, which imports this module, never imports pydantic.
import json
import os
import queue
import threading
from dataclasses import dataclass, field
from multiprocessing.managers import BaseManager
from pathlib import Path
from typing import Annotated, Any

from skena_bench.agents import EpisodeStart
from skena_bench.core import file_stem
from skena_bench.errors import InvalidArgument, UserError
from skena_bench.web.server import check_port, depth_image, page_app, png_base64, start_server

ADDRESS_VARIABLE = "SKENA_PLAY_ADDRESS"
AUTHKEY_VARIABLE = "SKENA_PLAY_AUTHKEY"


class PlayError(UserError, RuntimeError):
    """The human agent was started outside ``skena-bench play``, or lost its page's server."""


_observations: queue.Queue = queue.Queue()
_actions: queue.Queue = queue.Queue()


class Channel(BaseManager):
    """The two queues between the agent (in a runner worker) and the page's server: observations out, actions in."""


def observations() -> queue.Queue:
    """The queue of observations (served by the ``play`` process; the agent gets a proxy of it)."""
    return _observations


def actions() -> queue.Queue:
    """The queue of the person's actions."""
    return _actions


Channel.register("observations", callable=observations)
Channel.register("actions", callable=actions)


def serve_channel() -> tuple[str, str]:
    """Serve the queues from a thread of this process; (address, authkey hex) for the agent's env vars."""
    authkey = os.urandom(16)
    server = Channel(address=("127.0.0.1", 0), authkey=authkey).get_server()
    threading.Thread(target=server.serve_forever, daemon=True, name="play-channel").start()
    host, port = server.address
    return f"{host}:{port}", authkey.hex()


class HumanAgent:
    """A person at a browser, through ``skena-bench play``."""

    name = "human"
    version = "1"
    privileged = False
    warmup = False  # an act() shows a page to the person: no warm-up on a blank observation

    def __init__(self, checkpoint: str | None = None):
        address, authkey = os.environ.get(ADDRESS_VARIABLE), os.environ.get(AUTHKEY_VARIABLE)
        if not address or not authkey:
            raise PlayError("the human agent plays through a browser: run `skena-bench play --split SPLIT --out "
                            "human.json` (it serves the page and starts the episodes)")  # fmt: skip
        host, _, port = address.rpartition(":")
        channel = Channel(address=(host, int(port)), authkey=bytes.fromhex(authkey))
        try:
            channel.connect()
        except OSError as exc:
            raise PlayError(f"cannot reach the play server at {address} ({exc})") from None
        self._out = channel.observations()
        self._in = channel.actions()
        self._episode: dict[str, Any] = {}
        self._step = 0

    def reset(self, start: EpisodeStart) -> None:
        self._episode = {"episode_id": start.episode_id, "max_steps": start.task.max_steps}
        self._step = 0

    def act(self, observation: dict[str, Any]) -> int:
        message = {
            **self._episode,
            "step": self._step,
            "sketch": png_base64(observation["sketch"]),
            "depth": png_base64(depth_image(observation["depth"])),
            "rgb": png_base64(observation["rgb"]) if "rgb" in observation else None,
        }
        self._out.put(message)
        action = self._in.get()
        self._step += 1
        return int(action)


ACTIONS = {0: "STOP", 1: "MOVE_FORWARD", 2: "TURN_LEFT", 3: "TURN_RIGHT"}
MAX_BODY = 1024
"""The largest body the server takes, in bytes: an action is ``{"action": 3}``."""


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
                message = observations().get(timeout=0.2)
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
    from fastapi.responses import FileResponse
    from pydantic import BaseModel, Field

    class Action(BaseModel):
        """The body of ``POST /api/action``."""

        action: Annotated[int, Field(strict=True, ge=0, le=3)]  # strict: "1", true and 1.0 are not actions

    app = page_app("skena-bench play", "play", MAX_BODY)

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
        actions().put(body.action)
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


def run_play(
    split: str,
    out: str,
    episodes: int | None = None,
    host: str = "127.0.0.1",
    port: int = 8765,
    open_browser: bool = True,
    resume: bool = False,
    data: str | None = None,
    renderer: str = "tiny",
    resolution: int = 128,
    stay: bool = True,
    on_ready=None,
    stay_until=None,
):
    """Serve the page, play the episodes through the runner, write the results file; (results, path).

    The person sees the depth image, and the RGB image too where ``renderer`` draws it (the results file says so).

    ``stay``: keep serving after the last episode (for its summary) until Ctrl-C, or until the ``threading.Event``
    ``stay_until`` is set. ``on_ready(url)`` is called once the server answers (tests drive the page from it).
    """
    import time
    import webbrowser

    from skena_bench.eval.runner import EvalConfig, run_eval, sidecar_path
    from skena_bench.sim.renderer import renderer_class

    check_port(port)  # before the channel and the run start, as start_server checks it for every page
    results = Path(out)
    if results.exists():  # the runner's refusal would suggest --overwrite, which play has not
        raise InvalidArgument(f"{results} already exists: that session is over, and play never replaces a results "
                              "file; give another --out to play again")  # fmt: skip
    address, authkey = serve_channel()
    os.environ[ADDRESS_VARIABLE], os.environ[AUTHKEY_VARIABLE] = address, authkey  # the worker inherits them
    records = results.with_name(results.stem + "_records")
    config = EvalConfig(agent="human", split=split, episodes=episodes, out=str(results), resume=resume, data=data,
                        workers=1, batch=1, renderer=renderer, resolution=resolution, record=str(records),
                        step_timeout=0, episode_timeout=0, rgb=renderer_class(renderer).supports_rgb)  # fmt: skip
    config.check()
    state = PlayState(sidecar=sidecar_path(results), records=records, results=results)
    server, _ = start_server(make_app(state), host, port, "play-server")
    stop = threading.Event()
    threading.Thread(target=state.pump, args=(stop,), daemon=True, name="play-pump").start()
    url = f"http://{host}:{port}/"
    print(f"play at {url} (Ctrl-C stops; --resume continues where it stopped)", flush=True)
    if on_ready is not None:
        on_ready(url)
    if open_browser:
        webbrowser.open(url)
    try:
        done = run_eval(config, progress=False)
        state.done = True
        if stay:
            print(f"all episodes played; wrote {done[1]}. The page shows the last summary until Ctrl-C.", flush=True)
            while stay_until is None or not stay_until.is_set():
                time.sleep(0.2)
        return done
    except KeyboardInterrupt:
        return None
    finally:
        stop.set()
        server.should_exit = True
