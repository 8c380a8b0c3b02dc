"""What the page servers (play, draw) serve and refuse, and the user-sketch import refuses, and how: one clear reason
each.

A page's server answers its own files (HTML, CSS, JavaScript, shipped in the package) on fixed routes and nothing
else.

A page answers only requests addressed to this machine (a DNS-rebinding page elsewhere cannot drive it), bounds a
body before reading it, refuses NaN, 1e400, a NUL byte and actions that are not JSON integers 0..3 with a reason
instead of a 500, and is served only on ports 1..65535. A broken or huge user-sketch PNG is a MarkerError naming the
file, its size checked from the header before anything is decoded.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import tomllib

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
pytest.importorskip("uvicorn")

from fastapi.testclient import TestClient  # noqa: E402

from skena_bench.cli import main  # noqa: E402
from skena_bench.errors import InvalidArgument  # noqa: E402
from skena_bench.sketch.user import MarkerError, import_user_sketch, load_user_sketch  # noqa: E402
from skena_bench.web import play  # noqa: E402
from skena_bench.web.draw import (  # noqa: E402
    MAX_BODY,
    MAX_DRAWING_POINTS,
    MAX_POINTS,
    MAX_STROKES,
    make_app,
    prepare,
    run_draw,
)
from skena_bench.web.play import PlayState, run_play  # noqa: E402
from skena_bench.web.play import make_app as make_play_app  # noqa: E402
from skena_bench.web.server import PageGuard, start_server  # noqa: E402
from tests.conftest import free_port, user_drawing  # noqa: E402

SPLIT = "val_unseen_low"
PORT = 8766


@pytest.fixture
def draw_app(tmp_path):
    """The draw page's app of episode 1, drawn into ``tmp_path / "store"``."""
    return make_app(prepare(SPLIT, "1", tmp_path / "store"))


@pytest.fixture
def play_state(tmp_path):
    """A play session's state with a step waiting for its action."""
    (tmp_path / "records").mkdir()
    state = PlayState(sidecar=tmp_path / "run.jsonl", records=tmp_path / "records")
    state.current = {"episode_id": "val_unseen-00000", "step": 0}
    return state


def guarded(app, host: str = "127.0.0.1", port: int = PORT) -> TestClient:
    """A client of ``app`` as ``start_server`` serves it on host:port, its requests addressed to 127.0.0.1:port."""
    return TestClient(PageGuard(app, host, port), base_url=f"http://127.0.0.1:{port}")


def drawing(width: object = 4, point: object = 5) -> str:
    """The JSON text of a one-stroke drawing (NaN and 1e400 as the literal text JSON parsers take)."""
    return f'{{"strokes": [{{"tool": "pen", "width": {width}, "points": [[{point}, 5], [50, 50]]}}]}}'


STATIC = Path(play.__file__).parent / "static"
"""The pages' files: ``<page>.html``, ``.css`` and ``.js``."""


def test_each_page_serves_its_html_css_and_js_from_the_package_and_no_other_file(draw_app, play_state):
    for page, app in (("play", make_play_app(play_state)), ("draw", draw_app)):
        client = TestClient(app)
        html = client.get("/")
        assert html.headers["content-type"] == "text/html; charset=utf-8"
        assert html.text == (STATIC / f"{page}.html").read_text(encoding="utf-8")
        assert f'href="/{page}.css"' in html.text and f'<script src="/{page}.js">' in html.text
        for suffix, kind in ((".css", "text/css"), (".js", "text/javascript")):
            answer = client.get(f"/{page}{suffix}", params={"content": "<script>alert(1)</script>"})  # read nowhere
            assert answer.headers["content-type"] == f"{kind}; charset=utf-8"
            assert answer.text == (STATIC / f"{page}{suffix}").read_text(encoding="utf-8")
        other = "draw" if page == "play" else "play"
        for path in (f"/{page}.html", f"/static/{page}.js", f"/{other}.js", "/server.py", "/..%2Fserver.py"):
            assert client.get(path).status_code == 404, path


def test_every_page_file_is_package_data_a_wheel_ships():
    root = Path(play.__file__).parents[1]
    patterns = tomllib.loads((root.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    shipped = {path for pattern in patterns["skena_bench"] for path in root.glob(pattern)}
    files = set(STATIC.iterdir())
    assert {f.suffix for f in files} == {".html", ".css", ".js"} and files <= shipped, sorted(files - shipped)


def test_a_request_for_another_host_is_refused_and_this_machine_is_answered(draw_app, play_state):
    for app, route in ((draw_app, "/api/info"), (make_play_app(play_state), "/api/state")):
        client = guarded(app)
        for host in (f"127.0.0.1:{PORT}", f"localhost:{PORT}", f"LOCALHOST:{PORT}"):
            assert client.get(route, headers={"Host": host}).status_code == 200, host
        for host in (f"evil.example:{PORT}", "evil.example", f"127.0.0.1:{PORT + 1}", "127.0.0.1"):
            answer = client.get(route, headers={"Host": host})
            assert answer.status_code == 421, host
            assert f"only requests for 127.0.0.1:{PORT} or localhost:{PORT}" in answer.json()["detail"]
    lan = guarded(draw_app, host="192.168.1.5")  # --host 192.168.1.5: its own name is answered too
    assert lan.get("/api/info", headers={"Host": f"192.168.1.5:{PORT}"}).status_code == 200
    assert lan.get("/api/info", headers={"Host": f"evil.example:{PORT}"}).status_code == 421


def raw_answer(port: int, request: str) -> bytes:
    """What the server on ``port`` answers to ``request`` (sent as is, perhaps cut short), until it hangs up."""
    answer = b""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
        raw.sendall(request.encode())
        while chunk := raw.recv(65536):
            answer += chunk
    return answer


def test_the_running_server_refuses_a_rebinding_host_and_a_10_mb_body_without_reading_it(play_state):
    port = free_port()
    server, thread = start_server(make_play_app(play_state), "127.0.0.1", port, "test-guarded")
    try:
        rebound = raw_answer(port, f"GET /api/state HTTP/1.1\r\nHost: evil.example:{port}\r\n\r\n")
        assert rebound.startswith(b"HTTP/1.1 421") and b"the request's Host: evil.example" in rebound
        big = raw_answer(port, f"POST /api/action HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: "
                               f"application/json\r\nContent-Length: {10_000_000}\r\n\r\n{{\"action\":")  # fmt: skip
        assert big.startswith(b"HTTP/1.1 413") and b"larger than this page takes (1024 bytes)" in big  # 10 B read
        fine = raw_answer(port, f"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n")
        assert fine.startswith(b"HTTP/1.1 200")
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def test_a_streamed_body_is_refused_once_it_passes_the_limit_not_read_to_its_end(draw_app):
    chunk, sent = b" " * 1_000_000, []
    answers = []

    async def receive():  # 10 MB in 1 MB chunks, with no Content-Length (chunked)
        sent.append(len(chunk))
        return {"type": "http.request", "body": chunk, "more_body": len(sent) < 10}

    async def send(message):
        answers.append(message)

    scope = {"type": "http", "method": "POST", "path": "/api/save", "query_string": b"",
             "headers": [(b"host", f"127.0.0.1:{PORT}".encode()), (b"content-type", b"application/json")]}  # fmt: skip
    asyncio.run(PageGuard(draw_app, "127.0.0.1", PORT)(scope, receive, send))
    assert answers[0]["status"] == 413 and sum(sent) <= MAX_BODY + len(chunk) < 10_000_000
    assert f"larger than this page takes ({MAX_BODY} bytes)" in json.loads(answers[1]["body"])["detail"]
    client = guarded(draw_app)
    big = client.post("/api/save", content=b" " * 10_000_000, headers={"Content-Type": "application/json"})
    assert big.status_code == 413  # refused from its Content-Length


def test_the_largest_drawing_the_page_sends_fits_the_body_limit(draw_app):
    """MAX_POINTS points in each of the first strokes, the rest of MAX_DRAWING_POINTS spread over MAX_STROKES, each
    point at the canvas limits in the page's tenths of a pixel."""
    full = MAX_DRAWING_POINTS // MAX_POINTS - 1
    rest = (MAX_DRAWING_POINTS - full * MAX_POINTS) // (MAX_STROKES - full)
    strokes = [{"tool": "pen", "width": 24.5, "points": [[-511.9, 1023.9]] * n} for n in [MAX_POINTS] * full]
    strokes += [{"tool": "eraser", "width": 24.5, "points": [[-511.9, 1023.9]] * rest}] * (MAX_STROKES - full)
    body = json.dumps({"strokes": strokes}, separators=(",", ":"))
    assert 3_000_000 < len(body) < MAX_BODY < 10_000_000
    answer = guarded(draw_app).post("/api/save", content=body, headers={"Content-Type": "application/json"})
    assert answer.status_code == 200 and answer.json()["stored"]  # read and stored, not refused


@pytest.mark.parametrize(("width", "point"), [("NaN", 5), ("1e400", 5), ("Infinity", 5), (4, "NaN"), (4, "1e400")])
def test_nan_and_1e400_in_a_drawing_are_refused_with_422_and_a_reason(draw_app, width, point):
    answer = TestClient(draw_app).post("/api/save", content=drawing(width, point),
                                       headers={"Content-Type": "application/json"})  # fmt: skip
    assert answer.status_code == 422
    assert "Input should be a finite number" in answer.json()["detail"]
    assert ("body.strokes.0.width" if width != 4 else "body.strokes.0.points.0.0") in answer.json()["detail"]


@pytest.mark.parametrize("action", ['"1"', "true", "false", "1.0", "NaN", "1e400", "4", "-1", "null"])
def test_only_a_json_integer_0_to_3_is_an_action(play_state, action):
    client = TestClient(make_play_app(play_state))
    answer = client.post("/api/action", content=f'{{"action": {action}}}', headers={"Content-Type": "application/json"})
    assert answer.status_code == 422 and "body.action" in answer.json()["detail"], answer.text
    assert not play_state.current.get("answered")  # still waiting for a real action


def test_an_integer_action_reaches_the_agent(play_state):
    answer = TestClient(make_play_app(play_state)).post("/api/action", json={"action": 1})
    assert answer.status_code == 200 and answer.json() == {"action": "MOVE_FORWARD"}
    assert play.actions().get_nowait() == 1  # taken off the queue, so that no other test's agent gets it


def test_a_nul_byte_in_a_picture_name_is_refused_with_400(play_state):
    client = TestClient(make_play_app(play_state))
    for path in ("/records/%00.png", "/records/a%00b.png", "/records/x.png%00"):
        answer = client.get(path)
        assert answer.status_code == 400 and "NUL byte" in answer.json()["detail"], path


@pytest.mark.parametrize("port", [99999, 65536, 0, -1])
def test_a_port_outside_1_to_65535_is_refused_in_one_line(tmp_path, port):
    with pytest.raises(InvalidArgument, match=rf"--port {port} is outside 1\.\.65535"):
        run_play("val_unseen_high", str(tmp_path / "human.json"), episodes=1, port=port, open_browser=False)
    with pytest.raises(InvalidArgument, match=rf"--port {port} is outside 1\.\.65535"):
        run_draw(prepare(SPLIT, "1", tmp_path / "store"), port=port, open_browser=False, stay=False)


def test_draw_on_port_99999_says_so_in_one_line(tmp_path, capsys):
    assert main(["draw", "--split", SPLIT, "--episode", "1", "--store", str(tmp_path), "--no-browser",
                 "--port", "99999"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert err == "skena-bench draw: error: --port 99999 is outside 1..65535; give a free port, e.g. --port 8765\n"


def test_play_on_a_finished_results_file_suggests_an_option_play_has(tmp_path):
    out = tmp_path / "human.json"
    out.write_text("{}")
    with pytest.raises(InvalidArgument, match="give another --out") as refused:
        run_play("val_unseen_high", str(out), episodes=1, port=free_port(), open_browser=False)
    assert "--overwrite" not in str(refused.value)


def png_declaring(width: int, height: int) -> bytes:
    """A tiny PNG whose header declares width x height RGB pixels (a decompression bomb), with one row of data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    row = zlib.compress(b"\x00" * (1 + 3 * min(width, 4096)))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", row) + chunk(b"IEND", b"")


@pytest.fixture
def drawn_png(tmp_path):
    """A good drawing's PNG bytes."""
    path = tmp_path / "good.png"
    cv2.imwrite(str(path), cv2.cvtColor(user_drawing(), cv2.COLOR_RGB2BGR))
    return path.read_bytes()


def broken_pngs(good: bytes) -> dict[str, tuple[bytes, str]]:
    """{name: (the file's bytes, what the refusal says)} of the broken and hostile PNGs a user may give."""
    return {
        "truncated.png": (good[: len(good) // 2], "cut short or corrupt"),
        "text.png": (b"these are notes, not a drawing\n", "not a picture"),
        "cut-header.png": (good[:20], "header is cut short"),
        "bomb.png": (png_declaring(100_000, 100_000), "declares 100000 x 100000 pixels, more than the 100 megapixels"),
        "bomb-under-pillow-limit.png": (png_declaring(12_000, 12_000), "declares 12000 x 12000 pixels"),
    }


@pytest.mark.parametrize("name", ["truncated.png", "text.png", "cut-header.png", "bomb.png",
                                  "bomb-under-pillow-limit.png"])  # fmt: skip
def test_a_broken_or_huge_drawing_is_refused_on_import_naming_the_file(tmp_path, drawn_png, name):
    content, message = broken_pngs(drawn_png)[name]
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MarkerError, match=message) as refused:
        import_user_sketch(path, tmp_path / "store", "val_seen_high", "val_seen-00001", heading_degrees=90)
    assert str(path) in str(refused.value)
    assert not (tmp_path / "store" / "val_seen_high" / "val_seen-00001.json").exists()


@pytest.mark.parametrize(("content", "message"), [
    (b"", "is no PNG"), (b"GIF89a not a png", "is no PNG"), (b"\x89PNG\r\n\x1a\n\x00", "header is cut short"),
    (png_declaring(100_000, 100_000), "declares 100000 x 100000 pixels, more than the 16 megapixels"),
    (png_declaring(256, 256), "cannot be decoded"), (None, "cannot be decoded")],
    ids=["empty", "gif", "cut-header", "bomb", "missing-rows", "truncated"])  # fmt: skip
def test_a_broken_or_huge_stored_sketch_is_refused_on_load_naming_the_file(tmp_path, drawn_png, content, message):
    (tmp_path / "good.png").write_bytes(drawn_png)
    meta = import_user_sketch(tmp_path / "good.png", tmp_path / "store", "val_seen_high", "val_seen-00001")
    stored = meta.parent / "val_seen-00001.png"
    stored.write_bytes(stored.read_bytes()[:200] if content is None else content)
    with pytest.raises(MarkerError, match=message) as refused:
        load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00001")
    assert str(stored) in str(refused.value)


def test_unreadable_stored_metadata_is_refused_naming_the_file(tmp_path, drawn_png):
    (tmp_path / "good.png").write_bytes(drawn_png)
    meta = import_user_sketch(tmp_path / "good.png", tmp_path / "store", "val_seen_high", "val_seen-00001")
    for text in ("{not json", '{"episode_id": "val_seen-00001"}', "[1, 2]"):
        meta.write_text(text)
        with pytest.raises(MarkerError, match=f"cannot read the user sketch metadata {meta}"):
            load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00001")


def test_an_eval_on_a_broken_stored_sketch_stops_with_a_user_error_naming_it(tmp_path, drawn_png):
    from skena_bench.errors import UserError
    from tests.conftest import evaluate

    (tmp_path / "good.png").write_bytes(drawn_png)
    store = tmp_path / "store"
    meta = import_user_sketch(tmp_path / "good.png", store, "val_unseen_high", "val_unseen-00000")
    (meta.parent / "val_unseen-00000.png").write_bytes(png_declaring(100_000, 100_000))
    with pytest.raises(UserError, match="val_unseen-00000.png declares 100000 x 100000 pixels") as refused:
        evaluate(tmp_path, agent="random", user_sketches=str(store))
    assert "Traceback" not in str(refused.value)


def test_the_drawing_page_shows_the_heading_arrow_only_for_a_task_v1_dataset(tmp_path):
    """On the default (task v2) dataset the canvas shows the two discs, as its sketches do, so a drawing leaks no
    heading; on sor-procedural-v2 (task v1) it shows the arrow too."""
    from skena_bench.sketch.user import find_markers
    from skena_bench.web.draw import canvas_with_markers

    counts = {}
    for data in (None, "sor-procedural-v2"):
        task = prepare(SPLIT, "1", tmp_path / f"store-{data}", data=data)
        paper = canvas_with_markers(task)
        blue = (paper[..., 2] > 180) & (paper[..., 0] < 100)  # the start marker's colour
        counts[data] = int(blue.sum())
        markers = find_markers(paper)
        assert np.allclose(markers.start * paper.shape[0], task.start, atol=3)
    assert counts["sor-procedural-v2"] > 1.2 * counts[None]  # the arrow adds start-coloured ink beside the disc
