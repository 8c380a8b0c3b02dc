"""The leaderboard checks every claim of a results file against the dataset, and no one file can take it down.

Each forged file here starts as a committed result (``leaderboard/results``, real runs on the embedded dataset)
and is edited the way a forger would: the records made self-consistent again (``rescore``) so that ``validate``
alone cannot tell.
"""

from __future__ import annotations

import copy
import json
import os
import re
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from skena_bench import metrics
from skena_bench.agents import builtin_agents
from skena_bench.cli import main
from skena_bench.eval.leaderboard import impersonation, reproduce_rows, runs_table, write_leaderboard
from skena_bench.eval.schema import SchemaError, load_results, recompute_aggregates
from tests.conftest import write

RESULTS = Path(__file__).resolve().parents[1] / "leaderboard" / "results"


def committed(name: str) -> dict:
    """A committed results file, as JSON."""
    return json.loads((RESULTS / name).read_text())


def rescore(data: dict) -> dict:
    """``data`` made self-consistent after an edit, as a forger would: each record's metrics from its own facts
    at the file's success distance, the aggregates from the records."""
    distance = data["task"]["config"]["success_distance"]
    for r in data["episodes"]:

        def earned(threshold: float, r=r) -> float:
            return metrics.success(r["called_stop"], r["dtg"], threshold) if r["error"] is None else 0.0

        r["success"] = earned(distance)
        r["success_at"] = {key: earned(float(key)) for key in r["success_at"]}
        r["spl"] = metrics.spl(r["success"], r["geodesic_distance"], r["path_length"])
        r["soft_spl"] = metrics.soft_spl(r["geodesic_distance"], r["dtg"], r["path_length"])
        r["soft_spl_paper"] = metrics.soft_spl_paper(r["success"], r["geodesic_distance"], r["dtg"], r["path_length"])
    data["aggregates"] = recompute_aggregates(data["episodes"])
    return data


def renamed(data: dict, name: str) -> dict:
    """``data`` as the run of another (not built-in) agent, so that it shares no identity with a committed row."""
    data = copy.deepcopy(data)
    data["agent"].update(name=name, spec=f"{name}_agent:Agent", distribution=f"{name}-agents", privileged=False)
    return data


def board_of(tmp_path, files: dict[str, dict], **kwargs) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """(runs table, board, Markdown) of ``files`` written under ``tmp_path/runs`` (``write_leaderboard(**kwargs)``)."""
    for name, data in files.items():
        write(tmp_path / "runs", name, data)
    _, md, board = write_leaderboard([tmp_path / "runs"], tmp_path / "lb", **kwargs)
    return runs_table([tmp_path / "runs"]), board, md.read_text()


def status_of(runs: pd.DataFrame, file: str) -> tuple[str, str]:
    row = runs[runs["file"].str.endswith("/" + file)].iloc[0]
    return row["status"], row["reason"]


def ranked_agents(board: pd.DataFrame) -> list[str]:
    return list(board[board["status"] == "ranked"]["agent"])


# --- forged files that are self-consistent ------------------------------------------------------


def test_a_later_copy_of_the_oracle_does_not_displace_it(tmp_path):
    original = committed("oracle_val_seen_low.json")
    copied = copy.deepcopy(original) | {"end_time": "2027-01-01T00:00:00+00:00"}
    better = copy.deepcopy(copied)
    for record in better["episodes"]:  # a shorter walk than the real one, still at least d0 - dtg
        record["path_length"] = max(record["geodesic_distance"] - record["dtg"], 0.0)
    rescore(better)

    runs, board, md = board_of(tmp_path, {"oracle.json": original, "copy.json": copied})
    oracle = board[board["agent"] == "oracle"].iloc[0]
    assert oracle["status"] == "ranked" and oracle["val_seen_low file"].endswith("/oracle.json")
    assert oracle["val_seen_low superseded"].endswith("/copy.json")
    assert status_of(runs, "copy.json")[1].endswith("oracle.json: the same episode records")
    assert "Superseded files" in md and "copy.json" in md

    (tmp_path / "runs" / "copy.json").unlink()
    for when in ("2027-01-01T00:00:00+00:00", "2020-01-01T00:00:00+00:00"):  # a later or a backdated forgery
        better["end_time"] = when
        runs, board, md = board_of(tmp_path, {"oracle.json": original, "better.json": better})
        assert ranked_agents(board) == [], when  # neither is ranked: nothing says which is the original
        row = board[board["agent"] == "oracle"].iloc[0]
        assert row["status"] == "conflicting" and "disagree" in row["val_seen_low reason"]
        assert "better.json" in md and "oracle.json" in md


def test_records_relabelled_human_are_not_ranked(tmp_path):
    oracle = committed("oracle_val_seen_low.json")
    relabelled = copy.deepcopy(oracle)
    relabelled["agent"].update(name="human", spec="human", privileged=False)
    careful = copy.deepcopy(relabelled)
    careful["run"].update(step_timeout=0, episode_timeout=0)  # what `skena-bench play` writes
    runs, board, md = board_of(tmp_path, {"h.json": relabelled, "careful.json": careful})
    assert "play writes" in status_of(runs, "h.json")[1] and status_of(runs, "h.json")[0] == "refused"
    status, reason = status_of(runs, "careful.json")
    assert status == "refused" and "faster than a person plays" in reason
    assert board.empty

    for record in careful["episodes"]:  # as slow as a person: taken for a person's play, but never ranked
        record["wall_time"] = 1.0 + 0.5 * record["steps"]
    runs, board, md = board_of(tmp_path, {"careful.json": careful})
    human = board.iloc[0]
    assert human["status"] == "human" and pd.isna(human["rank"]) and ranked_agents(board) == []
    assert "cannot be replayed" in human["val_seen_low reason"]
    replayed = reproduce_rows(runs, 2)  # nothing to run: a person's play cannot be replayed
    assert list(replayed[runs["status"] == "human"]) == ["not reproducible (human)"]


def test_a_task_of_another_success_distance_is_not_ranked(tmp_path):
    far = renamed(committed("random_val_seen_low.json"), "far")
    far["task"]["config"]["success_distance"] = 1000
    rescore(far)
    assert far["aggregates"]["success"]["mean"] == 100.0  # every STOP is a success at 1 km
    runs, board, _ = board_of(tmp_path, {"far.json": far})
    status, reason = status_of(runs, "far.json")
    assert status == "refused" and "task.config.success_distance is 1000, the task's is 1.0" in reason
    assert board.empty


def test_low_records_relabelled_high_are_not_ranked(tmp_path):
    low = renamed(committed("random_val_seen_low.json"), "styler")
    low["split"] = "val_seen_high"
    low["dataset"]["split_hash"] = committed("random_val_seen_high.json")["dataset"]["split_hash"]
    runs, board, _ = board_of(tmp_path, {"styler.json": low})
    status, reason = status_of(runs, "styler.json")
    assert status == "refused" and "sketch_sha256 is not the sketch of index 0 in val_seen_high" in reason
    assert board.empty


def _wrong_d0(d):
    d["episodes"][5]["geodesic_distance"] *= 1.01


def _no_walk(d):
    d["episodes"][5]["path_length"] = 0.0


def _garbage_split_hash(d):
    d["dataset"]["split_hash"] = "garbage"


@pytest.mark.parametrize(
    ("source", "tamper", "message"),
    [
        ("random_val_unseen_low.json", _wrong_d0, r"episodes\[5\] .*geodesic_distance \(d0\) .*; the dataset's is"),
        ("oracle_val_unseen_low.json", _no_walk, r"episodes\[5\] .*closer to the goal but walked 0.00 m"),
        ("random_val_unseen_low.json", _garbage_split_hash, r"dataset.split_hash 'garbage' is not val_unseen_low's"),
    ],
)
def test_a_false_d0_path_length_or_split_hash_is_not_ranked(tmp_path, source, tamper, message):
    data = committed(source)
    tamper(data)
    rescore(data)
    load_results(write(tmp_path, "check.json", data))  # self-consistent: validate alone takes it
    runs, board, md = board_of(tmp_path, {"forged.json": data})
    status, reason = status_of(runs, "forged.json")
    assert status == "refused" and re.search(message, reason), reason
    assert board.empty and "Refused files" in md and "forged.json" in md


@pytest.mark.parametrize("name", ["\u043eracle", "\u039fracle", "0racle", "ORACLE", "\uff4fracle"])
def test_a_lookalike_oracle_is_refused(tmp_path, name):
    agent = {"name": name, "spec": name, "privileged": False, "distribution": "x", "version": "1"}
    assert "claims to be the built-in 'oracle'" in impersonation(agent, builtin_agents())
    fake = copy.deepcopy(committed("oracle_val_seen_low.json"))
    fake["agent"].update(name=name, spec=name, privileged=False, distribution="lookalike-agents")
    runs, board, _ = board_of(tmp_path, {"fake.json": fake})
    assert status_of(runs, "fake.json")[0] == "refused" and board.empty


# --- one bad file never takes the board down -------------------------------------------------


def test_a_huge_integer_is_one_clear_error_and_the_board_is_still_written(tmp_path, capsys):
    huge = committed("random_val_seen_low.json")
    huge["episodes"][0]["geodesic_distance"] = 10**400
    path = write(tmp_path, "huge.json", huge)
    with pytest.raises(SchemaError, match=r"huge.json: invalid value at .episodes\[0\].geodesic_distance: an integer "
                       r"beyond the float range"):  # fmt: skip
        load_results(path)
    assert main(["validate", path]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1

    runs, board, md = board_of(tmp_path, {"huge.json": huge, "random.json": committed("random_val_seen_low.json")})
    assert ranked_agents(board) == ["random"] and status_of(runs, "huge.json")[0] == "refused"
    assert "huge.json: invalid value at .episodes\\[0\\].geodesic\\_distance" in md


def test_a_device_symlink_and_a_fifo_are_skipped_quickly(tmp_path, capsys):
    runs_dir = tmp_path / "runs"
    write(runs_dir, "random.json", committed("random_val_seen_low.json"))
    os.symlink("/dev/zero", runs_dir / "zero.json")
    os.mkfifo(runs_dir / "pipe.json")
    found = {}

    def build():
        found["board"] = write_leaderboard([runs_dir], tmp_path / "lb")[2]

    started = time.monotonic()
    worker = threading.Thread(target=build, daemon=True)  # daemon: a hang fails the test, not the session
    with pytest.warns(UserWarning):
        worker.start()
        worker.join(60)
    assert not worker.is_alive(), "the leaderboard hung on a FIFO or a device"
    assert time.monotonic() - started < 60 and ranked_agents(found["board"]) == ["random"]
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "zero.json: cannot read it (not a regular file but a character device)" in md
    assert "pipe.json: cannot read it (not a regular file but a FIFO)" in md
    for name in ("zero.json", "pipe.json"):
        assert main(["validate", str(runs_dir / name)]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path, monkeypatch):
    from skena_bench.eval import schema

    monkeypatch.setattr(schema, "MAX_RESULTS_BYTES", 1000)
    path = write(tmp_path, "big.json", committed("random_val_seen_low.json"))
    with pytest.raises(SchemaError, match=r"big.json: larger than 0 MB"):
        load_results(path)


# --- schema 3 and the committed results ---------------------------------------------------------


def test_a_schema_2_file_is_migrated_and_listed_unverified(tmp_path):
    old = renamed(committed("random_val_seen_low.json"), "old")
    old["schema_version"] = 2
    old["run"].pop("sketch_hashes")
    for record in old["episodes"]:
        record.pop("sketch_sha256")
    assert all(r["sketch_sha256"] is None for r in load_results(write(tmp_path, "old.json", old))["episodes"])
    runs, board, md = board_of(tmp_path, {"old.json": old})
    assert board.iloc[0]["status"] == "unverified" and ranked_agents(board) == []
    assert "400 of 400 records have no sketch\\_sha256" in md


def test_the_committed_results_pass_every_check():
    runs = runs_table([RESULTS])
    assert set(runs["status"]) <= {"ranked", "sketch-shuffle control", "partial"}
    assert runs["used"].all()
    ranked = runs[runs["status"] == "ranked"].groupby(["task_version", "dataset_version"]).size().to_dict()
    # task v2 on v3: random, oracle, sketchnav; task v1 on v3 and on v2: 8 agents each; 4 splits every one
    assert ranked == {("2", "sor-procedural-v3"): 12, ("1", "sor-procedural-v3"): 32, ("1", "sor-procedural-v2"): 32}
    partial = runs[runs["status"] == "partial"]
    assert all(partial["sketch_shuffle"]) and set(partial["agent"]) == {"flodiff"}  # its 50-episode controls


# --- reproduce -------------------------------------------------------------------------------------


def test_reproduce_marks_a_tampered_row_and_verifies_a_true_one(tmp_path):
    """The random agent's first two episodes replayed in a new process per split: the committed file agrees, a file
    whose second record was edited (and made consistent again) differs there; the row is marked, not dropped."""
    tampered = committed("random_val_seen_high.json")
    tampered["episodes"][1]["dtg"] += 0.1
    rescore(tampered)
    files = {"low.json": committed("random_val_seen_low.json"), "high.json": tampered}
    runs, board, md = board_of(tmp_path, files, reproduce=2)
    row = board.iloc[0]
    assert row["status"] == "ranked" and row["rank"] == 1
    assert row["val_seen_low reproduced"] == "verified"
    assert row["val_seen_high reproduced"].startswith("differs at episode 1 (dtg: ")
    assert row["reproduced"] == "val_seen_high: " + row["val_seen_high reproduced"]
    assert "| reproduced |" in md and "val\\_seen\\_high: differs at episode 1" in md
