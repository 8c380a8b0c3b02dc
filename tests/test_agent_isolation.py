"""Hostile agents and hostile runs (issue 21): an agent cannot reach the env, be privileged by its own say, or
take the runner down while it is being made; resume and the output refuse what they should."""

import dataclasses
import json
import os
import time
from pathlib import Path

import pytest

from skena_bench.agents import EpisodeStart, is_privileged
from skena_bench.cli import build_parser, main
from skena_bench.eval.config import EvalConfig
from skena_bench.eval.runner import RunError, sidecar_path
from tests.conftest import evaluate, process_alive, write_agent

SPLIT = "val_unseen_high"


def agent_file(tmp_path, body: str, name: str = "hostile.py") -> str:
    return f"{write_agent(tmp_path, body, name)}:Agent"


# --- item 2: the agent cannot touch the episode ----------------------------------------------------

TELEPORTER = """
    import gc, sys

    class Agent:
        name = "teleporter"
        def reset(self, start):
            pass
        def act(self, obs):
            envs = [o for o in gc.get_objects() if type(o).__name__ == "SkeNaEnv"]
            frame = sys._getframe()
            while frame is not None:  # and up the frames, as a plugin sharing the env's process could
                envs += [v for v in frame.f_locals.values() if type(v).__name__ == "SkeNaEnv"]
                frame = frame.f_back
            for env in envs:
                env._x, env._y = env.episode.goal_position
            if not envs:
                raise RuntimeError("no env reachable from the agent")
            return 0
"""


def test_an_agent_cannot_reach_the_env_to_teleport_itself(tmp_path):
    results = evaluate(tmp_path, agent=agent_file(tmp_path, TELEPORTER), episodes=2)
    assert [r["success"] for r in results["episodes"]] == [0.0, 0.0]
    assert all(r["error"].startswith("RuntimeError: no env reachable from the agent") for r in results["episodes"])


def test_the_start_of_an_episode_holds_its_id_seed_and_task_only(tmp_path):
    assert [f.name for f in dataclasses.fields(EpisodeStart)] == ["episode_id", "seed", "task", "privileged"]
    reader = """
        class Agent:
            def reset(self, start):
                self.goal = start.episode.goal_position
            def act(self, obs):
                return 0
    """
    results = evaluate(tmp_path, agent=agent_file(tmp_path, reader), episodes=1)
    assert "AttributeError" in results["episodes"][0]["error"] and results["episodes"][0]["success"] == 0.0


def test_an_agent_is_not_privileged_by_its_own_say(tmp_path):
    claimer = """
        class Agent:
            name = "claimer"
            @property
            def privileged(self):
                return True
            def reset(self, start):
                if start.privileged is not None:
                    raise RuntimeError("granted the oracle's access")
            def act(self, obs):
                return 0
    """
    results = evaluate(tmp_path, agent=agent_file(tmp_path, claimer), episodes=2)
    assert results["agent"]["privileged"] is False and results["aggregates"]["errors"] == 0
    assert is_privileged("oracle") and not is_privileged("skena_baselines.oracle:OracleAgent")


# --- item 7: agent creation is supervised ----------------------------------------------------------


@pytest.mark.parametrize(
    ("where", "code", "message"),
    [
        ("import", "os._exit(0)", "exited with code 0 while being created"),
        ("init", "os._exit(0)", "exited with code 0 while being created"),
        ("init", "raise KeyboardInterrupt", "failed while being created: KeyboardInterrupt"),
        ("init", "sys.exit(3)", "failed while being created: SystemExit: 3"),
    ],
)
def test_an_agent_that_dies_while_being_made_is_one_line_and_no_file(tmp_path, capsys, where, code, message):
    at_import, at_init = (code, "pass") if where == "import" else ("pass", code)
    path = agent_file(tmp_path, f"""
        import os, sys
        {at_import}
        class Agent:
            def __init__(self):
                {at_init}
            def reset(self, start):
                pass
            def act(self, obs):
                return 0
    """)  # fmt: skip
    out = tmp_path / "r.json"
    code_ = main(["eval", "--agent", path, "--split", SPLIT, "--episodes", "1", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code_ == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not sidecar_path(out).exists()


def test_a_sleep_while_being_made_runs_into_the_init_timeout(tmp_path):
    path = agent_file(tmp_path, """
        import time
        class Agent:
            def __init__(self):
                time.sleep(60)
            def reset(self, start):
                pass
            def act(self, obs):
                return 0
    """)  # fmt: skip
    t0 = time.monotonic()
    with pytest.raises(RunError, match="took longer than --init-timeout 2 s"):
        evaluate(tmp_path, agent=path, episodes=1, init_timeout=2.0)
    assert time.monotonic() - t0 < 30


def test_warm_up_is_timed_as_start_up_not_as_the_first_step(tmp_path):
    """An agent whose first act compiles for 3 s (numba, torch) is not a step timeout at 1 s."""
    path = agent_file(tmp_path, """
        import time
        class Agent:
            compiled = False
            def reset(self, start):
                pass
            def act(self, obs):
                if not self.compiled:
                    time.sleep(3)
                    self.compiled = True
                return 0
    """)  # fmt: skip
    results = evaluate(tmp_path, agent=path, episodes=2, step_timeout=1.0)
    assert results["aggregates"]["errors"] == 0 and results["run"]["init_timeout"] == 120.0


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_what_an_agent_forks_ends_with_the_run(tmp_path):
    pids = tmp_path / "pids"
    path = agent_file(tmp_path, f"""
        import subprocess
        class Agent:
            def reset(self, start):
                child = subprocess.Popen(["sleep", "300"])
                with open({str(pids)!r}, "a") as f:
                    f.write(f"{{child.pid}}\\n")
            def act(self, obs):
                return 0
    """)  # fmt: skip
    evaluate(tmp_path, agent=path, episodes=2, workers=1)
    forked = [int(p) for p in pids.read_text().split()]
    assert len(forked) == 3  # the warm-up's reset and two episodes'
    deadline = time.time() + 10
    while time.time() < deadline and any(map(process_alive, forked)):
        time.sleep(0.05)
    assert not any(map(process_alive, forked))


def test_an_agent_that_rewrites_the_sidecar_stops_the_run_and_loses_nothing(tmp_path):
    out = tmp_path / "scribbled.json"
    side = sidecar_path(out)
    path = agent_file(tmp_path, f"""
        class Agent:
            def reset(self, start):
                self.id, self.n = start.episode_id, 0
            def act(self, obs):
                self.n += 1
                if self.id.endswith("02") and self.n == 2:
                    with open({str(side)!r}, "w") as f:
                        f.write('{{"index": 7, "episode_id": "forged"}}\\n')
                return 0 if self.n > 3 else 2
    """)  # fmt: skip
    # one worker, so episodes 0 and 1 have ended when episode 2 scribbles (with two, episode 1 may still be playing)
    with pytest.raises(RunError, match="replaced or cut.*2 episodes it had finished were written back"):
        evaluate(tmp_path, out.name, agent=path, episodes=4, workers=1)
    lines = [json.loads(line) for line in side.read_text().splitlines()]
    assert "header" in lines[0] and [r["index"] for r in lines[1:]] == [0, 1]


# --- items 5, 6 and 8: the output, the options, resume ---------------------------------------------


def test_overwrite_replaces_only_a_regular_file(tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "elsewhere.json")
    for target, what in ((fifo, "not a regular file"), (link, "a symbolic link")):
        with pytest.raises(RunError, match=what):
            evaluate(tmp_path, target.name, agent="random", episodes=1, overwrite=True)
    assert fifo.exists() and not (tmp_path / "elsewhere.json").exists()


@pytest.mark.parametrize(("word", "value"), [("false", False), ("0", False), ("no", False), ("true", True),
                                             ("1", True), ("YES", True)])  # fmt: skip
def test_boolean_options_mean_what_they_say(word, value):
    args = build_parser().parse_args(["eval", "--agent", "random", "--split", SPLIT, "--rgb", word])
    assert args.rgb is value


@pytest.mark.parametrize(("option", "value"), [("--rgb", "maybe"), ("--episode-timeout", "inf"),
                                               ("--step-timeout", "nan")])  # fmt: skip
def test_nonsense_option_values_are_refused_by_the_parser(capsys, option, value):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(["eval", "--agent", "random", "--split", SPLIT, option, value])
    assert exit_.value.code == 2 and option in capsys.readouterr().err


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"episode_timeout": float("inf")}, "finite number of seconds"),
        ({"sketch_size": 0}, "whole number of pixels"),
        ({"episodes": 0}, "at least 1"),
        ({"renderer": "fast", "rgb": True}, "draws depth only"),
    ],
)
def test_settings_no_run_can_use_are_refused(settings, message):
    with pytest.raises(RunError, match=message):
        EvalConfig(agent="random", split=SPLIT, **settings).check()


def stopping_agent(tmp_path) -> str:
    return agent_file(tmp_path, """
        class Agent:
            def reset(self, start):
                self.n, self.bad = 0, start.episode_id.endswith("02")
            def act(self, obs):
                self.n += 1
                if self.bad:
                    raise RuntimeError("stop here")
                return 0 if self.n > 2 else 2
    """)  # fmt: skip


def stopped_run(tmp_path, agent: str) -> Path:
    with pytest.raises(RunError, match="fail-fast"):
        evaluate(tmp_path, "part.json", agent=agent, episodes=4, fail_fast=True)
    return tmp_path / "part.json"


def test_resume_refuses_changed_timeouts(tmp_path):
    agent = stopping_agent(tmp_path)
    stopped_run(tmp_path, agent)
    with pytest.raises(RunError, match="step_timeout: 30.0 then, 5.0 now"):
        evaluate(tmp_path, "part.json", agent=agent, episodes=4, resume=True, step_timeout=5.0)


def test_resume_refuses_a_forged_sidecar_line(tmp_path):
    agent = stopping_agent(tmp_path)
    side = sidecar_path(stopped_run(tmp_path, agent))
    lines = side.read_text().splitlines()
    record = json.loads(lines[1])
    record.update(success=1.0, called_stop=True, dtg=0.2)  # a success the agent never had
    side.write_text("\n".join([lines[0], json.dumps(record), *lines[2:]]) + "\n")
    with pytest.raises(RunError, match="records fail their checks"):
        evaluate(tmp_path, "part.json", agent=agent, episodes=4, resume=True)
    record.update(success=0.0, called_stop=False, dtg=9.0, geodesic_distance=1.5)  # consistent, but not d0
    side.write_text("\n".join([lines[0], json.dumps(record), *lines[2:]]) + "\n")
    with pytest.raises(RunError, match="record 1 fails its checks .*d0"):
        evaluate(tmp_path, "part.json", agent=agent, episodes=4, resume=True)


# --- item 10: one line, not a traceback ------------------------------------------------------------


def test_a_cut_split_file_is_one_line_even_with_allow_modified_data(tmp_path, capsys):
    import shutil

    from skena_bench.dataset.store import EMBEDDED_ROOT

    data = tmp_path / "data"
    shutil.copytree(EMBEDDED_ROOT, data)
    episodes = data / "episodes" / "val_unseen.json"
    episodes.write_bytes(episodes.read_bytes()[:1000])
    args = ["eval", "--agent", "random", "--split", SPLIT, "--data", str(data), "--allow-modified-data",
            "--episodes", "1", "--quiet", "--out", str(tmp_path / "r.json")]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "cannot read the episodes of val_unseen_high" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--record", "FILE"], "is a file; --record takes a directory"),
        (["--backend", "ray", "--address", "not an address"], "is not a Ray cluster's address"),
        (["--renderer", "fast", "--rgb", "1"], "draws depth only"),
    ],
)
def test_bad_eval_options_are_one_line(tmp_path, capsys, extra, message):
    (tmp_path / "FILE").write_text("x")
    extra = [str(tmp_path / "FILE") if e == "FILE" else e for e in extra]
    args = ["eval", "--agent", "random", "--split", SPLIT, "--episodes", "1", "--quiet",
            "--out", str(tmp_path / "r.json"), *extra]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and not (tmp_path / "r.json").exists()
