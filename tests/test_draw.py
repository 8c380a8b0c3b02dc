"""skena-bench draw without a browser: the server's routes, the drawing it stores, and its refusals.

The page itself, driven by mouse strokes in a real Chromium, is tested in tests/test_browser.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

from fastapi.testclient import TestClient  # noqa: E402

from skena_bench.cli import main  # noqa: E402
from skena_bench.errors import UserError  # noqa: E402
from skena_bench.sketch.user import find_markers  # noqa: E402
from skena_bench.web.draw import CANVAS, INK, Drawing, make_app, prepare, render_drawing  # noqa: E402

SPLIT = "val_unseen_low"


def pen(*points, width=4):
    return {"tool": "pen", "width": width, "points": [list(p) for p in points]}


def test_strokes_are_drawn_in_order_and_the_markers_stay_on_top(tmp_path):
    task = prepare(SPLIT, "1", tmp_path)
    sx, sy = (int(round(v)) for v in task.start)
    drawing = Drawing(strokes=[pen((20, 100), (490, 100)), {"tool": "eraser", "width": 20, "points": [[250, 100]]},
                               pen((sx - 40, sy), (sx + 40, sy), width=8)])  # fmt: skip
    image = render_drawing(task, drawing)
    assert image.shape == (CANVAS, CANVAS, 3) and np.array_equal(image, render_drawing(task, drawing))
    assert tuple(image[100, 60]) == INK and tuple(image[100, 250]) == (255, 255, 255)  # drawn, then erased
    found = find_markers(image)  # the pen ran through the start disc; the marker is drawn over it
    assert np.allclose(found.start * CANVAS, task.start, atol=1.5)
    assert np.allclose(found.goal * CANVAS, task.goal, atol=1.5)


def test_the_server_stores_a_drawing_and_refuses_what_it_cannot_store(tmp_path):
    task = prepare(SPLIT, "val_unseen-00002", tmp_path / "store")
    client = TestClient(make_app(task))
    assert client.get("/api/info").json()["mode"] == "layout" and client.get("/api/frames").status_code == 404
    assert client.get("/reference.png").headers["content-type"] == "image/png"
    assert client.get("/stored.png").status_code == 404  # nothing saved yet
    refusals = {
        "an eraser alone": {"strokes": [{"tool": "eraser", "width": 9, "points": [[5, 5], [9, 9]]}]},
        "an unknown tool": {"strokes": [{"tool": "spray", "width": 4, "points": [[5, 5]]}]},
        "a stroke with no points": {"strokes": [{"tool": "pen", "width": 4, "points": []}]},
        "a point off the canvas": {"strokes": [pen((5, 5), (5, 99999))]},
        "a width of 500": {"strokes": [pen((5, 5), (50, 5), width=500)]},
        "not a drawing": {"image": "data:image/png;base64,AAAA"},
    }
    for what, body in refusals.items():
        answer = client.post("/api/save", json=body)
        assert answer.status_code == 422, what
    assert "nothing is drawn" in client.post("/api/save", json=refusals["an eraser alone"]).json()["detail"]
    assert "outside the 512 x 512 canvas" in client.post("/api/save", json=refusals["a point off the canvas"]).text
    assert not task.meta_path.exists()  # nothing refused was stored
    saved = client.post("/api/save", json={"strokes": [pen((30, 30), (480, 30), (480, 480))]})
    assert saved.status_code == 200 and saved.json()["stored"] == str(task.meta_path)
    meta = json.loads(task.meta_path.read_text())
    assert meta["episode_id"] == "val_unseen-00002" and meta["drawn_from"] == "layout"
    assert (task.meta_path.parent / meta["original_file"]).is_file()  # the full-size drawing, kept
    assert client.get("/stored.png").content == (task.meta_path.parent / meta["sketch_file"]).read_bytes()


def test_drawing_from_views_serves_frames_and_never_the_layout(tmp_path):
    task = prepare(SPLIT, "0", tmp_path, from_views=True, resolution=32)
    client = TestClient(make_app(task))
    frames = client.get("/api/frames").json()
    assert len(frames) == len(task.frames) > 1 and frames[0]["depth"] and frames[0]["rgb"]
    assert client.get("/reference.png").status_code == 404 and client.get("/api/info").json()["mode"] == "views"
    # The start faces up; the goal lies where it is relative to the start, at the start frame's scale.
    ep = task.episode
    dx, dy = np.subtract(ep.goal_position, ep.start_position)
    c, s = np.cos(ep.start_heading), np.sin(ep.start_heading)
    forward, left = c * dx + s * dy, -s * dx + c * dy
    up, right = task.start[1] - task.goal[1], task.goal[0] - task.start[0]
    assert np.isclose(np.arctan2(up, right), np.arctan2(forward, -left), atol=1e-6)
    assert all(0 < v < CANVAS for v in (*task.start, *task.goal))
    depth_only = prepare(SPLIT, "0", tmp_path / "fast", from_views=True, renderer="fast", resolution=32)
    assert len(depth_only.frames) == len(task.frames) and depth_only.frames[0]["rgb"] is None  # fast draws no RGB


def test_bad_episodes_and_stored_sketches_are_refused_with_what_to_do(tmp_path, capsys):
    with pytest.raises(UserError, match="no episode 'nope' in val_unseen_low; give an index 0..399"):
        prepare(SPLIT, "nope", tmp_path)
    (tmp_path / SPLIT).mkdir()
    (tmp_path / SPLIT / "val_unseen-00004.json").write_text("{}")
    assert main(["draw", "--split", SPLIT, "--episode", "4", "--store", str(tmp_path), "--no-browser"]) == 2
    err = capsys.readouterr().err
    assert "a sketch for val_unseen-00004 is already stored" in err and "pass --overwrite" in err


SEES_INK = '''
class SeesInk:
    """STOP at once when the sketch's top-left corner is inked (the drawn sketch), else walk."""
    name = "sees-ink"
    version = "1"

    def reset(self, start):
        pass

    def act(self, observation):
        return 0 if observation["sketch"][:8, :8].mean() < 128 else 1
'''


def test_eval_on_user_sketches_plays_only_the_drawn_episodes_with_their_drawings(tmp_path):
    from skena_bench.eval.leaderboard import write_leaderboard
    from skena_bench.eval.runner import EvalConfig, RunError, run_eval
    from skena_bench.sketch.user import stored_user_sketches
    from skena_bench.web.draw import save

    store = tmp_path / "drawn"
    corner = pen((0, 0), (40, 0), (40, 40), (0, 40), width=64)  # ink over the paper's top-left corner
    for episode in ("5", "2"):
        save(prepare(SPLIT, episode, store), Drawing(strokes=[corner]))
    agent = tmp_path / "sees_ink.py"
    agent.write_text(SEES_INK)
    config = EvalConfig(agent=f"{agent}:SeesInk", split=SPLIT, out=str(tmp_path / "r.json"), resolution=32,
                        user_sketches=str(store))  # fmt: skip
    results, path = run_eval(config, progress=False)
    assert [r["index"] for r in results["episodes"]] == [2, 5]
    assert all(r["steps"] == 1 and r["called_stop"] for r in results["episodes"])  # each saw its drawing
    block = results["run"]["user_sketches"]
    assert block["store"] == str(store) and block["episodes"] == 2 and len(block["sha256"]) == 64
    stored = stored_user_sketches(store, SPLIT)  # each record names the drawing it was shown
    assert [r["sketch_sha256"] for r in results["episodes"]] == [stored[r["episode_id"]] for r in results["episodes"]]
    shipped = run_eval(EvalConfig(agent=f"{agent}:SeesInk", split=SPLIT, episodes=1, resolution=32,
                                  out=str(tmp_path / "shipped.json")), progress=False)[0]  # fmt: skip
    assert shipped["episodes"][0]["steps"] > 1  # the shipped sketch has a blank corner
    _, md, board = write_leaderboard([path], tmp_path / "lb")
    assert list(board["status"]) == ["user sketches"] and "Listed apart, not ranked" in md.read_text()
    for bad, message in ((dict(user_sketches=str(tmp_path / "none")), "no such directory"),
                         (dict(user_sketches=str(tmp_path)), "no user sketches for val_unseen_low"),
                         (dict(user_sketches=str(store), split="train"), "choose one of"),
                         (dict(user_sketches=str(store), episodes=3), "outside 1..2 for val_unseen_low (the episodes "
                                                                      "with a user sketch")):  # fmt: skip
        with pytest.raises(RunError, match=message.replace("(", r"\(").replace(".", r"\.")):
            run_eval(EvalConfig(**{**config.__dict__, "out": str(tmp_path / "x.json"), **bad}), progress=False)


def test_a_page_on_a_port_in_use_is_refused_instead_of_waiting_forever(tmp_path):
    import socket

    from skena_bench.web.server import start_server

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(UserError, match=f"could not serve on 127.0.0.1:{port} .*pass --port"):
            start_server(make_app(prepare(SPLIT, "1", tmp_path)), "127.0.0.1", port, "test-server")
