"""The three pages in a real headless Chromium (Debian's ``chromium``, driven by playwright): play by key presses,
draw strokes with the mouse, and the leaderboard's rows.

CI installs Chromium and sets ``SKENA_REQUIRE_BROWSER=1``, so there a missing browser fails instead of skipping.
With ``SKENA_SCREENSHOT_DIR=DIR`` the tests also save their screenshots there (that is how ``docs/screenshots/``
is made: ``SKENA_SCREENSHOT_DIR=docs/screenshots python -m pytest tests/test_browser.py``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from skena_bench.eval.schema import load_results
from tests.conftest import free_port

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-sync",
                 "--disable-background-networking", "--disable-component-update"]  # fmt: skip
TIMEOUT_MS = 60_000
ROOT = Path(__file__).resolve().parents[1]


def chromium_path() -> str | None:
    for candidate in (os.environ.get("SKENA_CHROMIUM"), "chromium", "chromium-browser", "/usr/bin/chromium"):
        if candidate and (found := shutil.which(candidate)):
            return found
    return None


def _missing(why: str):
    if os.environ.get("SKENA_REQUIRE_BROWSER"):
        pytest.fail(f"{why}; SKENA_REQUIRE_BROWSER is set, so the browser tests must run")
    pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("playwright is not installed: pip install -e '.[test]'")
    pytest.importorskip("fastapi")
    path = chromium_path()
    if path is None:
        _missing("no Chromium: apt-get install chromium (or set SKENA_CHROMIUM to a Chromium binary)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


def screenshot(page, name: str) -> None:
    where = os.environ.get("SKENA_SCREENSHOT_DIR")
    if where:
        Path(where).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(where) / name), full_page=True)


def new_page(browser):
    page = browser.new_page(viewport={"width": 1340, "height": 820})
    page.set_default_timeout(TIMEOUT_MS)
    return page


def wait_for_step(page, step: int) -> None:
    page.wait_for_function(f"document.getElementById('status').textContent.includes('step {step} of')")


def test_play_an_episode_by_key_presses_across_a_closed_tab(tmp_path, browser):
    """W / A / D / Space reach the env; closing the tab mid-episode loses nothing; the results file validates."""
    from skena_bench.web.play import run_play

    seen: dict = {}
    pw_ready = threading.Event()

    # playwright's sync API lives on the thread that started it (the fixture's), so the page is driven from here,
    # the main thread, while run_play (which needs the main thread for its runner) waits in a helper thread. The
    # runner plays the episode in its own worker process, so this inversion changes nothing it does.
    out = tmp_path / "human.json"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    done: dict = {}
    finished = threading.Event()

    def serve() -> None:
        try:
            done["results"] = run_play("val_unseen_high", str(out), episodes=1, port=port, open_browser=False,
                                       resolution=48, stay=True, stay_until=finished,
                                       on_ready=lambda _: pw_ready.set())  # fmt: skip
        except BaseException as exc:  # noqa: BLE001 - reported to the test below
            done["error"] = repr(exc)
            pw_ready.set()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert pw_ready.wait(120), "the play server did not start"
    assert "error" not in done, done.get("error")
    page = new_page(browser)
    page.goto(url)
    wait_for_step(page, 0)
    assert page.locator("#sketch").evaluate("img => img.naturalWidth") > 0
    assert page.locator("#depth").evaluate("img => img.naturalWidth") > 0
    page.keyboard.press("a")  # turn left
    wait_for_step(page, 1)
    page.close()  # the person closes the tab mid-episode ...
    page = new_page(browser)  # ... and opens it again: the episode waits where it was
    page.goto(url)
    wait_for_step(page, 1)
    page.keyboard.press("w")  # forward
    wait_for_step(page, 2)
    screenshot(page, "play.png")
    seen["episode"] = page.locator("#status").text_content()
    page.keyboard.press(" ")  # STOP
    page.wait_for_selector("#summary h2")
    page.wait_for_function("document.querySelector('#summary img') && "
                           "document.querySelector('#summary img').naturalWidth > 0")  # fmt: skip
    summary = page.locator("#summary h2").text_content()
    screenshot(page, "play_summary.png")
    page.wait_for_function("document.getElementById('status').textContent.includes('all episodes played')")
    page.close()
    finished.set()
    thread.join(30)
    assert "error" not in done, done.get("error")
    results = load_results(out)
    [record] = results["episodes"]
    assert record["steps"] == 3 and record["called_stop"] and record["error"] is None
    assert results["agent"]["name"] == "human" and results["agent"]["privileged"] is False
    assert record["episode_id"] in seen["episode"] and f"{record['steps']} steps" in summary
    assert ("success" if record["success"] else "failure") in summary


def _stroke(page, points: list[tuple[float, float]]) -> None:
    page.locator("#ink").scroll_into_view_if_needed()
    box = page.locator("#ink").bounding_box()
    sx, sy = box["width"] / 512, box["height"] / 512
    page.mouse.move(box["x"] + points[0][0] * sx, box["y"] + points[0][1] * sy)
    page.mouse.down()
    for x, y in points[1:]:
        page.mouse.move(box["x"] + x * sx, box["y"] + y * sy, steps=8)
    page.mouse.up()


def _serve_draw(task, drive) -> None:
    from skena_bench.web.draw import run_draw

    run_draw(task, port=free_port(), open_browser=False, stay=False, on_ready=drive)


def test_draw_strokes_with_pen_and_eraser_and_the_env_plays_the_stored_sketch(tmp_path, browser):
    import gymnasium as gym

    import skena_bench  # noqa: F401 - registers the env
    from skena_bench.sketch.user import find_markers
    from skena_bench.web.draw import prepare

    store = tmp_path / "sketches"
    task = prepare("val_unseen_high", "3", store)
    seen: dict = {}

    def drive(url: str) -> None:
        page = new_page(browser)
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']")
        assert page.locator("#reference").evaluate("img => img.complete && img.naturalWidth") == 512
        page.click("#save")  # nothing drawn yet: refused, and said why
        page.wait_for_function("document.getElementById('status').textContent.startsWith('not saved')")
        seen["refused"] = page.locator("#status").text_content()
        _stroke(page, [(60, 60), (452, 60), (452, 452), (60, 452), (60, 60)])  # a square room
        _stroke(page, [(256, 60), (256, 452)])  # a wall through it
        page.click("#eraser")
        _stroke(page, [(256, 240), (256, 290)])  # a door erased into the wall
        page.click("#pen")
        page.click("#save")
        page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
        page.wait_for_function("document.getElementById('stored').naturalWidth > 0")
        seen["status"] = page.locator("#status").text_content()
        screenshot(page, "draw.png")
        seen["traversal"] = page.request.get(url + "reference.png/../../../etc/passwd").status
        seen["bad"] = page.request.post(url + "api/save", data={"strokes": [{"tool": "spray", "width": 4,
                                                                             "points": [[1, 1]]}]}).status  # fmt: skip
        page.close()

    _serve_draw(task, drive)
    assert "nothing is drawn" in seen["refused"]
    assert "3 strokes" in seen["status"] and seen["traversal"] == 404 and seen["bad"] == 422
    meta = json.loads(task.meta_path.read_text())
    assert meta["drawn_from"] == "layout" and meta["source"] == "skena-bench draw"
    strokes = json.loads((task.meta_path.parent / meta["strokes_file"]).read_text())["strokes"]
    assert [s["tool"] for s in strokes] == ["pen", "pen", "eraser"] and len(strokes[0]["points"]) >= 5
    image = cv2.cvtColor(cv2.imread(str(task.meta_path.parent / meta["sketch_file"])), cv2.COLOR_BGR2RGB)
    assert image.shape == (256, 256, 3)
    ink = (image < 100).all(axis=2)
    s = 256 / 512
    assert ink[int(60 * s), int(150 * s)] and ink[int(350 * s), int(452 * s)]  # the square's top and right sides
    assert ink[int(150 * s), int(256 * s)] and not ink[int(265 * s), int(256 * s)]  # the wall, and its erased door
    markers = find_markers(image)  # the system's markers, where it put them, untouched by the strokes
    assert np.allclose(markers.start * 512, task.start, atol=3) and np.allclose(markers.goal * 512, task.goal, atol=3)
    assert math.isclose(meta["sketch_heading"], task.heading, abs_tol=1e-9)
    env = gym.make("skena/SkeNa-v2", split="val_unseen_high", user_sketches=str(store), resolution=32)
    obs, _ = env.reset(options={"episode_index": 3})
    assert np.array_equal(obs["sketch"], image)  # the env plays the episode with the drawn sketch
    assert np.allclose(obs["sketch_start"], meta["sketch_start"])
    assert np.allclose(obs["sketch_goal"], meta["sketch_goal"])
    env.close()


def test_draw_from_views_shows_the_walk_and_never_the_layout(tmp_path, browser):
    from skena_bench.web.draw import prepare

    task = prepare("val_seen_low", "0", tmp_path / "sketches", from_views=True, resolution=64)
    assert task.reference is None and len(task.frames) > 3
    seen: dict = {}

    def drive(url: str) -> None:
        page = new_page(browser)
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']")
        page.wait_for_function("document.getElementById('depth').naturalWidth > 0")
        assert page.locator("#layout").is_hidden() and page.locator("#views").is_visible()
        seen["layout"] = page.request.get(url + "reference.png").status
        page.click("#next")
        page.click("#next")
        seen["frame"] = page.locator("#frame").text_content()
        _stroke(page, [(100, 400), (100, 100), (400, 100)])
        screenshot(page, "draw_views.png")
        page.click("#save")
        page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
        page.close()

    _serve_draw(task, drive)
    assert seen["layout"] == 404 and seen["frame"] == f"step 2 of {len(task.frames) - 1}"
    meta = json.loads(task.meta_path.read_text())
    assert meta["drawn_from"] == "views" and math.isclose(meta["sketch_heading"], math.pi / 2)
    with pytest.raises(Exception, match="already stored"):  # a stored drawing is not drawn over by accident
        prepare("val_seen_low", "0", tmp_path / "sketches", from_views=True)


def test_the_leaderboard_page_holds_the_csv_rows_and_sorts(tmp_path, browser):
    from skena_bench.cli import main

    assert main(["leaderboard", str(ROOT / "leaderboard" / "results"), "--out", str(tmp_path), "--html"]) == 0
    rows = list(csv.DictReader((tmp_path / "leaderboard.csv").open(newline="")))
    # the page's first table is the newest task and dataset's (task v2 on sor-procedural-v3); each has its own
    first = rows[0]["task_version"], rows[0]["dataset_version"]
    ranked = [r for r in rows if r["status"] == "ranked" and (r["task_version"], r["dataset_version"]) == first]
    assert first == ("2", "sor-procedural-v3") and len(ranked) == 3
    page = new_page(browser)
    page.goto((tmp_path / "leaderboard.html").as_uri())
    table = page.locator("table.sortable").first
    agents = table.locator("tbody td.agent").all_text_contents()
    assert len(agents) == len(ranked) and agents[0].startswith("oracle") and "†" in agents[0]
    assert [a.split(" ")[0] for a in agents] == [r["agent"] for r in ranked]
    assert table.locator("tbody tr.privileged").count() == sum(r["privileged"] == "True" for r in ranked)
    screenshot(page, "leaderboard.png")
    header = table.locator("th", has_text="val_unseen_high SR")
    header.click()  # ascending
    column = [h.strip() for h in table.locator("thead th").all_text_contents()].index("val_unseen_high SR")
    values = [float(v) for v in table.locator(f"tbody tr td:nth-child({column + 1})").all_text_contents()]
    assert values == sorted(values) and len(values) == len(ranked)
    header.click()  # descending
    values = [float(v) for v in table.locator(f"tbody tr td:nth-child({column + 1})").all_text_contents()]
    assert values == sorted(values, reverse=True)
    assert page.locator("svg[aria-label^='SR and SPL on']").count() == 4 * 3  # four splits, three tables
    page.close()
