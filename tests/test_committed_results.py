"""The committed leaderboard results were measured with the code and weights in this tree.

Each results file records the sha256 of its agent's defining source file and of its checkpoint. An edit to a
shipped agent's file, even a refactor that changes no number, makes rerunning its command give a row of another
identity; a re-exported checkpoint is a different model. Either then needs the results measured again.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from importlib.metadata import entry_points
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = sorted((ROOT / "leaderboard" / "results").glob("*.json"))


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("path", RESULTS, ids=[p.stem for p in RESULTS])
def test_a_committed_result_matches_the_agent_code_and_weights_here(path):
    agent = json.loads(path.read_text())["agent"]
    [entry] = [e for e in entry_points(group="skena_bench.agents") if e.name == agent["spec"]]
    cls = entry.load()
    source = Path(inspect.getsourcefile(cls))
    assert agent["source_sha256"] == sha256(source), (
        f"{path.name} was measured with another {source.relative_to(ROOT)}; revert the edit or measure it again"
    )
    if agent["checkpoint_sha256"] is not None:
        weights = source.parent / "weights" / f"{agent['spec']}.pt"
        assert agent["checkpoint_sha256"] == sha256(weights), f"{path.name} was measured with other weights"


def test_there_are_committed_results_to_check():
    assert len(RESULTS) >= 16  # random and oracle on the four val splits, at least
