"""SoR-procedural: a tiny build made in the test, and the embedded default dataset."""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from skena_bench.cli import main
from skena_bench.core import sha256_file
from skena_bench.dataset import store
from skena_bench.dataset.build import build_dataset
from skena_bench.dataset.generate import DatasetConfig, generate_episode
from skena_bench.dataset.manifest import Manifest, dataset_hash
from skena_bench.dataset.sampling import EpisodeConstraints
from skena_bench.dataset.splits import SPLITS, VAL_SPLITS
from skena_bench.dataset.store import EMBEDDED_ROOT, Dataset, DatasetError
from skena_bench.dataset.strata import D0Strata
from skena_bench.env import SkeNaEnv
from skena_bench.sketch.pipeline import SketchConfig

TINY = DatasetConfig.with_scene_count(3, val_episodes=3)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Dataset:
    root = tmp_path_factory.mktemp("ds") / "tiny"
    build_dataset(root, TINY, materialise_train=3, progress=False)
    return Dataset(root)


@pytest.fixture(scope="module")
def embedded() -> Dataset:
    return Dataset()


def test_build_is_reproducible(tiny, tmp_path):
    again = Dataset(build_dataset(tmp_path / "again", TINY, materialise_train=3, progress=False).parent)
    assert again.manifest.files == tiny.manifest.files
    assert again.hash == tiny.hash


def test_build_refuses_to_overwrite(tiny):
    with pytest.raises(FileExistsError, match="overwrite"):
        build_dataset(tiny.root, TINY, progress=False)


def test_verify_names_the_corrupted_file(tiny, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(tiny.root, root)
    assert len(Dataset(root).verify()) == len(tiny.manifest.files)
    victim = root / "sketches" / "val_unseen_high" / "00001.png"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="val_unseen_high/00001.png"):
        Dataset(root).verify()
    victim.unlink()
    with pytest.raises(DatasetError, match="missing file .*00001.png"):
        Dataset(root).verify()


def test_newer_dataset_version_is_refused(tiny, tmp_path):
    root = tmp_path / "newer"
    shutil.copytree(tiny.root, root)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["version"] = "99"
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="version 99"):
        Dataset(root)
    with pytest.raises(DatasetError, match="no dataset"):
        Dataset(tmp_path / "nowhere")


def test_tiny_splits_and_episodes(tiny):
    assert tiny.split_names() == list(SPLITS)
    assert len(tiny.split("train").episodes) == 3
    for name in VAL_SPLITS:
        eps = tiny.split(name).episodes
        assert len(eps) == 3 and all(e.split == name for e in eps)
    with pytest.raises(ValueError, match="Did you mean 'val_seen_low'"):
        tiny.split("val_seen_lo")


def test_check_split_of_a_materialised_train_split(tiny):
    check = tiny.check_split("train")
    assert check.modified == () and check.episodes == 3
    assert check.split_hash != tiny.check_split("val_seen_low").split_hash


def test_train_episodes_are_deterministic_and_not_val(tiny):
    a = generate_episode(TINY, "train", 7)
    b = generate_episode(TINY, "train", 7)
    assert a == b
    val = {(e.start_position, e.goal_position) for e in tiny.split("val_seen_low").episodes}
    train = [generate_episode(TINY, "train", i) for i in range(10)]
    assert not val & {(e.start_position, e.goal_position) for e in train}


# --- the manifest ---------------------------------------------------------------------------


@pytest.mark.parametrize("root", [EMBEDDED_ROOT, None], ids=["embedded", "tiny"])
def test_manifest_round_trip_is_byte_identical(root, tiny):
    raw = ((root or tiny.root) / "manifest.json").read_bytes()
    manifest = Manifest.from_bytes(raw)
    assert manifest.to_bytes() == raw
    assert manifest.dataset_hash == dataset_hash(manifest.files, manifest.scenes)
    assert isinstance(manifest.config.constraints, EpisodeConstraints)
    assert isinstance(manifest.config.sketch, SketchConfig)
    if root is None:
        assert manifest.config == TINY  # the full build config, nested dataclasses and tuples included


def _edited(raw: bytes, edit) -> bytes:
    data = json.loads(raw)
    edit(data)
    return json.dumps(data).encode()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.pop("task_version"), "key 'task_version' is missing"),
        (lambda m: m["config"]["constraints"].pop("min_rooms"), "key 'config.constraints.min_rooms' is missing"),
        (lambda m: m["config"].update(max_redraws="20"), "key 'config.max_redraws' is str .*expected an integer"),
        (
            lambda m: m["config"]["sketch"]["strokes"].update(wobble=[0.1]),
            "key 'config.sketch.strokes.wobble' is list .*a list of 2",
        ),
        (lambda m: m["splits"]["train"].update(materialised=1), "key 'splits.train.materialised' is int"),
        (lambda m: m["scenes"]["proc-00003"].update(group="maybe"), "key 'scenes.proc-00003.group' is 'maybe'"),
        (lambda m: m["files"].update({"x.png": 7}), "key 'files.x.png' is int"),
        (lambda m: m.update(colour="red"), "key 'colour' is not a field of Manifest"),
        (lambda m: m["splits"].update(test=m["splits"]["train"]), "key 'splits.test' is not a split"),
        (lambda m: m["config"].update(unseen_scenes=[0]), "key 'config' is not a valid DatasetConfig: .*both seen"),
    ],
)
def test_a_bad_manifest_is_refused_naming_the_key(edit, message):
    raw = (EMBEDDED_ROOT / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match=f"bad.json: {message}"):
        Manifest.from_bytes(_edited(raw, edit), "bad.json")


def test_on_demand_train_episodes_follow_the_full_build_config(tmp_path):
    """A build with non-default constraints and sketch settings: train episode i is the same either way."""
    config = dataclasses.replace(
        TINY,
        val_episodes=1,
        seed=5,
        constraints=EpisodeConstraints(min_geodesic=3.0, max_geodesic=9.0, min_rooms=3, min_ratio=1.2),
        sketch=SketchConfig(max_attempts=4),
        max_redraws=7,
        d0_strata=D0Strata(edges=(3.0, 6.0, 9.0), weights=(1.0, 2.0)),
    )
    stored = Dataset(build_dataset(tmp_path / "stored", config, materialise_train=4, progress=False).parent)
    on_demand = Dataset(build_dataset(tmp_path / "on-demand", config, progress=False).parent)
    assert on_demand.manifest.config == config and not on_demand.manifest.splits["train"].materialised
    for i in range(4):
        episode = on_demand.train_episode(i)
        assert episode.to_dict() == stored.train_episode(i).to_dict()
        assert 3.0 <= episode.geodesic_distance <= 9.0 and len(set(episode.rooms)) >= 3
        assert episode != generate_episode(DatasetConfig(seed=5, seen_scenes=config.seen_scenes,
                                                         unseen_scenes=config.unseen_scenes), "train", i)  # fmt: skip
    with pytest.raises(ValueError, match="outside 0..3"):
        stored.train_episode(4)
    assert stored.verify(deep=True) and on_demand.verify(deep=True)


def test_deep_verify_names_a_broken_episode(tiny, tmp_path, capsys):
    root = tmp_path / "broken"
    shutil.copytree(tiny.root, root)
    path = root / "episodes" / "val_unseen.json"
    records = json.loads(path.read_text())
    records[1]["geodesic_distance"] += 0.5
    path.write_text(json.dumps(records, indent=1, sort_keys=True) + "\n")
    manifest = Dataset(root).manifest  # re-checksummed, so only the deep check can tell
    files = {**manifest.files, "episodes/val_unseen.json": sha256_file(path)}
    fixed = dataclasses.replace(manifest, files=files, dataset_hash=dataset_hash(files, manifest.scenes))
    (root / "manifest.json").write_bytes(fixed.to_bytes())
    assert Dataset(root).verify()
    with pytest.raises(DatasetError, match=r"1 of 9 stored episodes .* val_unseen-00001: stored geodesic distance"):
        Dataset(root).verify(deep=True)
    assert main(["dataset", "verify", "--deep", "--data", str(root)]) == 2
    assert "val_unseen-00001" in capsys.readouterr().err
    assert main(["dataset", "verify", "--deep", "--data", str(tiny.root)]) == 0
    assert "9 stored episodes keep every episode rule" in capsys.readouterr().out


# --- the embedded default -------------------------------------------------------------------


def test_embedded_dataset_verifies(embedded):
    assert embedded.root == EMBEDDED_ROOT
    assert len(embedded.verify()) == 4 * 400 + 2
    for name in VAL_SPLITS:
        assert len(embedded.split(name)) == 400
    assert embedded.manifest.splits["train"].episodes >= 10_000


def test_embedded_scene_partition(embedded):
    scenes = embedded.manifest.scenes
    assert sum(s.group == "seen" for s in scenes.values()) == 60
    assert sum(s.group == "unseen" for s in scenes.values()) == 30
    seen = {k for k, s in scenes.items() if s.group == "seen"}
    unseen = set(scenes) - seen
    assert {e.scene_id for e in embedded.split("val_seen_low").episodes} <= seen
    assert {e.scene_id for e in embedded.split("val_unseen_low").episodes} <= unseen
    assert embedded.manifest.config == DatasetConfig()
    train = [embedded.train_episode(i) for i in range(0, 600, 37)]
    assert {e.scene_id for e in train} <= seen


def test_embedded_scenes_regenerate_bit_exactly(embedded):
    for scene_id in embedded.manifest.scenes:
        embedded.scene(scene_id)  # raises DatasetError on a hash mismatch


def test_low_and_high_share_episodes_and_rooms(embedded):
    for group in ("val_seen", "val_unseen"):
        low, high = embedded.split(f"{group}_low").episodes, embedded.split(f"{group}_high").episodes
        assert [e.episode_id for e in low] == [e.episode_id for e in high]
        assert all(a.info["room_ids"] == b.info["room_ids"] for a, b in zip(low, high))
        assert all(a.info["sketch_file"] != b.info["sketch_file"] for a, b in zip(low, high))


def test_high_sketches_are_not_one_template(embedded):
    view = embedded.split("val_unseen_high")
    eps = view.episodes[:12]
    digests = {sha256_file(embedded.root / e.info["sketch_file"]) for e in eps}
    assert len(digests) == len(eps)
    strokes = [e.info["strokes"] for e in view.episodes]
    assert len(set(strokes)) > 10
    image = view.sketch_image(eps[0])
    assert image.shape == (256, 256, 3) and image.dtype == np.uint8


def test_env_iterates_a_split_in_order(embedded):
    env = SkeNaEnv(split="val_unseen_high", resolution=32)
    view = embedded.split("val_unseen_high")
    for k in range(3):
        obs, info = env.reset()
        ep = view.episodes[k]
        assert info["episode_id"] == ep.episode_id
        assert np.array_equal(obs["sketch"], view.sketch_image(ep))
        assert obs["sketch_start"] == pytest.approx(ep.info["sketch_start"], abs=1e-6)
    obs, info = env.reset(options={"episode_index": 0})
    assert info["episode_id"] == view.episodes[0].episode_id
    with pytest.raises(ValueError, match="episode_index"):
        env.reset(options={"episode_index": 400})


def test_env_train_split_on_demand():
    env = SkeNaEnv(split="train", resolution=32, sketch_style="high")
    obs, info = env.reset(seed=3)
    again = SkeNaEnv(split="train", resolution=32, sketch_style="high")
    obs2, info2 = again.reset(seed=3)
    assert info["episode_id"] == info2["episode_id"] and info["episode_id"].startswith("train-")
    assert np.array_equal(obs["sketch"], obs2["sketch"])


def test_more_rooms_more_strokes_across_the_dataset(embedded):
    from scipy.stats import spearmanr

    eps = embedded.split("val_seen_high").episodes + embedded.split("val_unseen_high").episodes
    rho = spearmanr([len(set(e.info["room_ids"])) for e in eps], [e.info["strokes"] for e in eps])[0]
    assert rho > 0.5


def test_a_sample_of_val_episodes_keeps_the_rules_with_an_empty_and_a_warm_cache(embedded, tmp_path, monkeypatch):
    """What `skena-bench dataset verify --deep` checks for all 800 (start/goal, d0 on the env's grid, expert)."""
    monkeypatch.setenv("SKENA_BENCH_CACHE", str(tmp_path))
    sample = [ep for name in ("val_seen_low", "val_unseen_low") for ep in embedded.split(name).episodes[::20]]
    assert len(sample) == 40
    assert Dataset().episode_problems(sample) == []  # scenes generated
    assert len({ep.scene_id for ep in sample}) == len(list((tmp_path / "scenes").glob("*.json.gz")))
    assert Dataset().episode_problems(sample) == []  # scenes loaded from the cache
    assert len(embedded.stored_episodes()) == 800


@pytest.fixture
def embedded_copy(tmp_path) -> Path:
    root = tmp_path / "copy"
    shutil.copytree(EMBEDDED_ROOT, root)
    return root


def test_check_split_of_a_pristine_copy(embedded, embedded_copy):
    shipped, copy = embedded.check_split("val_seen_low"), Dataset(embedded_copy).check_split("val_seen_low")
    assert shipped.modified == () and copy.modified == ()
    assert copy.split_hash == shipped.split_hash and copy.episodes == 400
    assert Dataset(embedded_copy).check_split("val_seen_high").split_hash != copy.split_hash
    train = embedded.check_split("train")
    assert train.modified == () and train.episodes == embedded.manifest.splits["train"].episodes


def test_check_split_names_an_edited_episode_list(embedded, embedded_copy):
    path = embedded_copy / "episodes" / "val_seen.json"
    records = json.loads(path.read_text())
    start = records[5]["start_position"]
    records[5]["goal_position"] = [start[0] + 0.1, start[1]]
    path.write_text(json.dumps(records, indent=1, sort_keys=True) + "\n")
    dataset = Dataset(embedded_copy)
    check = dataset.check_split("val_seen_low")
    assert check.modified == ("episodes/val_seen.json",)
    assert check.split_hash != embedded.check_split("val_seen_low").split_hash
    assert dataset.check_split("val_unseen_low").modified == ()


def test_check_split_lists_a_deleted_sketch_and_a_bad_manifest(embedded, embedded_copy, monkeypatch):
    (embedded_copy / "sketches" / "val_unseen_high" / "00042.png").unlink()
    dataset = Dataset(embedded_copy)
    assert dataset.check_split("val_unseen_high").modified == ("sketches/val_unseen_high/00042.png",)
    assert dataset.check_split("val_unseen_low").modified == ()
    with pytest.raises(DatasetError, match="Did you mean 'val_seen_low'"):
        dataset.check_split("val_seen_lo")

    manifest = json.loads((embedded_copy / "manifest.json").read_text())
    manifest["dataset_hash"] = "0" * 64
    (embedded_copy / "manifest.json").write_text(json.dumps(manifest))
    assert Dataset(embedded_copy).check_split("val_seen_low").modified == ("manifest.json",)
    monkeypatch.setitem(store.EMBEDDED_MANIFESTS_SHA256, store.EMBEDDED_VERSION, "0" * 64)
    assert embedded.check_split("val_seen_low").modified == ("manifest.json",)
