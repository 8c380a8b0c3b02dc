"""The Ray backend against the local one: the same records, the same errors, nothing lost to a dead worker;
a dataset built on Ray; and an install without Ray, which never imports it and says what to install."""

import json
import logging
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from skena_bench.cli import main
from skena_bench.dataset.build import build_dataset
from skena_bench.dataset.generate import DatasetConfig
from skena_bench.dataset.manifest import MANIFEST
from skena_bench.dataset.store import Dataset
from skena_bench.errors import ClusterUnreachable, MissingExtra
from skena_bench.eval.backends.ray import node_folder
from skena_bench.eval.runner import RunError, read_sidecar, sidecar_path
from tests.conftest import evaluate, write_agent

FAST = {"renderer": "fast", "split": "val_seen_low"}
TIMES = {"start_time", "end_time", "wall_time"}
"""Wall-clock fields, the only ones (with run.backend) a Ray run's results file may differ in."""


@pytest.fixture(scope="module")
def ray():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)  # never a cluster
    yield ray
    ray.shutdown()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def without_times(item):
    if isinstance(item, dict):
        return {k: without_times(v) for k, v in item.items() if k not in TIMES}
    if isinstance(item, list):
        return [without_times(v) for v in item]
    return item


def both_backends(tmp_path, **kwargs) -> tuple[dict, dict]:
    """(local results, ray results) of the same run."""
    local = evaluate(tmp_path, "local.json", backend="local", **kwargs)
    remote = evaluate(tmp_path, "ray.json", backend="ray", **kwargs)
    return local, remote


def assert_same_but_backend(local: dict, remote: dict) -> None:
    assert remote["run"]["backend"] == "ray" and local["run"]["backend"] == "local"
    remote = {**remote, "run": {**remote["run"], "backend": "local"}}
    assert local["aggregates"] == remote["aggregates"]
    same = json.dumps(without_times(local["episodes"])), json.dumps(without_times(remote["episodes"]))
    assert same[0] == same[1]  # byte-identical episode records, but for their wall time
    assert without_times(local) == without_times(remote)


# --- the same results as the local backend -------------------------------------------------------------


@pytest.mark.parametrize("agent", ["random", "oracle"])
def test_ray_gives_the_local_backends_results(ray, tmp_path, agent):
    local, remote = both_backends(tmp_path, agent=agent, episodes=8, workers=2, **FAST)
    assert_same_but_backend(local, remote)
    assert [r["index"] for r in remote["episodes"]] == list(range(8))
    assert remote["aggregates"]["success"]["mean"] == (100.0 if agent == "oracle" else 0.0)


def scripted_agent(tmp_path, at_step_2: dict[int, str], log: Path | None = None) -> str:
    """An agent that turns three times and stops, except that on episode ``i`` its second act() first runs the line
    of Python ``at_step_2[i]``; with ``log``, every reset appends the episode's index to that file."""
    lines = "".join(f"\n                if self.n == 2 and self.index == {i}:\n                    {code}"
                    for i, code in at_step_2.items())  # fmt: skip
    path = write_agent(
        tmp_path,
        f"""
        import os, signal, time

        class Agent:
            name = "scripted"
            def reset(self, start):
                self.index, self.n = int(start.episode_id.split("-")[-1]), 0
                if {str(log) if log else ""!r}:
                    with open({str(log)!r}, "a") as f:
                        f.write(f"{{self.index}}\\n")
            def act(self, obs):
                self.n += 1{lines}
                return 0 if self.n > 3 else 2
        """,
    )
    return f"{path}:Agent"


def test_a_dead_worker_a_timeout_and_an_agent_error_are_recorded_as_locally(ray, tmp_path):
    misbehaving = {1: "os._exit(1)", 2: "time.sleep(60)", 3: "raise RuntimeError('lost my marbles')"}
    agent = scripted_agent(tmp_path, misbehaving)
    local, remote = both_backends(tmp_path, agent=agent, episodes=5, step_timeout=1.0, **FAST)
    assert_same_but_backend(local, remote)
    errors = [r["error"] or "" for r in remote["episodes"]]
    assert errors[1].startswith("AgentDied: the agent's process exited with code 1 while in act(), at step 2")
    assert errors[2].startswith("Timeout: the agent's act() call at step 2 ran past --step-timeout 1 s")
    assert errors[3].startswith("RuntimeError: lost my marbles")
    assert errors[0] == errors[4] == "" and remote["aggregates"]["errors"] == 3


def test_a_killed_ray_worker_loses_no_finished_episode_and_the_run_completes(ray, tmp_path):
    # The agent plays in its own process, a child of the env's worker process, itself a child of the Ray worker
    # running the task; on episode 3 the agent kills that Ray worker, once.
    log, marker = tmp_path / "resets.log", tmp_path / "killed-once"
    kill_once = (
        f"if not os.path.exists({str(marker)!r}): open({str(marker)!r}, 'w').close(); "
        "time.sleep(1.0); "  # time for the records of episodes 0-2 to reach the driver
        "os.kill(int(open(f'/proc/{os.getppid()}/stat').read().rsplit(')', 1)[1].split()[1]), signal.SIGKILL); "
        "time.sleep(60)"
    )  # until the kernel ends this process with its parent
    agent = scripted_agent(tmp_path, {3: kill_once}, log=log)
    remote = evaluate(tmp_path, "ray.json", agent=agent, episodes=6, backend="ray", **FAST)
    assert marker.exists()  # the Ray worker was killed
    played = [int(line) for line in log.read_text().split()]
    assert sorted(played) == [0, 1, 2, 3, 3, 4, 5]  # only the episode cut short was played again
    local = evaluate(tmp_path, "local.json", agent=agent, episodes=6, backend="local", **FAST)
    assert_same_but_backend(local, remote)
    assert remote["aggregates"]["errors"] == 0


def test_a_ray_run_stopped_early_resumes_from_its_sidecar(ray, tmp_path):
    agent = scripted_agent(tmp_path, {2: "raise RuntimeError('boom')"})
    with pytest.raises(RunError, match="fail-fast"):
        evaluate(tmp_path, "ray.json", agent=agent, episodes=5, backend="ray", fail_fast=True, **FAST)
    _, kept = read_sidecar(sidecar_path(tmp_path / "ray.json"))
    assert [r["index"] for r in kept] == [0, 1, 2]  # every episode finished before the stop
    resumed = evaluate(tmp_path, "ray.json", agent=agent, episodes=5, backend="ray", resume=True, **FAST)
    assert resumed["run"]["resumed"] and not sidecar_path(tmp_path / "ray.json").exists()
    straight = evaluate(tmp_path, "local.json", agent=agent, episodes=5, **FAST)
    assert without_times(resumed["episodes"]) == without_times(straight["episodes"])
    # the stopped task's worker was killed with its sidecar folder, which the next task on the node removed
    assert all(alive(int(f.name.partition("-")[0])) for f in node_folder().iterdir())


# --- a dataset built on Ray --------------------------------------------------------------------------------


def test_a_dataset_built_on_ray_is_the_local_build(ray, tmp_path, capsys):
    tiny = DatasetConfig.with_scene_count(3, val_episodes=3)
    local = Dataset(build_dataset(tmp_path / "local", tiny, materialise_train=3, progress=False).parent)
    args = ["dataset", "build", "--out", str(tmp_path / "ray"), "--scenes", "3", "--val-episodes", "3",
            "--train-episodes", "3", "--backend", "ray", "--workers", "2"]  # fmt: skip
    assert main(args) == 0
    remote = Dataset(tmp_path / "ray")
    assert remote.hash == local.hash and remote.manifest.files == local.manifest.files
    assert (tmp_path / "ray" / MANIFEST).read_bytes() == (tmp_path / "local" / MANIFEST).read_bytes()


# --- without Ray --------------------------------------------------------------------------------------------


@pytest.fixture
def no_ray(monkeypatch):
    """An install without the extra: None in sys.modules fails ``import ray``, also after an earlier import."""
    for name in {"ray", *(m for m in sys.modules if m.startswith("ray."))}:
        monkeypatch.setitem(sys.modules, name, None)


def test_without_ray_the_ray_backend_names_the_extra_and_writes_nothing(no_ray, tmp_path, capsys):
    message = r"--backend ray needs Ray, which is not installed; install the extra with `pip install skena-bench\[ray\]"
    with pytest.raises(MissingExtra, match=message):
        evaluate(tmp_path, "r.json", agent="random", episodes=1, backend="ray")
    assert not list(tmp_path.iterdir())  # no lock, no sidecar, no results
    args = ["eval", "--agent", "random", "--split", "val_seen_low", "--episodes", "1", "--backend", "ray",
            "--out", str(tmp_path / "cli.json")]  # fmt: skip
    assert main(args) == 2
    assert "pip install skena-bench[ray]" in capsys.readouterr().err
    with pytest.raises(MissingExtra, match=r"dataset build --backend ray needs Ray.*pip install skena-bench\[ray\]"):
        build_dataset(tmp_path / "ds", DatasetConfig.with_scene_count(3, val_episodes=3), backend="ray")
    assert not list(tmp_path.iterdir())


def test_an_unreachable_cluster_and_a_stray_address_are_user_errors(monkeypatch, tmp_path):
    def refuse(address, **kwargs):
        if address == "auto":
            raise ConnectionError("Could not find any running Ray instance")
        try:
            raise RuntimeError("Failed to connect to GCS: InvalidAuthToken: Authentication token is missing")
        except RuntimeError as cause:
            raise ConnectionError(f"Failed to connect to Ray cluster at {address}") from cause

    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(is_initialized=lambda: False, init=refuse))
    with pytest.raises(ClusterUnreachable, match=r"--address auto: Could not find.*`ray start --head`"):
        evaluate(tmp_path, "r.json", agent="random", episodes=1, backend="ray", address="auto", **FAST)
    with pytest.raises(ClusterUnreachable, match=r"at 10.0.0.1:6379.*set RAY_AUTH_MODE=token"):
        evaluate(tmp_path, "r.json", agent="random", episodes=1, backend="ray", address="10.0.0.1:6379", **FAST)
    with pytest.raises(RunError, match="--address auto: a Ray cluster's address is for --backend ray"):
        evaluate(tmp_path, "r.json", agent="random", episodes=1, address="auto")


def test_importing_skena_bench_and_running_the_local_backend_never_import_ray(tmp_path):
    code = f"""
import sys
import skena_bench, skena_bench.cli, skena_bench.cluster, skena_bench.eval.runner, skena_bench.dataset.build
from skena_bench.eval.runner import EvalConfig, run_eval
from skena_bench.dataset.build import build_dataset
from skena_bench.dataset.generate import DatasetConfig
from skena_bench.dataset.manifest import MANIFEST

if __name__ == "__main__":
    run_eval(EvalConfig(agent="random", split="val_seen_low", episodes=2, workers=2, renderer="fast",
                        resolution=32, out={str(tmp_path / "r.json")!r}), progress=False)
    build_dataset({str(tmp_path / "ds")!r}, DatasetConfig.with_scene_count(3, val_episodes=1), progress=False)
    assert not [m for m in sys.modules if m == "ray" or m.startswith("ray.")], "ray was imported"
    print("no ray")
"""
    script = tmp_path / "no_ray.py"
    script.write_text(code)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "no ray"
    assert Path(tmp_path / "r.json").exists()
