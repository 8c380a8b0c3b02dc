"""The shipped agents still play their committed episodes as the leaderboard shows them.

An agent's identity is its name, declared version and checkpoint sha256 (``agents.IDENTITY_FIELDS``), not the bytes
of its source file: a comment or a refactor keeps its leaderboard row. What holds the shipped agents to their rows
is behaviour. ``tests/data/behaviour/<agent>.json`` (written by ``benchmarks/record_behaviour.py``) holds, for each
shipped agent, five short episodes of one val split of its committed results, with the run's seed, renderer and
sizes and the actions it took. Replayed here with the shipped weights, through the runner's ``play_episode``, every
action, the steps, success, path length (and dtg, collisions, STOP) must come out the same, so drift in any file
(the model, the RMD, the mapping, the env, the renderer) fails, and so does one changed weight. The fixture agrees
with the committed results files' records of those episodes, and the committed results name the agents' declared
versions and shipped weights, so what passes here is what the leaderboard shows.

When behaviour is meant to change (new weights, or a new ``version``): rerun the agent's results, then
``python benchmarks/record_behaviour.py --agents NAME``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import json
import re
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from skena_bench.agents import ENTRY_POINT_GROUP, builtin_agents
from skena_bench.eval.leaderboard import HUMAN_SPEC

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "data" / "behaviour"
SHIPPED = sorted(name for name in builtin_agents() if name != HUMAN_SPEC)
"""The agents skena-bench ships (a person at a browser, ``human``, has no behaviour to replay)."""
RESULTS = sorted((ROOT / "leaderboard" / "results").rglob("*.json"))

_spec = importlib.util.spec_from_file_location("record_behaviour", ROOT / "benchmarks" / "record_behaviour.py")
record_behaviour = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record_behaviour)


def fixture(agent: str) -> dict:
    return json.loads((FIXTURES / f"{agent}.json").read_text())


def replay_differences(agent: str, checkpoint: str | None = None) -> list[str]:
    """Where a replay of the agent's fixture episodes differs from the fixture (empty: nowhere)."""
    data = fixture(agent)
    found = record_behaviour.replay(agent, data["settings"], [e["index"] for e in data["episodes"]], checkpoint)
    assert len(found) == len(data["episodes"])
    pairs = zip(data["episodes"], found)
    return [d for expected, replayed in pairs if (d := record_behaviour.difference(expected, replayed))]


def test_every_shipped_agent_has_a_fixture():
    assert SHIPPED and sorted(p.stem for p in FIXTURES.glob("*.json")) == SHIPPED == sorted(record_behaviour.CASES)


@pytest.mark.parametrize("agent", SHIPPED)
def test_the_fixture_is_what_the_committed_results_recorded(agent):
    data = fixture(agent)
    assert record_behaviour.committed_difference(data) is None
    assert len(data["episodes"]) == record_behaviour.EPISODES and data["agent"] == agent


@pytest.mark.parametrize("path", RESULTS, ids=[p.stem for p in RESULTS])
def test_a_committed_result_is_of_the_shipped_agent_its_identity_names(path):
    """Each committed file's identity is the shipped agent's: its name, its declared version and its weights."""
    agent = json.loads(path.read_text())["agent"]
    [entry] = [e for e in entry_points(group=ENTRY_POINT_GROUP) if e.name == agent["spec"]]
    cls = entry.load()
    assert (agent["name"], agent["version"]) == (cls.name, cls.version), f"{path.name}: rerun it under the new version"
    if agent["checkpoint_sha256"] is not None:
        weights = Path(inspect.getsourcefile(cls)).parent / "weights" / f"{agent['spec']}.pt"
        digest = hashlib.sha256(weights.read_bytes()).hexdigest()
        assert agent["checkpoint_sha256"] == digest, f"{path.name} was measured with other weights than {weights.name}"


@pytest.mark.parametrize("agent", SHIPPED)
def test_a_shipped_agent_replays_its_committed_episodes(agent):
    assert replay_differences(agent) == []


def test_one_changed_weight_changes_the_replay(tmp_path):
    """The behavioural test sees the weights: one weight of SkeNavigator's first layer (0.0095) raised by 0.1, in a
    copy of the shipped checkpoint, changes its actions in its fixture's episodes (4 of the 5). A change too small to
    alter an action (+0.01 alters none of these 471) is no drift of behaviour, and the checkpoint's sha256, part of
    the identity, still makes it another row."""
    import torch

    shipped = ROOT / "baselines" / "skenavigator" / "weights" / "skenavigator.pt"
    saved = torch.load(shipped, map_location="cpu", weights_only=True)
    first = next(iter(saved["model"]))
    saved["model"][first].view(-1)[0] += 0.1
    changed = tmp_path / "skenavigator.pt"
    torch.save(saved, changed)
    found = replay_differences("skenavigator", str(changed))
    assert found and "action" in found[0]


def test_a_checkpoint_of_the_other_model_is_one_checkpoint_error(tmp_path):
    """Both learned agents and both exports read checkpoints through ``skena_baselines.checkpoints``: one error type,
    one message shape, also for weights that do not fit (SkeNavigator used to raise torch's own error there)."""
    from skena_baselines.checkpoints import CheckpointError, read_checkpoint
    from skena_baselines.flodiff.agent import FloDiffAgent
    from skena_baselines.skenavigator.agent import SkeNavigatorAgent

    flodiff = ROOT / "baselines" / "flodiff" / "weights" / "flodiff.pt"
    skenavigator = ROOT / "baselines" / "skenavigator" / "weights" / "skenavigator.pt"
    with pytest.raises(CheckpointError, match=rf"^{re.escape(str(flodiff))} is not a SkeNavigator checkpoint \(Type"):
        SkeNavigatorAgent(checkpoint=str(flodiff))
    with pytest.raises(CheckpointError, match=rf"^{re.escape(str(skenavigator))} is not a FloDiff checkpoint \(Type"):
        FloDiffAgent(checkpoint=str(skenavigator))
    (tmp_path / "model.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"model.pt is not a FloDiff checkpoint \(UnpicklingError: "):
        FloDiffAgent(checkpoint=str(tmp_path / "model.pt"))
    with pytest.raises(CheckpointError, match=r"^no checkpoint at .*run/model.pt; give the --out directory"):
        read_checkpoint(tmp_path / "run" / "model.pt", "FloDiff", "give the --out directory of a training run")
