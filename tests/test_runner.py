"""The runner and agent plugins, as a user meets them."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomllib

import skena_bench
from skena_bench.agents import AgentNotFound, load_agent_class, make_agent, registered_agents
from skena_bench.cli import main
from skena_bench.eval.runner import EvalConfig, RunError, run_eval, sidecar_path
from tests.conftest import evaluate, write_agent

REPO = Path(__file__).resolve().parent.parent
FAST = {"resolution": 32}


# --- registry ------------------------------------------------------------------------------


def test_baselines_are_registered_entry_points():
    agents = registered_agents()
    assert agents["random"] == "skena_baselines.random_agent:RandomAgent"
    assert agents["oracle"] == "skena_baselines.oracle:OracleAgent"
    _, info = make_agent("oracle")
    assert info.privileged and info.name == "oracle"
    # what the runner measures itself, which a results file cannot fake by a name: the code's origin and bytes
    assert info.distribution == "skena-bench" and info.distribution_version == skena_bench.__version__
    assert info.source_sha256 == hashlib.sha256((REPO / "baselines" / "oracle.py").read_bytes()).hexdigest()


def test_every_package_folder_is_installed():
    """pyproject.toml lists the packages by hand (the baselines/ folder installs as skena_baselines)."""
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {p.parent.relative_to(REPO).as_posix() for p in (REPO / "skena_bench").rglob("*.py")}
    baselines = {p.parent.relative_to(REPO / "baselines").as_posix() for p in (REPO / "baselines").rglob("*.py")}
    installed = {"skena_baselines" if b == "." else "skena_baselines." + b.replace("/", ".") for b in baselines}
    assert set(setuptools["packages"]) == {f.replace("/", ".") for f in folders} | installed
    assert setuptools["package-dir"] == {"skena_baselines": "baselines"}


def test_lookup_is_lazy():
    code = "import sys; from skena_bench.agents import registered_agents; registered_agents(); " \
           "print('skena_baselines.oracle' in sys.modules)"  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_unknown_agent_suggests_names():
    with pytest.raises(AgentNotFound, match="Did you mean 'oracle'.*Registered agents: flodiff, human, oracle, random"):
        load_agent_class("oracel")
    with pytest.raises(AgentNotFound, match="no such agent file"):
        load_agent_class("nowhere/agent.py:Agent")
    with pytest.raises(AgentNotFound, match="has no 'Nope'"):
        load_agent_class("skena_baselines.oracle:Nope")


def fake_install(site: Path, dist: str, entry_points: dict[str, str]) -> None:
    """What pip leaves in site-packages for a package with these entry points."""
    info = site / f"{dist.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1.0\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[skena_bench.agents]\n{lines}\n")


def test_duplicate_names_are_an_error(tmp_path, monkeypatch):
    fake_install(tmp_path, "other-agents", {"random": "other_agents:Random"})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ValueError, match="'random' is registered more than once"):
        registered_agents()


def test_plugin_package_is_found_by_name_and_evaluated(tmp_path, monkeypatch):
    """The README's example plugin, installed the way pip would, evaluated by its name."""
    example = REPO / "examples" / "skena-agent-example"
    eps = tomllib.loads((example / "pyproject.toml").read_text())["project"]["entry-points"]["skena_bench.agents"]
    fake_install(tmp_path, "skena-agent-example", eps)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(example / "src"))
    assert registered_agents()["wall-follower"] == "skena_agent_example:WallFollower"
    results = evaluate(tmp_path, agent="wall-follower", episodes=2)
    assert results["agent"]["name"] == "wall-follower" and results["agent"]["version"] == "0.1.0"
    assert results["agent"]["distribution"] == "skena-agent-example"
    assert results["aggregates"]["episodes"] == 2 and results["aggregates"]["errors"] == 0


def test_agent_from_a_file(tmp_path):
    path = write_agent(
        tmp_path,
        """
        class Spinner:
            name = "spinner"
            def reset(self, start):
                self.n = 0
            def act(self, obs):
                self.n += 1
                return 0 if self.n > 3 else 2
    """,
    )
    results = evaluate(tmp_path, agent=f"{path}:Spinner", episodes=2)
    assert [r["steps"] for r in results["episodes"]] == [4, 4]
    assert results["aggregates"]["success"]["mean"] == 0.0


# --- runner ----------------------------------------------------------------------------------


def test_oracle_and_random_baselines(tmp_path):
    oracle = evaluate(tmp_path, "o.json", agent="oracle", episodes=10)
    rnd = evaluate(tmp_path, "r.json", agent="random", episodes=10)
    assert oracle["aggregates"]["success"]["mean"] >= 98.0
    assert rnd["aggregates"]["success"]["mean"] == 0.0
    assert [r["index"] for r in oracle["episodes"]] == list(range(10))


def test_same_aggregates_for_one_and_two_workers_and_reruns(tmp_path):
    one = evaluate(tmp_path, "one.json", agent="random", episodes=6)
    two = evaluate(tmp_path, "two.json", agent="random", episodes=6, workers=2)
    again = evaluate(tmp_path, "again.json", agent="random", episodes=6)
    assert one["aggregates"] == two["aggregates"] == again["aggregates"]
    strip = [{k: v for k, v in r.items() if k != "wall_time"} for r in one["episodes"]]
    assert strip == [{k: v for k, v in r.items() if k != "wall_time"} for r in two["episodes"]]


def test_killed_run_resumes_without_losing_episodes(tmp_path):
    out = tmp_path / "killed.json"
    cmd = [sys.executable, "-m", "skena_bench.cli", "eval", "--agent", "oracle", "--split", "val_seen_low",
           "--episodes", "8", "--resolution", "32", "--quiet", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    side = sidecar_path(out)
    deadline = time.time() + 120
    while time.time() < deadline and (not side.exists() or len(side.read_text().splitlines()) < 4):
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = len(side.read_text().splitlines()) - 1
    assert 3 <= finished < 8 and not out.exists()
    with pytest.raises(RunError, match="--resume"):
        run_eval(EvalConfig(agent="oracle", split="val_seen_low", episodes=8, out=str(out), **FAST), progress=False)
    resumed, _ = run_eval(EvalConfig(agent="oracle", split="val_seen_low", episodes=8, out=str(out), resume=True,
                                     **FAST), progress=False)  # fmt: skip
    straight = evaluate(tmp_path, "straight.json", agent="oracle", split="val_seen_low", episodes=8)
    assert resumed["aggregates"] == straight["aggregates"] and resumed["run"]["resumed"]
    assert not side.exists()


def test_agent_errors_are_recorded_and_the_run_goes_on(tmp_path, capsys):
    path = write_agent(
        tmp_path,
        """
        class Flaky:
            name = "flaky"
            def reset(self, start):
                self.index, self.n = int(start.episode_id.split("-")[-1]), 0
            def act(self, obs):
                self.n += 1
                if self.index == 1 and self.n == 3:
                    raise RuntimeError("lost my marbles")
                return 0 if self.n > 4 else 1
    """,
    )
    results = evaluate(tmp_path, agent=f"{path}:Flaky", episodes=3)
    bad = results["episodes"][1]
    assert "RuntimeError: lost my marbles" in bad["error"] and bad["success"] == 0.0 and bad["steps"] == 2
    assert results["aggregates"]["errors"] == 1 and results["episodes"][2]["error"] is None
    args = ["eval", "--agent", f"{path}:Flaky", "--split", "val_unseen_high", "--episodes", "3", "--resolution", "32",
            "--quiet", "--out", str(tmp_path / "cli.json")]  # fmt: skip
    assert main(args) == 3
    with pytest.raises(RunError, match="(?s)fail-fast.*--resume"):
        evaluate(tmp_path, "ff.json", agent=f"{path}:Flaky", episodes=3, fail_fast=True, workers=1)
    assert len(sidecar_path(tmp_path / "ff.json").read_text().splitlines()) == 3  # header + 2 finished kept


def test_invalid_action_names_the_agent_and_value(tmp_path):
    path = write_agent(
        tmp_path,
        """
        class Bad:
            name = "bad"
            def reset(self, start):
                pass
            def act(self, obs):
                return 7
    """,
    )
    results = evaluate(tmp_path, agent=f"{path}:Bad", episodes=1)
    assert "agent 'bad' returned invalid action 7 at step 1" in results["episodes"][0]["error"]


def test_existing_results_are_never_overwritten_silently(tmp_path):
    evaluate(tmp_path, "x.json", agent="random", episodes=1)
    with pytest.raises(RunError, match="--overwrite"):
        evaluate(tmp_path, "x.json", agent="random", episodes=1)
    with pytest.raises(RunError, match="outside 1..400"):
        evaluate(tmp_path, "y.json", agent="random", episodes=401)


def test_record_writes_pictures(tmp_path):
    evaluate(tmp_path, agent="oracle", episodes=1, record=str(tmp_path / "rec"), record_gif=True)
    assert {p.suffix for p in (tmp_path / "rec").iterdir()} == {".png", ".gif"}


def test_quotas_keep_scenes_together_and_balance():
    from skena_bench.eval.runner import quotas_by_scene

    scene_of = {i: f"s{i % 5}" for i in range(20)}
    quotas = quotas_by_scene(list(range(20)), scene_of, 2)
    assert sorted(i for q in quotas for i in q) == list(range(20))
    assert all(len({scene_of[i] for i in q} & {scene_of[i] for i in other}) == 0 for q, other in [quotas])
    assert abs(len(quotas[0]) - len(quotas[1])) <= 4
