"""skena-bench play: a person's key presses reach the env through the runner, and the session is a results file.

The browser is stood in for by HTTP calls to the page's server (httpx); the page itself in a real headless Chromium
is tested in tests/test_browser.py.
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
from tests.conftest import free_port  # noqa: E402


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
    from skena_bench.eval.leaderboard import write_leaderboard

    _, _, board = write_leaderboard([path], tmp_path / "lb")  # the leaderboard takes it: one episode, so partial
    assert list(board["agent"]) == ["human"] and list(board["status"]) == ["partial"]
    assert not bool(board["privileged"].iloc[0])


def test_the_human_agent_outside_play_says_how_to_play(monkeypatch):
    monkeypatch.delenv("SKENA_PLAY_ADDRESS", raising=False)
    with pytest.raises(PlayError, match="skena-bench play"):
        HumanAgent()


def test_the_human_agents_process_imports_no_web_framework():
    """The agent's worker imports ``skena_bench.web.play`` for ``HumanAgent``; the page's server is not its to run."""
    import subprocess
    import sys

    code = "import sys, skena_bench.web.play; print(sorted({'fastapi', 'pydantic', 'uvicorn'} & set(sys.modules)))"
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert found.strip() == "[]"


def play_cli(out, port: int, *extra: str):
    import signal
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "skena_bench.cli", "play", "--split", "val_unseen_high", "--episodes", "2",
           "--resolution", "32", "--port", str(port), "--no-browser", "--out", str(out), *extra]  # fmt: skip

    # Ctrl-C is how a person stops play, so the test sends SIGINT. A shell that started this run in the background
    # may have set SIGINT to be ignored, which children inherit (and Python then installs no handler): undo that.
    def default_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True,
                            preexec_fn=default_sigint)  # fmt: skip


def wait_until_up(client, url: str, process, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"play exited with {process.returncode}: {process.stderr.read()}")
        try:
            client.get(url + "api/state")
            return
        except httpx.TransportError:
            time.sleep(0.2)
    raise AssertionError("the play server did not come up")


def test_a_killed_play_server_loses_no_finished_episode_and_resume_plays_the_rest(tmp_path):
    """Episode 1 is played, the server is killed (SIGKILL) in episode 2, and --resume replays only episode 2."""
    import os
    import signal

    from skena_bench.eval.runner import read_sidecar, sidecar_path

    out, port = tmp_path / "human.json", free_port()
    url = f"http://127.0.0.1:{port}/"
    first = play_cli(out, port)
    try:
        with httpx.Client(timeout=30) as client:
            wait_until_up(client, url, first)
            ep1 = wait_for_observation(client, url)["observation"]["episode_id"]
            assert client.post(url + "api/action", json={"action": 1}).status_code == 200
            wait_for_observation(client, url)
            assert client.post(url + "api/action", json={"action": 0}).status_code == 200  # episode 1 ends
            ep2 = None
            while ep2 is None or ep2 == ep1:
                ep2 = wait_for_observation(client, url)["observation"]["episode_id"]
            # A client that sends half a request and hangs up mid-episode: the server carries on.
            with socket.create_connection(("127.0.0.1", port)) as raw:
                raw.sendall(b'POST /api/action HTTP/1.1\r\nHost: x\r\nContent-Length: 40\r\n\r\n{"act')
            assert client.get(url + "api/state").json()["observation"]["episode_id"] == ep2
            assert client.post(url + "api/action", json={"action": 2}).status_code == 200  # one step into episode 2
            wait_for_observation(client, url)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(30)
    _, kept = read_sidecar(sidecar_path(out))
    assert [r["episode_id"] for r in kept] == [ep1] and kept[0]["steps"] == 2 and not out.exists()

    second = play_cli(out, port, "--resume")
    try:
        with httpx.Client(timeout=30) as client:
            wait_until_up(client, url, second)
            state = wait_for_observation(client, url)
            assert state["observation"]["episode_id"] == ep2 and state["observation"]["step"] == 0
            assert client.post(url + "api/action", json={"action": 0}).status_code == 200
            deadline = time.monotonic() + 120
            while not out.exists() and time.monotonic() < deadline:
                time.sleep(0.2)
    finally:
        os.killpg(second.pid, signal.SIGINT)  # the page stays up after the last episode until Ctrl-C
        try:
            second.wait(60)
        finally:
            if second.poll() is None:
                os.killpg(second.pid, signal.SIGKILL)
    assert second.returncode == 0, second.stderr.read()
    results = load_results(out)
    assert [r["episode_id"] for r in results["episodes"]] == [ep1, ep2]
    assert results["episodes"][0] == kept[0]  # episode 1 exactly as it was recorded before the kill
    assert results["episodes"][1]["steps"] == 1 and results["episodes"][1]["called_stop"]
