"""``skena-bench play``: a person plays val episodes in a browser, and the runner scores them like any agent.

The person is an agent (``HumanAgent``, registered as ``human``, not privileged), so the whole runner applies:
the same env, every finished episode appended to the sidecar as it ends (a closed browser or a killed server loses
nothing; ``--resume`` continues), and a normal results file that ``validate`` and ``leaderboard`` take. The agent
runs in the runner's worker process; it hands each observation to the page's server (in the ``play`` process)
through a ``multiprocessing`` manager's queues and waits for the person's action. The server
(``skena_bench.web.server``, FastAPI) accepts only the four actions, and sends the true layout only after an
episode has ended: the recorder's picture of the walked path over it, with the episode's metrics.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import queue
from multiprocessing.managers import BaseManager
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from skena_bench.agents import EpisodeStart
from skena_bench.errors import InvalidArgument, UserError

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
    import threading

    authkey = os.urandom(16)
    server = Channel(address=("127.0.0.1", 0), authkey=authkey).get_server()
    threading.Thread(target=server.serve_forever, daemon=True, name="play-channel").start()
    host, port = server.address
    return f"{host}:{port}", authkey.hex()


def png_bytes(image: np.ndarray) -> bytes:
    """An RGB, RGBA or grey uint8 image as PNG bytes."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA if image.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def png_base64(image: np.ndarray) -> str:
    """An RGB, RGBA or grey uint8 image as a base64 PNG."""
    return base64.b64encode(png_bytes(image)).decode()


def check_port(port: int) -> None:
    """InvalidArgument unless a page can be served on ``port`` and reached at the URL that names it (1..65535)."""
    if not 1 <= port <= 65535:
        raise InvalidArgument(f"--port {port} is outside 1..65535; give a free port, e.g. --port 8765")


def page_hosts(host: str, port: int) -> frozenset[str]:
    """The ``Host`` headers a page served on ``host``:``port`` answers: this machine's names, and ``host`` itself."""
    names = {"127.0.0.1", "localhost", (f"[{host}]" if ":" in host else host).lower()}
    return frozenset({f"{name}:{port}" for name in names} | (names if port == 80 else set()))


class PageGuard:
    """The page's app behind the checks every page server makes before the app sees a request (an ASGI app).

    A request is answered only when its ``Host`` is one of ``page_hosts`` (so a web page elsewhere that rebinds its
    own name to 127.0.0.1 cannot drive the session: 421), and its body is at most the app's ``max_body`` bytes
    (see ``page_app``): refused from its Content-Length before a byte is read, or as soon as the streamed bytes
    pass the limit (413).
    """

    def __init__(self, app, host: str, port: int):
        self.app, self.hosts, self.max_body = app, page_hosts(host, port), int(app.state.max_body)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        hosts = [value.decode("latin-1").lower() for key, value in scope["headers"] if key == b"host"]
        lengths = [value for key, value in scope["headers"] if key == b"content-length"]
        if len(hosts) != 1 or hosts[0] not in self.hosts:
            asked = ", ".join(hosts) or "none"
            await _refuse(send, 421, f"this page answers only requests for {' or '.join(sorted(self.hosts))} "
                                     f"(the request's Host: {asked})")  # fmt: skip
            return
        if any(int(length) > self.max_body for length in lengths):  # h11 has refused lengths not a number
            await _refuse(send, 413, f"the body is larger than this page takes ({self.max_body} bytes)")
            return
        messages, size = [], 0
        while True:  # read the body here, so that no more than max_body bytes of it are ever held
            message = await receive()
            messages.append(message)
            size += len(message.get("body", b""))
            if size > self.max_body:
                await _refuse(send, 413, f"the body is larger than this page takes ({self.max_body} bytes)")
                return
            if message["type"] != "http.request" or not message.get("more_body", False):
                break

        async def replay():
            return messages.pop(0) if messages else await receive()

        await self.app(scope, replay, send)


async def _refuse(send, status: int, reason: str) -> None:
    """Answer ``status`` with ``{"detail": reason}``, as the pages' own refusals do."""
    body = json.dumps({"detail": reason}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]  # fmt: skip
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def page_app(title: str, max_body: int):
    """A FastAPI app for a page that takes bodies of at most ``max_body`` bytes (its ``PageGuard`` refuses larger
    ones): no docs routes, and a body that does not validate refused with 422 and one line naming each bad field
    (FastAPI's own answer echoes the values, and fails with a 500 on NaN or 1e400)."""
    from fastapi import FastAPI
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse

    app = FastAPI(title=title, docs_url=None, redoc_url=None, openapi_url=None)
    app.state.max_body = max_body

    @app.exception_handler(RequestValidationError)
    async def refuse(request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(f"{'.'.join(str(k) for k in e['loc'])}: {e['msg']}" for e in exc.errors())
        return JSONResponse({"detail": problems}, status_code=422)

    return app


def start_server(app, host: str, port: int, name: str):
    """Serve ``app`` behind a ``PageGuard`` with uvicorn from a daemon thread; (server, thread) once it answers.

    InvalidArgument for a port outside 1..65535, or when it cannot serve there (the port in use, say) instead of
    waiting for a server that never starts.
    """
    import threading
    import time

    import uvicorn

    check_port(port)
    server = uvicorn.Server(uvicorn.Config(PageGuard(app, host, port), host=host, port=port,
                                           log_level="warning"))  # fmt: skip

    def run() -> None:
        with contextlib.suppress(SystemExit):  # uvicorn exits when it cannot bind (and logs why); reported below
            server.run()

    thread = threading.Thread(target=run, daemon=True, name=name)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            raise InvalidArgument(f"could not serve on {host}:{port} (is the port in use? pass --port)")
        time.sleep(0.05)
    return server, thread


def depth_image(depth: np.ndarray, max_depth: float = 5.0) -> np.ndarray:
    """Depth (H, W, 1) metres as a grey uint8 image, near bright, far dark."""
    return (255 * (1 - np.clip(depth[..., 0] / max_depth, 0, 1))).astype(np.uint8)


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
    import threading
    import time
    import webbrowser

    from skena_bench.eval.runner import EvalConfig, run_eval, sidecar_path
    from skena_bench.sim.renderer import renderer_class
    from skena_bench.web.server import PlayState, make_app

    check_port(port)  # before the channel and the run start, as start_server checks it for every page
    results = Path(out)
    if results.exists():  # the runner's refusal would suggest --overwrite, which play has not
        raise InvalidArgument(f"{results} already exists: that session is over, and play never replaces a results "
                              "file; give another --out to play again")  # fmt: skip
    address, authkey = serve_channel()
    os.environ[ADDRESS_VARIABLE], os.environ[AUTHKEY_VARIABLE] = address, authkey  # the worker inherits them
    records = results.with_name(results.stem + "_records")
    config = EvalConfig(agent="human", split=split, episodes=episodes, out=str(results), resume=resume, data=data,
                        renderer=renderer, resolution=resolution, record=str(records), step_timeout=0,
                        episode_timeout=0, rgb=renderer_class(renderer).supports_rgb)  # fmt: skip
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
