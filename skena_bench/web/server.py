"""What every page's server shares (``skena-bench play`` and ``skena-bench draw``): the guard in front of its app,
the app itself with the page's own files, the start, and the pictures pages show.

A page's HTML, CSS and JavaScript are files of this package (``skena_bench/web/static/<page>.html|css|js``, read
with ``importlib.resources``), served at ``GET /``, ``GET /<page>.css`` and ``GET /<page>.js``: fixed routes, no
path comes from the request. Bound to 127.0.0.1 unless ``--host`` says otherwise; every request passes
``PageGuard`` first. FastAPI and uvicorn (the ``web`` extra) are imported only when an app is made or served, so
the human agent's process, which imports ``skena_bench.web.play``, needs neither.
"""

from __future__ import annotations

import base64
import contextlib
import json
from importlib import resources

import cv2
import numpy as np

from skena_bench.errors import InvalidArgument

PAGE_FILES = {".html": "text/html; charset=utf-8", ".css": "text/css; charset=utf-8",
              ".js": "text/javascript; charset=utf-8"}  # fmt: skip
"""A page's files: suffix -> the media type it is served as."""


def page_file(page: str, suffix: str) -> str:
    """The text of ``static/<page><suffix>``, a file shipped in the package."""
    return (resources.files("skena_bench.web") / "static" / f"{page}{suffix}").read_text(encoding="utf-8")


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


def page_app(title: str, page: str, max_body: int):
    """A FastAPI app serving the page ``page`` (``static/<page>.html`` at ``/``, its CSS and JavaScript beside it)
    that takes bodies of at most ``max_body`` bytes (its ``PageGuard`` refuses larger ones): no docs routes, and a
    body that does not validate refused with 422 and one line naming each bad field (FastAPI's own answer echoes
    the values, and fails with a 500 on NaN or 1e400)."""
    from fastapi import FastAPI
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse

    app = FastAPI(title=title, docs_url=None, redoc_url=None, openapi_url=None)
    app.state.max_body = max_body

    @app.exception_handler(RequestValidationError)
    async def refuse(request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(f"{'.'.join(str(k) for k in e['loc'])}: {e['msg']}" for e in exc.errors())
        return JSONResponse({"detail": problems}, status_code=422)

    for suffix, media_type in PAGE_FILES.items():  # read when the app is made: a missing file fails here, not later
        route = "/" if suffix == ".html" else f"/{page}{suffix}"
        app.add_api_route(route, _answer(page_file(page, suffix), media_type), methods=["GET"], include_in_schema=False)
    return app


def _answer(content: str, media_type: str):
    """A route that answers ``content``; it takes no parameter, so nothing of the request reaches the answer."""
    from fastapi.responses import Response

    def serve():
        return Response(content, media_type=media_type)

    return serve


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
