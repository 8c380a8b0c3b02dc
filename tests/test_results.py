"""Results files and the leaderboard: schema, migrations, validation against the records, ranking, trust.

Results files are built here from hand-made episodes played through ``metrics.EpisodeMeasure``
(not by running the runner), so these tests pin what a file must hold, whoever writes it.
"""

import copy
import csv
import re
from functools import cache

import pandas as pd
import pytest

from skena_bench.cli import main
from skena_bench.config import TaskConfig
from skena_bench.dataset.store import Dataset
from skena_bench.eval.leaderboard import _provenance_summary, runs_table, write_leaderboard
from skena_bench.eval.schema import SCHEMA_VERSION, SchemaError, load_results, validate
from skena_bench.eval.stats import scene_bootstrap
from skena_bench.metrics import EpisodeMeasure, aggregate, soft_spl_paper
from tests.conftest import write

SPLIT = "val_unseen_high"
FINAL_DTG = {"success": 0.6, "near": 1.5, "lost": 4.0}
"""Where each kind of hand-made episode ends: a success at 1 m, a STOP 1.5 m short, a walk that never stops."""


def play(index: int, episode_id: str, scene_id: str = "proc-00000", outcome: str = "success", error=None,
         d0: float | None = None, sketch_sha256: str | None = None) -> dict:  # fmt: skip
    """The record of a hand-made episode: a blocked move, a walk 20 % longer than its progress, then STOP or not."""
    d0, final, steps = d0 or 6.0 + index % 5, FINAL_DTG[outcome], 10 + index % 7
    measure = EpisodeMeasure(geodesic_distance=d0)
    measure.update(0.0, collided=True, distance_to_goal=d0)
    for k in range(1, steps + 1):
        measure.update(1.2 * (d0 - final) / steps, collided=False, distance_to_goal=d0 - (d0 - final) * k / steps)
    if outcome != "lost":
        measure.update(0.0, collided=False, distance_to_goal=final, stopped=True)
    result = measure.result()
    if error is not None:  # as the runner records it: an episode that ended in an error is a failure
        result.update(success=0.0, spl=0.0, success_at=dict.fromkeys(result["success_at"], 0.0))
        result["soft_spl_paper"] = soft_spl_paper(0.0, d0, result["dtg"], result["path_length"])
    return {"episode_id": episode_id, "index": index, "scene_id": scene_id, "seed": 1000 + index, **result,
            "wall_time": 0.01 * (1 + index % 3), "error": error, "sketch_sha256": sketch_sha256}  # fmt: skip


def played(i: int, episode, outcome: str = "success", data: str | None = None) -> dict:
    """``play`` on episode ``i`` of a split of the embedded dataset ``data`` (None: the default), with the dataset's
    d0 and sketch, as the leaderboard checks."""
    sketch = embedded_sketches(data)[episode.info["sketch_file"]]
    return play(i, episode.episode_id, episode.scene_id, outcome, d0=episode.geodesic_distance, sketch_sha256=sketch)


@cache
def embedded_sketches(data: str | None = None) -> dict[str, str]:
    """An embedded manifest's sha256 of each file (the sketches among them), by path."""
    return Dataset(data).manifest.files


def honest_aggregates(records: list[dict]) -> dict:
    return {**aggregate(records), "errors": sum(1 for r in records if r["error"] is not None)}


@pytest.fixture(scope="module")
def embedded():
    return Dataset()


@pytest.fixture(scope="module")
def split_episodes(embedded):
    episodes = embedded.split(SPLIT).episodes
    assert len(episodes) == 400  # SPEC section 4; the scores below count successes out of 400
    return episodes


def embedded_block(embedded, **changes) -> dict:
    block = {"name": "sor-procedural", "version": embedded.version, "hash": embedded.hash,
             "split_hash": embedded.check_split(SPLIT).split_hash,
             "split_episodes": len(embedded.split(SPLIT)), "comparable": True}  # fmt: skip
    return {**block, **changes}


def other_dataset(n: int | None) -> dict:
    return {"name": "my-sor", "version": "my-sor-v1", "hash": "ef" * 32, "split_hash": None, "split_episodes": n,
            "comparable": True}  # fmt: skip


def results_file(records, dataset, *, name="alpha", spec=None, version="1", privileged=False,
                 distribution="alpha-agents", end="2026-01-01T00:00:00+00:00", checkpoint_sha256=None):  # fmt: skip
    """A results file of this version holding ``records``, with aggregates from ``metrics.aggregate``."""
    return {
        "schema_version": SCHEMA_VERSION,
        "benchmark": {"name": "skena-bench", "version": "0.1.0"},
        "task": {"version": "1", "config": TaskConfig(version="1").with_resolution(32).to_dict()},
        "dataset": dataset,
        "split": SPLIT,
        "agent": {
            "name": name,
            "spec": spec or name,
            "version": version,
            "privileged": privileged,
            "checkpoint": None,
            "checkpoint_sha256": checkpoint_sha256,
            "distribution": distribution,
            "distribution_version": "1.0",
            "source_sha256": "ab" * 32,
        },  # fmt: skip
        "run": {
            "seed": 0,
            "episodes_requested": len(records),
            "workers": 1,
            "renderer": "fast",
            "resolution": 32,
            "resumed": False,
            "step_timeout": None,
            "episode_timeout": 60.0,
            "allow_modified_data": False,
        },  # fmt: skip
        "environment": {"python": "3.11"},
        "start_time": "2025-12-31T00:00:00+00:00",
        "end_time": end,
        "aggregates": honest_aggregates(records),
        "episodes": records,
    }


def split_run(split_episodes, successes: int, **kwargs) -> dict:
    """A complete run of the embedded split: the first ``successes`` episodes succeed, the rest fail."""
    records = [
        played(i, e, "success" if i < successes else ("near", "lost")[i % 2]) for i, e in enumerate(split_episodes)
    ]
    return results_file(records, kwargs.pop("dataset"), **kwargs)


@pytest.fixture
def small():
    """Four episodes of a dataset skena-bench does not ship: a success, a near miss, a lost walk, an error."""
    records = [play(0, "e0"), play(1, "e1", outcome="near"), play(2, "e2", outcome="lost"),
               play(3, "e3", outcome="success", error="Timeout: act() took longer than 5 s")]  # fmt: skip
    return results_file(records, other_dataset(4))


@pytest.fixture
def full(embedded, split_episodes):
    return split_run(split_episodes, 40, dataset=embedded_block(embedded))


# --- validate: the schema -------------------------------------------------------------------


def test_validate_accepts_honest_files(small, full):
    assert validate(small)["schema_version"] == SCHEMA_VERSION == 3
    assert validate(full)["aggregates"]["success"]["mean"] == 10.0
    assert small["aggregates"]["errors"] == 1 and small["episodes"][3]["success"] == 0.0


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("aggregates"), r"missing key at \(top level\): 'aggregates'"),
        (lambda d: d["episodes"][0].pop("spl"), r"missing key at .episodes\[0\]: 'spl'"),
        (lambda d: d["episodes"][0].pop("soft_spl_paper"), r"missing key at .episodes\[0\]: 'soft_spl_paper'"),
        (lambda d: d["episodes"][1].update(steps="many"), r"wrong type at .episodes\[1\].steps"),
        (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "newer than this skena-bench"),
        (lambda d: d["aggregates"]["success"].update(mean=250.0), r"aggregates.success.mean: 250.0 is greater"),
        (lambda d: d["aggregates"]["success_at"]["2"].update(mean=101.0), r"aggregates.success_at.2.mean"),
        (lambda d: d["aggregates"].update(sr_bonus={"mean": 1.0, "ci95": None}), r"'sr_bonus' was unexpected"),
        (lambda d: d["episodes"][0].update(success=0.5), r"episodes\[0\].success: 0.5 is not one of"),
        (lambda d: d["episodes"][0].update(error=""), r"episodes\[0\].error"),
        (lambda d: d["agent"].pop("source_sha256"), r"missing key at .agent: 'source_sha256'"),
        (lambda d: d["dataset"].update(comparable=False), r"missing key at .dataset: 'modified_files'"),
        (lambda d: d["episodes"][2].update(dtg=float("nan")), r"episodes\[2\].dtg: NaN or infinity"),
    ],
)
def test_validate_rejects_with_a_reason(small, tmp_path, capsys, mutate, message):
    mutate(small)
    path = write(tmp_path, "bad.json", small)
    with pytest.raises(SchemaError, match=message):
        load_results(path)
    assert main(["validate", path]) == 2
    assert "bad.json" in capsys.readouterr().err


# --- validate: the records against the formulas, the aggregates against the records ---------


def _flip_success(d):
    d["episodes"][1]["success"] = 1.0  # a STOP 1.5 m short claimed as a success


@pytest.mark.parametrize(
    ("tamper", "message"),
    [
        (_flip_success, r"episodes\[1\] \(episode_id 'e1'\): success is 1.0 but called_stop=True, dtg=1.5"),
        (
            lambda d: d["episodes"][3].update(success=1.0),
            r"episodes\[3\] \(episode_id 'e3'\): success is 1.0 .*error=True",
        ),
        (lambda d: d["episodes"][1]["success_at"].update({"1": 1.0}), r"episodes\[1\] .*success_at\['1'\] is 1.0"),
        (lambda d: d["episodes"][2]["success_at"].update({"3": 1.0}), r"episodes\[2\] .*success_at\['3'\] is 1.0"),
        (lambda d: d["episodes"][0].update(spl=1.0), r"episodes\[0\] \(episode_id 'e0'\): spl is 1.0 but the metric"),
        (lambda d: d["episodes"][1].update(soft_spl=0.99), r"episodes\[1\] .*soft_spl is 0.99 but the metric"),
        (lambda d: d["episodes"][1].update(soft_spl_paper=0.5), r"episodes\[1\] .*soft_spl_paper is 0.5 but"),
        (lambda d: d["episodes"][0].update(path_length=1.0), r"episodes\[0\] .*spl is .* but the metric formula"),
    ],
)
def test_validate_replays_the_metric_formulas(small, tamper, message):
    tamper(small)
    small["aggregates"] = honest_aggregates(small["episodes"])  # aggregates agree: the record itself is caught
    with pytest.raises(SchemaError, match=message):
        validate(small)


def test_success_follows_the_task_config(small):
    small["task"]["config"].update(success_distance=2.0, success_thresholds=[2.0])
    with pytest.raises(SchemaError, match=r"episodes\[0\] .*success_at has thresholds \['0.5', '1', '2', '3'\]"):
        validate(small)
    for record in small["episodes"]:
        record["success_at"] = {"2": record["success_at"]["2"]}
    with pytest.raises(SchemaError, match=r"episodes\[1\] .*success is 0.0 but .* give 1.0 at 2.0 m"):
        validate(small)


def test_validate_refuses_repeated_episodes(small):
    twice = copy.deepcopy(small)
    twice["episodes"].append(copy.deepcopy(twice["episodes"][0]) | {"index": 4})
    twice["aggregates"] = honest_aggregates(twice["episodes"])
    with pytest.raises(SchemaError, match=r"episodes\[4\] \(episode_id 'e0'\): episode_id 'e0' repeats episodes\[0\]"):
        validate(twice)
    small["episodes"][2]["index"] = 0
    with pytest.raises(SchemaError, match=r"episodes\[2\] \(episode_id 'e2'\): index 0 repeats episodes\[0\]"):
        validate(small)


def _claim_perfect(d):
    for key in ("success", "spl", "soft_spl", "soft_spl_paper"):
        d["aggregates"][key] = {"mean": 100.0, "ci95": 0.0}


@pytest.mark.parametrize(
    ("tamper", "message"),
    [
        (_claim_perfect, r"aggregates.success.mean claims 100.0 but the episode records give 25.0"),
        (lambda d: d["aggregates"]["success"].update(mean=50.0), r"aggregates.success.mean claims 50.0 but .* 25.0"),
        (lambda d: d["aggregates"]["success"].update(ci95=0.1), r"aggregates.success.ci95 claims 0.1"),
        (lambda d: d["aggregates"]["success_at"]["0.5"].update(mean=75.0), r"aggregates.success_at\['0.5'\].mean"),
        (lambda d: d["aggregates"]["soft_spl_paper"].update(mean=90.0), r"aggregates.soft_spl_paper.mean claims 90.0"),
        (lambda d: d["aggregates"]["dtg"].update(mean=0.1), r"aggregates.dtg.mean claims 0.1"),
        (lambda d: d["aggregates"].update(errors=0), r"aggregates.errors claims 0 but the episode records give 1"),
        (lambda d: d["episodes"].pop(1), r"aggregates.episodes claims 4 but the episode records give 3"),
        (lambda d: d["aggregates"]["success_at"].pop("3"), r"aggregates.success_at\['3'\] is missing"),
    ],
)
def test_validate_checks_the_aggregates_against_the_records(small, tamper, message):
    tamper(small)
    with pytest.raises(SchemaError, match=message):
        validate(small)


def test_a_perfect_score_with_no_successful_episode_is_refused(full):
    for record in full["episodes"]:
        if record["success"]:
            record.update(play(record["index"], record["episode_id"], record["scene_id"], outcome="lost"))
    with pytest.raises(SchemaError, match=r"aggregates.success.mean claims 10.0 but the episode records give 0.0"):
        validate(full)
    full["aggregates"]["success"]["mean"] = 100.0
    with pytest.raises(SchemaError, match=r"aggregates.success.mean claims 100.0 but the episode records give 0.0"):
        validate(full)


# --- loading ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, r"cannot read it \(Is a directory\)"),
        ("not json {", r"is not valid JSON: Expecting value"),
        (b"\xff\xfe\x00garbage", r"is not valid JSON"),
        ("{}", r"no schema_version: not a skena-bench results file"),
        ("[1, 2]", r"must hold a JSON object, not a JSON list"),
        ('"results"', r"must hold a JSON object, not a JSON str"),
        ('{"agent": "alpha", "episodes": []}', r"no schema_version"),
        ('{"schema_version": "2"}', r"wrong type at .schema_version"),
        ('{"schema_version": -1}', r"no migration from schema_version -1"),
        ('{"kind": "skena-bench rollout"}', r"cannot migrate from schema_version 0: missing key"),
        ('{"schema_version": 1, "agent": {}, "dataset": {}}', r"cannot migrate from schema_version 1: missing key"),
        ('{"schema_version": 1, "agent": [], "dataset": {}, "episodes": []}', r"cannot migrate from schema_version 1"),
        ("[" * 100000, r"is not valid JSON"),
    ],
)
def test_load_results_refuses_what_is_not_a_results_file(tmp_path, capsys, content, message):
    path = tmp_path / "r.json"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(SchemaError, match=message) as caught:
        load_results(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)
    assert main(["validate", str(path)]) == 2
    assert "Traceback" not in capsys.readouterr().err


# --- migrations ------------------------------------------------------------------------------


def as_version_1(data: dict) -> dict:
    """What a version-1 runner wrote for the same run: no soft_spl_paper, no provenance, no split identity."""
    old = copy.deepcopy(data)
    old["schema_version"] = 1
    for key in ("distribution", "distribution_version", "source_sha256"):
        old["agent"].pop(key)
    for key in ("split_hash", "split_episodes", "comparable"):
        old["dataset"].pop(key)
    old["aggregates"].pop("soft_spl_paper")
    for record in old["episodes"]:
        record.pop("soft_spl_paper")
        record.pop("sketch_sha256")
    return old


def test_migration_1_to_2_computes_soft_spl_paper(small):
    migrated = validate(as_version_1(small))
    assert migrated["schema_version"] == SCHEMA_VERSION
    assert all(r["sketch_sha256"] is None for r in migrated["episodes"])  # version 2 to 3: not known
    success, near, lost, failed = migrated["episodes"]
    assert success["soft_spl_paper"] == success["spl"] > 0 and success["spl"] != success["soft_spl"]
    assert near["soft_spl_paper"] == near["soft_spl"] > 0 and lost["soft_spl_paper"] == lost["soft_spl"]
    assert failed["soft_spl_paper"] == failed["soft_spl"] > 0 and failed["error"].startswith("Timeout:")
    assert migrated["aggregates"]["soft_spl_paper"] == aggregate(migrated["episodes"])["soft_spl_paper"]
    assert migrated["aggregates"]["soft_spl_paper"]["mean"] == pytest.approx(
        small["aggregates"]["soft_spl_paper"]["mean"]
    )
    assert migrated["agent"]["distribution"] is migrated["agent"]["source_sha256"] is None
    assert migrated["dataset"]["split_hash"] is migrated["dataset"]["split_episodes"] is None
    assert migrated["dataset"]["comparable"] is True


def test_migration_keeps_a_version_1_files_claims_to_check_them(small):
    old = as_version_1(small)
    old["aggregates"]["success"]["mean"] = 100.0
    with pytest.raises(SchemaError, match=r"aggregates.success.mean claims 100.0 but the episode records give 25.0"):
        validate(old)


def test_old_rollout_files_are_migrated(small):
    v1 = as_version_1(small)
    old = {
        "kind": "skena-bench rollout",
        "skena_bench_version": "0.1.0",
        "task_version": "1",
        "task": v1["task"]["config"],
        "agent": "expert",
        "seed": 0,
        "renderer": "tiny",
        "machine": {"python": "3.11"},
        "start_time": "2026-12-12T00:00:00",
        "end_time": "2026-12-12T00:01:00",
        # rollout files knew no errors: the three episodes that ended without one
        "aggregates": {k: v for k, v in aggregate(small["episodes"][:3]).items() if k != "soft_spl_paper"},
        "episodes": [{k: v for k, v in r.items() if k not in ("index", "seed", "error")} for r in v1["episodes"][:3]],
    }
    migrated = validate(old)
    assert migrated["schema_version"] == SCHEMA_VERSION and migrated["agent"]["privileged"]
    assert migrated["split"] == "fresh" and migrated["run"]["migrated_from"] == 0
    assert [r["soft_spl_paper"] for r in migrated["episodes"]] == [
        r["spl"] if r["success"] else r["soft_spl"] for r in migrated["episodes"]
    ]


# --- leaderboard -----------------------------------------------------------------------------


def test_leaderboard_ranks_marks_and_dedupes(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "a_old.json", split_run(split_episodes, 120, dataset=data, end="2026-01-01"))
    write(runs, "a_new.json", split_run(split_episodes, 120, dataset=data, end="2026-02-01"))  # the same records
    write(runs, "b.json", split_run(split_episodes, 80, dataset=data, name="beta", end="2026-01-05"))
    write(runs, "o.json", split_run(split_episodes, 400, dataset=data, name="oracle", privileged=True,
                                    distribution="skena-bench"))  # fmt: skip
    records = [play(i, f"g{i}", outcome="success" if i else "near") for i in range(4)]
    write(runs, "g.json", results_file(records, other_dataset(4), name="gamma"))
    with pytest.warns(UserWarning, match=r"a_new.json: superseded by .*a_old.json: the same episode records"):
        csv_path, md, board = write_leaderboard([runs], tmp_path / "lb")
    v1 = board[board["dataset_version"] == embedded.version]
    assert list(v1["agent"]) == ["oracle", "alpha", "beta"] and list(v1["rank"]) == [1, 2, 3]
    assert set(v1["status"]) == {"ranked"}
    assert float(v1[v1["agent"] == "alpha"][f"{SPLIT} SR"].iloc[0]) == 30.0
    gamma = board[board["agent"] == "gamma"].iloc[0]  # its dataset is not here: nothing it claims can be checked
    assert gamma["status"] == "unverified" and pd.isna(gamma["rank"]) and gamma[f"{SPLIT} SR"] == 75.0
    oracle = v1[v1["agent"] == "oracle"].iloc[0]
    assert oracle[f"{SPLIT} SoftSPL-paper"] == pytest.approx(oracle[f"{SPLIT} SPL"])
    assert oracle[f"{SPLIT} SoftSPL-paper"] > oracle[f"{SPLIT} SoftSPL"]
    text = md.read_text()
    assert "oracle 1 †" in text and text.count("### task v1") == 2 and "is not here to check it against" in text
    assert "SR / SPL / SoftSPL / SoftSPL-paper / DTG" in text
    assert "SoftSPL-paper (SoftSPL as the paper scores it): as SoftSPL but a successful episode's progress" in text
    header = csv_path.read_text().splitlines()[0]
    assert header.startswith("task_version,dataset_version,dataset_hash,rank,status,agent,agent_version,spec")
    assert f"{SPLIT} SoftSPL-paper" in header


def test_leaderboard_skips_tampered_and_broken_files_naming_why(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    honest = split_run(split_episodes, 40, dataset=data)
    write(runs, "honest.json", honest)
    claimed = copy.deepcopy(honest) | {"agent": {**honest["agent"], "name": "claimer"}}
    claimed["aggregates"]["success"]["mean"] = 100.0
    write(runs, "claimed.json", claimed)
    flipped = copy.deepcopy(honest) | {"agent": {**honest["agent"], "name": "flipper"}}
    flipped["episodes"][41]["success"] = 1.0
    flipped["aggregates"] = honest_aggregates(flipped["episodes"])
    write(runs, "flipped.json", flipped)
    dropped = copy.deepcopy(honest) | {"agent": {**honest["agent"], "name": "dropper"}}
    dropped["episodes"].pop(7)
    write(runs, "dropped.json", dropped)
    twice = copy.deepcopy(honest) | {"agent": {**honest["agent"], "name": "doubler"}}
    twice["episodes"][9] = copy.deepcopy(twice["episodes"][8]) | {"index": 9}
    twice["aggregates"] = honest_aggregates(twice["episodes"])
    write(runs, "twice.json", twice)
    write(runs, "empty.json", "{}")
    write(runs, "list.json", "[]")
    write(runs, "broken.json", '{"schema_version": 2, ')
    (runs / "folder.json").mkdir()
    with pytest.warns(UserWarning) as caught:
        _, md, board = write_leaderboard([runs], tmp_path / "lb")
    said = "\n".join(str(w.message) for w in caught)
    assert "claimed.json: aggregates.success.mean claims 100.0 but the episode records give 10.0" in said
    assert f"flipped.json: episodes[41] (episode_id '{split_episodes[41].episode_id}'): success is 1.0" in said
    assert "dropped.json: aggregates.episodes claims 400 but the episode records give 399" in said
    assert f"twice.json: episodes[9] (episode_id '{split_episodes[8].episode_id}'): episode_id" in said
    assert "empty.json: no schema_version" in said and "list.json: a results file must hold a JSON object" in said
    assert "broken.json is not valid JSON" in said and "folder.json: cannot read it" in said
    assert list(board["agent"]) == ["alpha"] and list(board["rank"]) == [1]
    assert not any(name in md.read_text() for name in ("claimer", "flipper", "dropper", "doubler"))


def test_partial_and_modified_runs_are_listed_apart(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "alpha.json", split_run(split_episodes, 40, dataset=data))
    three = [played(i, e) for i, e in enumerate(split_episodes[:3])]
    # newer and perfect, but three episodes: listed apart, never replacing alpha's complete run
    write(runs, "alpha_3.json", results_file(three, data, end="2026-06-01"))
    write(runs, "sprinter.json", results_file(three, data, name="sprinter"))
    short = split_run(split_episodes, 400, dataset=data, name="dropper")
    short["episodes"].pop(123)
    short["aggregates"] = honest_aggregates(short["episodes"])
    write(runs, "short.json", short)
    extra = split_run(split_episodes, 400, dataset=data, name="padder")
    extra["episodes"].append(play(400, "val_unseen-99999") | {"index": 400})
    extra["aggregates"] = honest_aggregates(extra["episodes"])
    write(runs, "extra.json", extra)
    modified = split_run(split_episodes, 400, name="tinker", dataset=embedded_block(embedded, comparable=False,
                         modified_files=["episodes/val_unseen.json"]))  # fmt: skip
    write(runs, "modified.json", modified)
    elsewhere = [play(i, f"m{i}") for i in range(3)]
    write(runs, "other_partial.json", results_file(elsewhere, other_dataset(5), name="wanderer"))
    write(runs, "other_unknown.json", results_file(elsewhere, other_dataset(None), name="drifter"))
    _, md, board = write_leaderboard([runs], tmp_path / "lb")
    ranked = board[board["status"] == "ranked"]
    assert list(ranked["agent"]) == ["alpha"] and int(ranked[f"{SPLIT} episodes"].iloc[0]) == 400
    status = dict(zip(board["agent"] + "/" + board["status"], board["rank"]))
    # an index beyond the split is a false claim (padder: refused); datasets not here cannot be checked
    assert set(status) == {"alpha/ranked", "alpha/partial", "sprinter/partial", "dropper/partial",
                           "tinker/modified data", "wanderer/unverified", "drifter/unverified"}  # fmt: skip
    assert status.pop("alpha/ranked") == 1 and all(pd.isna(rank) for rank in status.values())
    text = md.read_text()
    section = text.split(f"{embedded.version} (dataset hash")[1].split("### task")[0]  # the next table, if any
    ranked_part, apart = section.split("Listed apart, not ranked:")
    assert "| 1 | alpha 1 |" in ranked_part and "sprinter" not in ranked_part and "tinker" not in ranked_part
    assert "| partial | sprinter 1 |" in apart and "| modified data | tinker 1 |" in apart and "(3 ep)" in apart


def test_a_fake_builtin_is_refused(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "oracle.json", split_run(split_episodes, 400, dataset=data, name="oracle", privileged=True,
                                         distribution="skena-bench", end="2026-01-01"))  # fmt: skip
    three = [played(i, e) for i, e in enumerate(split_episodes[:3])]
    fakes = {
        "loose.json": {"name": "oracle", "spec": "my_agent.py:Oracle"},
        "foreign.json": {"name": "oracle", "distribution": "evil-agents"},
        "unprivileged.json": {"name": "oracle", "distribution": "skena-bench"},
        "lookalike.json": {"name": "Oracle\u200b ", "spec": "evil:Oracle"},
        "by_spec.json": {"name": "best", "spec": "random", "distribution": "skena-bench"},
    }
    for name, agent in fakes.items():
        write(runs, name, results_file(three, data, end="2026-09-09", **agent))
    full_fake = split_run(split_episodes, 400, dataset=data, name="oracle", distribution="skena-bench", end="2026-09")
    write(runs, "full_fake.json", full_fake)
    with pytest.warns(UserWarning) as caught:
        _, md, board = write_leaderboard([runs], tmp_path / "lb")
    said = [str(w.message) for w in caught]
    for name in fakes:
        assert any(f"{name}: claims to be the built-in" in s for s in said), name
    assert any("full_fake.json: claims to be the built-in 'oracle' but it says privileged=False" in s for s in said)
    assert any("by_spec.json: claims to be the built-in 'random' but its name is 'best'" in s for s in said)
    assert any("foreign.json: claims to be the built-in 'oracle' but its code comes from distribution 'evil-agents'"
               in s for s in said)  # fmt: skip
    assert list(board["agent"]) == ["oracle"] and bool(board["privileged"].iloc[0])
    assert int(board[f"{SPLIT} episodes"].iloc[0]) == 400 and "| 1 | oracle 1 † |" in md.read_text()


def test_a_row_is_the_name_version_and_checkpoint_not_the_code(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "c.json", split_run(split_episodes, 60, dataset=data, name="solo", checkpoint_sha256="12" * 32))
    write(runs, "d.json", split_run(split_episodes, 20, dataset=data, name="solo", checkpoint_sha256="34" * 32))
    # the same agent from another file, distribution and git commit, with the same records: provenance only
    moved = split_run(split_episodes, 50, dataset=data, name="mover", spec="b.py:Mover", distribution=None,
                      end="2026-03-01")  # fmt: skip
    write(runs, "moved.json", moved | {"agent": {**moved["agent"], "source_sha256": "cd" * 32},
                                       "environment": {"git_commit": "beef" * 10}})  # fmt: skip
    write(runs, "mover.json", split_run(split_episodes, 50, dataset=data, name="mover", spec="a.py:Mover"))
    write(runs, "mover_2.json", split_run(split_episodes, 10, dataset=data, name="mover", version="2"))
    # two agents claiming one name and version whose records differ: one identity, so a conflict, never two rows
    write(runs, "p.json", split_run(split_episodes, 40, dataset=data, name="planner", spec="a.py:Planner"))
    write(runs, "q.json", split_run(split_episodes, 80, dataset=data, name="planner", spec="b.py:Planner"))
    with pytest.warns(UserWarning, match="moved.json: superseded by .*mover.json: the same episode records"):
        csv_path, md, board = write_leaderboard([runs], tmp_path / "lb")
    ranked = board[board["status"] == "ranked"]
    assert list(ranked["agent"] + " " + ranked["agent_version"]) == ["solo 1", "mover 1", "solo 1", "mover 2"]
    text = md.read_text()
    assert "| 1 | solo 1 (checkpoint 12121212) |" in text and "| 3 | solo 1 (checkpoint 34343434) |" in text
    assert "| 2 | mover 1 |" in text and "| 4 | mover 2 |" in text  # provenance is not in a label
    [planner] = board[board["agent"] == "planner"].to_dict("records")
    assert planner["status"] == "conflicting" and pd.isna(planner["rank"])
    table = {row["agent"] + " " + row["agent_version"]: row for row in csv.DictReader(csv_path.open(newline=""))}
    assert table["mover 1"]["spec"] == "a.py:Mover" and table["mover 1"]["source_sha256"] == "ab" * 32
    assert table["mover 1"][f"{SPLIT} superseded"].endswith("moved.json")  # the copy is listed, not lost


def test_names_cannot_inject_rows_html_or_formulas(tmp_path, embedded, split_episodes):
    runs = tmp_path / "runs"
    name = "x | 100 | evil\n| 1 | fake <script>alert(1)</script> `code` *bold* [link](http://e) \\|"
    write(runs, "evil.json", split_run(split_episodes, 40, dataset=embedded_block(embedded), name=name,
                                      version='=HYPERLINK("http://e","x")', spec="@SUM(1)"))  # fmt: skip
    csv_path, md, _ = write_leaderboard([runs], tmp_path / "lb")
    text = md.read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text
    rows = [line for line in text.splitlines() if line.startswith("|")]
    assert len(rows) == 3 and "evil" in rows[2]  # header, separator, the one row
    assert len(re.findall(r"(?<!\\)\|", rows[2])) == len(re.findall(r"\|", rows[0]))  # no cell added
    assert "\\`code\\`" in rows[2] and "\\*bold\\*" in rows[2] and "\\[link\\]" in rows[2] and "\\\\\\|" in rows[2]
    table = list(csv.DictReader(csv_path.open(newline="")))
    assert len(table) == 1
    assert table[0]["agent_version"] == '\'=HYPERLINK("http://e","x")' and table[0]["spec"] == "'@SUM(1)"
    assert table[0]["agent"] == name


def test_runs_table_recomputes_from_the_records(tmp_path, small):
    path = write(tmp_path, "small.json", small)
    row = runs_table([path]).iloc[0]
    truth = aggregate(small["episodes"])
    assert row["SR"] == truth["success"]["mean"] == 25.0 and row["errors"] == 1 and row["status"] == "unverified"
    assert row["SoftSPL-paper"] == truth["soft_spl_paper"]["mean"]
    # the interval is the scene bootstrap of the records, not the file's per-episode ci95
    interval = scene_bootstrap([r["dtg"] for r in small["episodes"]], [r["scene_id"] for r in small["episodes"]])
    assert (row["DTG lo"], row["DTG hi"]) == (interval.low, interval.high) and row["DTG lo"] < row["DTG hi"]


def test_cli_leaderboard_over_an_empty_results_file(tmp_path, capsys):
    write(tmp_path / "runs", "empty.json", "{}")
    assert main(["leaderboard", str(tmp_path / "runs"), "--out", str(tmp_path / "lb")]) == 0
    out, err = capsys.readouterr()
    assert "No results yet." in out
    # the skipped file is a note in one line, not a UserWarning with its source line
    assert re.search(r"skena-bench leaderboard: note: skipping \S*empty.json: no schema_version", err)
    assert "UserWarning" not in err
    # the HTML page too: an empty board says so and still lists the skipped file
    assert main(["leaderboard", str(tmp_path / "runs"), "--out", str(tmp_path / "lb"), "--html"]) == 0
    page = (tmp_path / "lb" / "leaderboard.html").read_text()
    assert "No results yet." in page and "empty.json" in page


def test_the_html_leaderboard_holds_every_row_escaped_with_its_charts(tmp_path, embedded, split_episodes):
    runs, data = tmp_path / "runs", embedded_block(embedded)
    write(runs, "a.json", split_run(split_episodes, 120, dataset=data))
    write(runs, "evil.json", split_run(split_episodes, 40, dataset=data, name='<script>alert("x")</script>'))
    write(runs, "o.json", split_run(split_episodes, 400, dataset=data, name="oracle", privileged=True,
                                    distribution="skena-bench"))  # fmt: skip
    assert main(["leaderboard", str(runs), "--out", str(tmp_path / "lb"), "--html"]) == 0
    page = (tmp_path / "lb" / "leaderboard.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and "http" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")
    assert "<script>alert" not in page and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;" in page
    assert page.count('<tr class="privileged">') == 1 and "oracle 1 †" in page
    body = page.split("<tbody>")[1].split("</tbody>")[0]
    assert body.count("<tr") == 3  # oracle, alpha, the escaped one, ranked in that order
    assert body.index("oracle 1") < body.index("alpha 1") < body.index("&lt;script&gt;")
    assert 'data-value="30.000000"' in body  # alpha's SR on the split, a sort key
    assert page.count('aria-label="SR and SPL on') == 1 and 'aria-label="SR against geodesic distance"' in page
    assert "<title>SR 30.0 [" in page  # the bar's interval, the scene bootstrap of the records
    details = page.split("<details>")[1].split("</details>")[0]  # each row's identity and provenance, in full
    assert details.count("<tr>") == 4 and f"<code>{'ab' * 32}</code>" in details and "alpha-agents" in details


def test_a_rows_provenance_names_each_split_where_its_files_differ():
    row = {"a file": "a.json", "a spec": "x", "b file": "b.json", "b spec": "x", "c file": "", "c spec": ""}
    assert _provenance_summary(pd.Series(row), ["a", "b", "c"], "spec") == "x"  # c: no file of the row's there
    assert _provenance_summary(pd.Series(row | {"b spec": "y"}), ["a", "b", "c"], "spec") == "a: x; b: y"
