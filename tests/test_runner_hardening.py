"""The runner against agents and users that try to break it: exits, hangs, kills, races, bad input."""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from skena_bench.cli import main
from skena_bench.dataset.store import EMBEDDED_ROOT
from skena_bench.eval.runner import EvalConfig, RunError, lock_path, read_sidecar, run_eval, sidecar_path
from tests.conftest import evaluate, process_alive, write_agent

FAST = {"resolution": 32}
SPLIT = "val_unseen_high"


def episode_agent(tmp_path, misbehaviour: str, on_episode: int = 1, name="agent.py") -> str:
    """An agent that turns three times and stops, except that on one episode it runs ``misbehaviour``."""
    path = write_agent(
        tmp_path,
        f"""
        import os, sys, time

        class Agent:
            name = "misbehaving"
            def reset(self, start):
                self.index, self.n = int(start.episode_id.split("-")[-1]), 0
            def act(self, obs):
                self.n += 1
                if self.index == {on_episode} and self.n == 2:
                    {misbehaviour}
                return 0 if self.n > 3 else 2
        """,
        name,
    )
    return f"{path}:Agent"


def strip_wall_time(records):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in records]


# --- agents that end or stall their process -------------------------------------------------------


@pytest.mark.parametrize(
    ("misbehaviour", "kind"),
    [("sys.exit(0)", "SystemExit"), ("raise KeyboardInterrupt", "KeyboardInterrupt")],
)
def test_an_agent_raising_systemexit_or_keyboardinterrupt_is_an_error_like_any(tmp_path, misbehaviour, kind):
    results = evaluate(tmp_path, agent=episode_agent(tmp_path, misbehaviour), episodes=3)
    errors = [r["error"] for r in results["episodes"]]
    assert errors[0] is None and errors[2] is None and errors[1].startswith(kind)
    assert results["episodes"][1]["steps"] == 1 and results["aggregates"]["errors"] == 1


@pytest.mark.parametrize("workers", [1, 2])
def test_an_agent_that_kills_its_process_is_recorded_with_the_episode_and_the_run_goes_on(tmp_path, capsys, workers):
    agent = episode_agent(tmp_path, "os._exit(1)")
    out = tmp_path / "died.json"
    args = ["eval", "--agent", agent, "--split", SPLIT, "--episodes", "4", "--workers", str(workers),
            "--resolution", "32", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 3  # finished, with an error recorded
    records = json.loads(out.read_text())["episodes"]
    died = records[1]
    assert died["error"].startswith("AgentDied: the agent's process exited with code 1 while in act(), at step 2")
    assert died["episode_id"] == "val_unseen-00001" and died["steps"] == 1 and died["success"] == 0.0
    assert [r["error"] is None for r in records] == [True, False, True, True]
    assert "1 episode(s) ended in an agent error" in capsys.readouterr().err


def test_step_timeout_records_a_timeout_and_the_run_goes_on(tmp_path):
    agent = episode_agent(tmp_path, "time.sleep(60)")
    t0 = time.monotonic()
    results = evaluate(tmp_path, agent=agent, episodes=3, step_timeout=1.0)
    assert time.monotonic() - t0 < 40
    bad = results["episodes"][1]
    assert bad["error"].startswith("Timeout: the agent's act() call at step 2 ran past --step-timeout 1 s")
    assert [r["error"] is None for r in results["episodes"]] == [True, False, True]


def test_episode_timeout_catches_an_agent_slow_at_every_step(tmp_path):
    slow = write_agent(
        tmp_path,
        """
        import time

        class Slow:
            def reset(self, start):
                pass
            def act(self, obs):
                time.sleep(0.2)
                return 2
        """,
    )
    results = evaluate(tmp_path, agent=f"{slow}:Slow", episodes=1, episode_timeout=1.5)
    record = results["episodes"][0]
    assert record["error"].startswith("Timeout: the episode ran past --episode-timeout 1.5 s")
    assert 3 <= record["steps"] < 500


# --- the output: one run at a time, parents that die, resumes that must match ----------------------


def cli_run(out: Path, agent: str, episodes: int, workers: int = 1) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "skena_bench.cli", "eval", "--agent", agent, "--split", SPLIT,
           "--episodes", str(episodes), "--workers", str(workers), "--resolution", "32", "--quiet",
           "--out", str(out)]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def wait_for_records(side: Path, count: int, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if side.exists() and len(read_sidecar(side)[1]) >= count:
            return
        time.sleep(0.05)
    raise AssertionError(f"{side} never reached {count} records")


def slow_agent(tmp_path) -> str:
    path = write_agent(
        tmp_path,
        """
        import time

        class Slowish:
            def reset(self, start):
                self.n = 0
            def act(self, obs):
                self.n += 1
                time.sleep(0.05)
                return 0 if self.n > 6 else 2
        """,
        "slowish.py",
    )
    return f"{path}:Slowish"


def test_a_second_run_on_the_same_output_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "shared.json"
    first = cli_run(out, slow_agent(tmp_path), episodes=30)
    try:
        wait_for_records(sidecar_path(out), 1)
        with pytest.raises(RunError, match=rf"another run \(pid {first.pid}\) is writing"):
            run_eval(EvalConfig(agent="random", split=SPLIT, out=str(out), episodes=2, overwrite=True, **FAST),
                     progress=False)  # fmt: skip
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    assert not out.exists()  # the first run's output was never replaced
    # the killed run's lock is free again, and its finished episodes resume
    results = evaluate(tmp_path, "shared.json", agent=slow_agent(tmp_path), episodes=30, resume=True)
    assert results["run"]["resumed"] and results["aggregates"]["episodes"] == 30
    assert not lock_path(out).exists()


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the worker processes")
def test_killing_the_runner_stops_its_workers_and_keeps_what_they_finished(tmp_path):
    out = tmp_path / "orphans.json"
    agent = slow_agent(tmp_path)
    proc = cli_run(out, agent, episodes=40, workers=2)
    wait_for_records(sidecar_path(out), 3)
    workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2
    os.kill(proc.pid, signal.SIGKILL)  # the runner only, not its process group
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(process_alive(w) for w in workers):
        time.sleep(0.05)
    assert not any(process_alive(w) for w in workers)
    _, finished = read_sidecar(sidecar_path(out))
    assert len(finished) >= 3
    resumed = evaluate(tmp_path, "orphans.json", agent=agent, episodes=40, resume=True)
    straight = evaluate(tmp_path, "straight.json", agent=agent, episodes=40)
    assert strip_wall_time(resumed["episodes"]) == strip_wall_time(straight["episodes"])


def partial_run(tmp_path, agent: str, name: str = "partial.json", episodes: int = 4) -> Path:
    """A run stopped by --fail-fast at episode 2, leaving 3 finished episodes in its sidecar."""
    out = tmp_path / name
    with pytest.raises(RunError, match="fail-fast"):
        evaluate(tmp_path, name, agent=agent, episodes=episodes, fail_fast=True)
    return out


def test_resume_refuses_a_changed_agent(tmp_path):
    agent = episode_agent(tmp_path, "raise RuntimeError('boom')", on_episode=2)
    out = partial_run(tmp_path, agent)
    path = Path(agent.rpartition(":")[0])
    path.write_text(path.read_text().replace("boom", "fixed, and different code"))
    with pytest.raises(RunError, match="(?s)belongs to a different run.*source_sha256"):
        evaluate(tmp_path, out.name, agent=agent, episodes=4, resume=True)


def test_resume_repairs_a_line_cut_by_a_kill(tmp_path):
    agent = episode_agent(tmp_path, "raise RuntimeError('boom')", on_episode=2)
    out = partial_run(tmp_path, agent)
    side = sidecar_path(out)
    with open(side, "a") as f:
        f.write('{"episode_id": "val_unseen-00003", "ind')  # a record cut short by SIGKILL
    results = evaluate(tmp_path, out.name, agent=agent, episodes=4, resume=True)
    assert [r["index"] for r in results["episodes"]] == [0, 1, 2, 3]


def test_results_files_get_the_umask_permissions_like_the_sidecar(tmp_path):
    old = os.umask(0o022)
    try:
        evaluate(tmp_path, "perm.json", agent="random", episodes=1)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "perm.json").stat().st_mode) == 0o644


# --- data the run is given ---------------------------------------------------------------------------


def test_empty_and_warm_scene_cache_give_byte_identical_records(tmp_path, monkeypatch):
    runs = []
    for name in ("cold", "warm"):
        monkeypatch.setenv("SKENA_BENCH_CACHE", str(tmp_path / "cache"))  # empty first, then filled by the first run
        runs.append(evaluate(tmp_path, f"{name}.json", agent="random", split="val_seen_low", episodes=8))
    assert any((tmp_path / "cache" / "scenes").iterdir())
    assert strip_wall_time(runs[0]["episodes"]) == strip_wall_time(runs[1]["episodes"])


def test_modified_data_is_refused_or_marked_not_comparable(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(EMBEDDED_ROOT, data)
    episodes_file = data / "episodes" / "val_unseen.json"
    episodes = json.loads(episodes_file.read_text())
    episodes[0]["goal_position"] = [episodes[0]["start_position"][0] + 0.3, episodes[0]["start_position"][1]]
    episodes_file.write_text(json.dumps(episodes, indent=1, sort_keys=True) + "\n")
    with pytest.raises(RunError, match="(?s)does not match its manifest.*val_unseen.json.*--allow-modified-data"):
        evaluate(tmp_path, "m.json", agent="random", episodes=2, data=str(data))
    assert not sidecar_path(tmp_path / "m.json").exists()
    marked = evaluate(tmp_path, "m.json", agent="random", episodes=2, data=str(data), allow_modified_data=True)
    pristine = evaluate(tmp_path, "p.json", agent="random", episodes=2)
    assert marked["dataset"]["comparable"] is False
    assert marked["dataset"]["modified_files"] == ["episodes/val_unseen.json"]
    assert marked["dataset"]["split_hash"] != pristine["dataset"]["split_hash"]
    assert pristine["dataset"]["comparable"] is True and "modified_files" not in pristine["dataset"]


# --- bad input is refused up front, with one clear line --------------------------------------------


def test_bad_settings_are_refused_before_any_episode(tmp_path):
    with pytest.raises(RunError, match="--seed -1: give a whole number of at least 0"):
        evaluate(tmp_path, agent="random", seed=-1)
    with pytest.raises(RunError, match="--resolution 64.5"):
        evaluate(tmp_path, agent="random", resolution=64.5)
    with pytest.raises(RunError, match="--step-timeout -1"):
        evaluate(tmp_path, agent="random", step_timeout=-1)
    (tmp_path / "adir").mkdir()
    with pytest.raises(RunError, match="is a directory; give a file name"):
        run_eval(EvalConfig(agent="random", split=SPLIT, out=str(tmp_path / "adir")), progress=False)
    (tmp_path / "afile").write_text("")
    with pytest.raises(RunError, match="cannot create"):
        run_eval(EvalConfig(agent="random", split=SPLIT, out=str(tmp_path / "afile" / "r.json")), progress=False)
    assert not list(tmp_path.glob("**/*.partial.jsonl"))


@pytest.mark.parametrize(
    ("agent_source", "message"),
    [
        ("class Broken(:\n    pass\n", "agent.py:1: syntax error in the agent file"),
        ("import no_such_module_anywhere\n", "agent.py failed to import: ModuleNotFoundError"),
    ],
)
def test_broken_agent_files_give_one_line_errors(tmp_path, capsys, agent_source, message):
    path = write_agent(tmp_path, agent_source)
    assert main(["eval", "--agent", f"{path}:Broken", "--split", SPLIT, "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_an_unimportable_module_agent_is_one_line(tmp_path, capsys):
    assert main(["eval", "--agent", "no_such_pkg.agents:Nav", "--split", SPLIT, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "cannot import 'no_such_pkg.agents'" in err and "Traceback" not in err


def test_the_gif_shows_what_the_agent_saw_even_if_it_scribbles_on_its_observations(tmp_path):
    from PIL import Image, ImageSequence

    path = write_agent(
        tmp_path,
        """
        class Scribbler:
            def reset(self, start):
                self.n = 0
            def act(self, obs):
                obs["depth"][...] = 0.5  # an agent may change the arrays it is given
                self.n += 1
                return 0 if self.n > 4 else 2
        """,
    )
    evaluate(tmp_path, agent=f"{path}:Scribbler", episodes=1, record=str(tmp_path / "rec"), record_gif=True)
    gif = Image.open(next((tmp_path / "rec").glob("*.gif")))
    frames = [np.asarray(f.convert("RGB"), dtype=float) for f in ImageSequence.Iterator(gif)]
    assert len(frames) >= 5 and all(frame.std() > 1.0 for frame in frames)


def test_the_runner_renders_at_the_sizes_the_agent_was_made_for(tmp_path):
    path = write_agent(
        tmp_path,
        """
        class Small:
            resolution = 48
            sketch_size = 64
            def reset(self, start):
                self.n = 0
            def act(self, obs):
                assert obs["depth"].shape == (48, 48, 1) and obs["sketch"].shape == (64, 64, 3), "resized for me"
                self.n += 1
                return 0 if self.n > 2 else 2
        """,
    )
    config = EvalConfig(agent=f"{path}:Small", split=SPLIT, episodes=2, out=str(tmp_path / "s.json"))
    results, _ = run_eval(config, progress=False)
    assert results["aggregates"]["errors"] == 0
    assert results["run"]["resolution"] == 48 and results["run"]["sketch_size"] == 64
    assert results["task"]["config"]["camera"]["width"] == 48 and results["task"]["config"]["sketch_size"] == 64
    with pytest.raises(RunError, match="made for resolution 48, and --resolution 128 was given"):
        run_eval(EvalConfig(agent=f"{path}:Small", split=SPLIT, episodes=1, resolution=128,
                            out=str(tmp_path / "t.json")), progress=False)  # fmt: skip
