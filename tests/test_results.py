"""Results files and the leaderboard: the schema, migrations, validation and ranking."""

import json

import pytest

from skena_bench.cli import main
from skena_bench.eval.leaderboard import write_leaderboard
from skena_bench.eval.runner import EvalConfig, run_eval
from skena_bench.eval.schema import SCHEMA_VERSION, SchemaError, load_results, validate

FAST = {"resolution": 32}


def evaluate(tmp_path, name="r.json", **kwargs):
    config = EvalConfig(**{"split": "val_unseen_high", "out": str(tmp_path / name), **FAST, **kwargs})
    return run_eval(config, progress=False)[0]


# --- schema ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def results_file(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("res")
    evaluate(tmp, "ok.json", agent="random", episodes=2)
    return json.loads((tmp / "ok.json").read_text())


def test_validate_accepts_a_runner_file(results_file):
    assert validate(results_file)["schema_version"] == SCHEMA_VERSION


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("aggregates"), "missing key at \\(top level\\): 'aggregates'"),
        (lambda d: d["episodes"][0].pop("spl"), "missing key at .episodes\\[0\\]: 'spl'"),
        (lambda d: d["episodes"][1].update(steps="many"), "wrong type at .episodes\\[1\\].steps"),
        (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "newer than this skena-bench"),
    ],
)
def test_validate_rejects_with_a_reason(results_file, tmp_path, capsys, mutate, message):
    data = json.loads(json.dumps(results_file))
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError, match=message):
        load_results(path)
    assert main(["validate", str(path)]) == 2
    assert "bad.json" in capsys.readouterr().err


def test_old_rollout_files_are_migrated(results_file):
    old = {
        "kind": "skena-bench rollout",
        "skena_bench_version": "0.1.0",
        "task_version": "1",
        "task": results_file["task"]["config"],
        "agent": "expert",
        "seed": 0,
        "renderer": "tiny",
        "machine": {"python": "3.11"},
        "start_time": "2026-12-12T00:00:00",
        "end_time": "2026-12-12T00:01:00",
        "aggregates": {k: v for k, v in results_file["aggregates"].items() if k != "errors"},
        "episodes": [
            {k: v for k, v in r.items() if k not in ("index", "seed", "error")} for r in results_file["episodes"]
        ],  # fmt: skip
    }
    migrated = validate(old)
    assert migrated["schema_version"] == 1 and migrated["agent"]["privileged"] and migrated["split"] == "fresh"


# --- leaderboard ------------------------------------------------------------------------------


def test_leaderboard_ranks_marks_and_dedupes(tmp_path, results_file):
    runs = tmp_path / "runs"
    runs.mkdir()

    def put(name, agent, privileged, sr, end, dataset="sor-procedural-v1", split="val_unseen_high"):
        data = json.loads(json.dumps(results_file))
        data["agent"].update(name=agent, privileged=privileged)
        data["aggregates"]["success"]["mean"] = sr
        data["end_time"] = end
        data["dataset"]["version"] = dataset
        data["split"] = split
        (runs / name).write_text(json.dumps(data))

    put("a_old.json", "alpha", False, 10.0, "2026-01-01")
    put("a_new.json", "alpha", False, 30.0, "2026-02-01")
    put("b.json", "beta", False, 20.0, "2026-01-05")
    put("o.json", "oracle", True, 100.0, "2026-01-05")
    put("c.json", "gamma", False, 90.0, "2026-01-05", dataset="sor-procedural-v0")
    with pytest.warns(UserWarning, match="older submission of alpha"):
        csv, md, board = write_leaderboard([runs], tmp_path / "lb")
    v1 = board[board["dataset_version"] == "sor-procedural-v1"]
    assert list(v1["agent"]) == ["oracle", "alpha", "beta"] and list(v1["rank"]) == [1, 2, 3]
    assert float(v1[v1["agent"] == "alpha"]["val_unseen_high SR"].iloc[0]) == 30.0
    assert int(board[board["agent"] == "gamma"]["rank"].iloc[0]) == 1  # ranked only within its own dataset version
    text = md.read_text()
    assert "oracle 1 †" in text and text.count("### task v1") == 2
    assert csv.read_text().splitlines()[0].startswith("task_version,dataset_version,dataset_hash,rank")
