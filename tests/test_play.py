"""skena-bench play: a person's key presses reach the env through the runner, and the session is a results file.

The browser is stood in for by HTTP calls to the page's server (httpx); the page itself in a real headless Chromium
is for the browser tests of the pages (issue 15).
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from skena_bench.eval.schema import load_results  # noqa: E402
from skena_bench.web.play import HumanAgent, PlayError, run_play  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_observation(client, url: str, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = client.get(url + "api/state").json()
        if state["observation"] and not state["observation"].get("answered"):
            return state
        time.sleep(0.1)
    raise AssertionError("no observation came")


def test_a_played_episode_is_a_results_file_and_the_layout_is_shown_only_after_it(tmp_path):
    port, seen = free_port(), {}

    def browser(url: str) -> None:
        with httpx.Client(timeout=30) as client:
            try:
                state = wait_for_observation(client, url)
                episode = state["observation"]["episode_id"]
                assert state["observation"]["sketch"] and state["observation"]["depth"]
                seen["page"] = client.get(url).text
                seen["bad"] = client.post(url + "api/action", json={"action": 7}).status_code
                seen["traversal"] = client.get(url + "records/..%2F..%2Fetc%2Fpasswd").status_code
                seen["early"] = client.get(url + f"records/{episode.replace(':', '_')}.png").status_code
                for action in (2, 1, 0):  # turn left, forward, STOP
                    assert client.post(url + "api/action", json={"action": action}).status_code == 200
                    if action:
                        wait_for_observation(client, url)
                seen["twice"] = client.post(url + "api/action", json={"action": 0}).status_code
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and not client.get(url + "api/state").json()["last"]:
                    time.sleep(0.2)
                seen["last"] = client.get(url + "api/state").json()["last"]
                seen["picture"] = client.get(url + seen["last"]["picture"].lstrip("/")).status_code
            except Exception as exc:  # report it to the test instead of dying silently in the thread
                seen["error"] = repr(exc)

    def on_ready(url: str) -> None:
        threading.Thread(target=browser, args=(url,), daemon=True).start()

    out = tmp_path / "human.json"
    results, path = run_play("val_unseen_high", str(out), episodes=1, port=port, open_browser=False,
                             resolution=32, stay=False, on_ready=on_ready)  # fmt: skip
    assert "error" not in seen, seen.get("error")
    assert "W / A / D" in seen["page"] or "Keys:" in seen["page"]
    assert seen["bad"] == 422 and seen["traversal"] == 404 and seen["early"] == 404 and seen["twice"] == 409
    [record] = results["episodes"]
    assert record["steps"] == 3 and record["called_stop"] and record["error"] is None
    assert results["agent"]["name"] == "human" and results["agent"]["privileged"] is False
    assert load_results(path)["agent"]["spec"] == "human"  # the file validates as any results file
    assert seen["last"]["steps"] == 3 and seen["picture"] == 200


def test_the_human_agent_outside_play_says_how_to_play(monkeypatch):
    monkeypatch.delenv("SKENA_PLAY_ADDRESS", raising=False)
    with pytest.raises(PlayError, match="skena-bench play"):
        HumanAgent()
