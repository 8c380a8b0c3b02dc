"""Expert demonstrations on disk: deterministic shards, resume, checksums, the loader, the labels."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skena_bench.cli import main
from skena_bench.demos.collect import collect_demos
from skena_bench.demos.config import DemoConfig
from skena_bench.demos.store import DemoDataError, DemoDataset
from skena_bench.errors import RunError

SETTINGS = ["--episodes", "4", "--shard-episodes", "2", "--resolution", "32", "--sketch-size", "64"]


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path, with its bytes."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> Path:
    """4 train episodes in 2 shards, collected in this process through the command line."""
    out = tmp_path_factory.mktemp("demos") / "train"
    assert main(["demos", "collect", *SETTINGS, "--out", str(out), "--quiet"]) == 0
    return out


def config(out: Path, **changes) -> DemoConfig:
    return DemoConfig(out=str(out), episodes=4, shard_episodes=2, resolution=32, sketch_size=64, **changes)


def test_each_demos_command_has_help_with_an_example(capsys):
    for command in ("collect", "verify"):
        with pytest.raises(SystemExit) as exit_:
            main(["demos", command, "--help"])
        assert exit_.value.code == 0 and f"example: skena-bench demos {command}" in capsys.readouterr().out


def test_the_command_writes_an_index_of_checksummed_shards(collected, capsys):
    index = json.loads((collected / "index.json").read_text())
    assert index["format"] == "skena-demos" and index["complete"]
    assert [s["episode_range"] for s in index["shards"]] == [[0, 2], [2, 4]]
    assert index["settings"]["resolution"] == 32 and len(index["settings"]["dataset_hash"]) == 64
    assert index["totals"]["transitions"] == sum(s["transitions"] for s in index["shards"]) > 0
    assert not list(collected.glob(".*tmp*")) and not (collected / "index.json.lock").exists()
    assert main(["demos", "verify", str(collected)]) == 0
    assert f"2 shards, {index['totals']['transitions']} transitions match" in capsys.readouterr().out


def test_two_collections_are_byte_identical_whatever_the_workers(collected, tmp_path):
    again = collect_demos(config(tmp_path / "again", workers=2), progress=False)
    assert again.transitions_collected == json.loads((collected / "index.json").read_text())["totals"]["transitions"]
    assert tree(tmp_path / "again") == tree(collected)


def test_a_resumed_collection_keeps_finished_shards_and_redoes_the_lost_ones(collected, tmp_path):
    out = tmp_path / "killed"
    shutil.copytree(collected, out)
    index = json.loads((out / "index.json").read_text())
    lost = index["shards"][1]
    # killed after shard 0 was renamed into place but before the index listed it, and while writing shard 1
    index["shards"] = []
    (out / "index.json").write_text(json.dumps(index))
    shutil.rmtree(out / "shard-00001")
    (out / ".shard-00001.tmp-999").mkdir()
    (out / ".shard-00001.tmp-999" / "depth.npy").write_bytes(b"half a file")
    with pytest.raises(RunError, match="--resume"):
        collect_demos(config(out), progress=False)
    with pytest.raises(RunError, match="seed: 0 then, 1 now"):
        collect_demos(config(out, seed=1, resume=True), progress=False)
    done = collect_demos(config(out, resume=True), progress=False)
    assert done.transitions_collected == lost["transitions"]
    assert tree(out) == tree(collected)


def test_a_flipped_byte_is_caught_and_names_the_file(collected, tmp_path, capsys):
    out = tmp_path / "corrupt"
    shutil.copytree(collected, out)
    depth = out / "shard-00001" / "depth.npy"
    data = bytearray(depth.read_bytes())
    data[-7] ^= 0x01
    depth.write_bytes(bytes(data))
    with pytest.raises(DemoDataError, match=r"shard-00001/depth\.npy does not match its sha256"):
        DemoDataset(out).verify()
    assert main(["demos", "verify", str(out)]) == 2
    assert "shard-00001/depth.npy does not match its sha256" in capsys.readouterr().err
    with pytest.raises(DemoDataError, match=r"shard-00001/depth\.npy"):
        collect_demos(config(out, resume=True), progress=False)


def test_a_missing_shard_file_is_named(collected, tmp_path):
    out = tmp_path / "missing"
    shutil.copytree(collected, out)
    (out / "shard-00000" / "goal.npy").unlink()
    demos = DemoDataset(out)
    with pytest.raises(DemoDataError, match=r"shard-00000/goal\.npy is missing"):
        demos.numpy_batch([0])
    shutil.rmtree(out / "shard-00001")
    with pytest.raises(DemoDataError, match=r"shard-00001/meta\.json is missing"):
        DemoDataset(out)


def test_loader_batches_are_torch_ready(collected):
    torch = pytest.importorskip("torch")
    demos = DemoDataset(collected, verify=True)
    n = len(demos)
    batch = demos[[0, n - 1, 3, 1]]
    shapes = {k: (tuple(v.shape), v.dtype) for k, v in batch.items()}
    assert shapes == {
        "depth": ((4, 1, 32, 32), torch.float32),
        "pose": ((4, 3), torch.float32),
        "action": ((4,), torch.int64),
        "expert_action": ((4,), torch.int64),
        "goal": ((4, 2), torch.float32),
        "distance": ((4,), torch.float32),
        "sketch": ((4, 3, 64, 64), torch.uint8),
        "sketch_start": ((4, 2), torch.float32),
        "sketch_goal": ((4, 2), torch.float32),
        "sketch_heading": ((4, 1), torch.float32),
        "episode_index": ((4,), torch.int64),
        "step": ((4,), torch.int64),
    }
    assert float(batch["depth"].min()) >= 0.5 and float(batch["depth"].max()) <= 5.0
    assert batch["episode_index"].tolist()[:2] == [0, 3] and batch["step"][0] == 0
    assert torch.equal(batch["action"], batch["expert_action"])
    # one sketch per episode, the same for each of its steps
    assert torch.equal(demos[0]["sketch"], demos[1]["sketch"]) and not torch.equal(
        batch["sketch"][0], batch["sketch"][1]
    )
    loader = torch.utils.data.DataLoader(demos, batch_size=5, shuffle=True, generator=torch.Generator().manual_seed(0))
    first = next(iter(loader))
    assert first["depth"].shape == (5, 1, 32, 32) and first["sketch"].shape == (5, 3, 64, 64)
    sampler = torch.utils.data.BatchSampler(torch.utils.data.SequentialSampler(demos), 7, drop_last=False)
    whole = next(iter(torch.utils.data.DataLoader(demos, sampler=sampler, batch_size=None)))
    assert torch.equal(whole["pose"], demos.batch(range(7))["pose"])


def test_a_batch_of_some_arrays_and_the_per_episode_sketches_agree_with_the_full_batch(collected):
    demos = DemoDataset(collected)
    idx = np.arange(len(demos))
    full = demos.numpy_batch(idx)
    some = demos.numpy_batch(idx, keys=("pose", "depth"))
    assert set(some) == {"pose", "depth"}
    assert np.array_equal(some["pose"], full["pose"]) and np.array_equal(some["depth"], full["depth"])
    sketches = demos.episode_sketches()
    starts = full["step"] == 0
    assert len(sketches["sketch"]) == int(starts.sum()) == len(demos.episodes())
    for key in ("sketch", "sketch_start", "sketch_goal", "sketch_heading"):  # the heading NaN under task v2
        assert np.array_equal(sketches[key], full[key][starts], equal_nan=True)
    with pytest.raises(KeyError, match="no array rgb"):
        demos.numpy_batch(idx[:2], keys=("rgb",))


def test_the_first_step_is_what_the_env_shows_at_reset(collected):
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(split="train", renderer="fast", resolution=32, sketch_size=64)
    obs, info = env.reset(seed=0, options={"episode_index": 0})  # the collection's seed 0 + index 0
    first = DemoDataset(collected).numpy_batch([0])
    env.close()
    assert np.abs(first["depth"][0, 0] - obs["depth"][..., 0]).max() <= 0.0005  # millimetres, rounded
    assert np.array_equal(first["sketch"][0], obs["sketch"].transpose(2, 0, 1))
    assert np.array_equal(first["goal"][0], info["goal"]) and np.array_equal(first["pose"][0], obs["pose"])
    for key in ("sketch_start", "sketch_goal"):
        assert np.array_equal(first[key][0], obs[key])
    # the embedded default is task v2's: no heading is shown, and the demos store NaN for it
    assert "sketch_heading" not in obs and np.isnan(first["sketch_heading"][0]).all()


def test_labels_goal_in_the_start_frame_and_the_episode_records(collected):
    from skena_bench.dataset.store import Dataset

    demos = DemoDataset(collected)
    records = demos.episodes()
    assert [r["index"] for r in records] == [0, 1, 2, 3]
    assert all(r["success"] and r["steps"] > 0 and r["d0"] > 0 for r in records)
    # a train episode whose sketch fails the checks is replaced by the env, and counted
    assert [r["replaced"] for r in records] == [r["episode_id"] != f"train-{r['index']:05d}" for r in records]
    index = json.loads((collected / "index.json").read_text())
    assert index["totals"]["replaced_episodes"] == sum(r["replaced"] for r in records)
    dataset = Dataset()
    offsets = np.cumsum([0] + [r["steps"] for r in records])
    for record, first, last in zip(records, offsets[:-1], offsets[1:] - 1):
        episode = dataset.train_episode(int(record["episode_id"].split("-")[1]))
        assert episode.scene_id == record["scene_id"] and episode.geodesic_distance == pytest.approx(record["d0"])
        b = demos.numpy_batch([first, last])
        goal, pose = b["goal"][0], b["pose"][0]
        assert np.allclose(pose, 0.0, atol=1e-6)
        # the start frame: x along the start heading, y to its left
        h = episode.start_heading
        forward, left = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        assert np.allclose(
            episode.start_position + goal[0] * forward + goal[1] * left, episode.goal_position, atol=1e-4
        )
        assert b["distance"][0] == pytest.approx(record["d0"], abs=0.15)
        # the last step is the expert's STOP near the goal, and the goal label is in the frame of the pose
        assert b["action"][1] == 0 and b["distance"][1] <= 1.0
        assert np.linalg.norm(b["goal"][1] - b["pose"][1, :2]) <= b["distance"][1] + 1e-4


def test_the_reading_side_imports_neither_torch_nor_the_simulator():
    code = ("import sys, skena_bench.demos.store, skena_bench.demos.config; "
            "print([m for m in ('torch', 'pybullet') if m in sys.modules])")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# -- the RGB camera (--rgb) ------------------------------------------------------

RGB_SETTINGS = ["--episodes", "2", "--shard-episodes", "1", "--resolution", "32", "--sketch-size", "64"]


@pytest.fixture(scope="module")
def collected_rgb(tmp_path_factory) -> Path:
    """2 train episodes in 2 shards with the RGB camera (tiny renderer), collected through the command line."""
    out = tmp_path_factory.mktemp("demos") / "rgb"
    assert main(["demos", "collect", *RGB_SETTINGS, "--renderer", "tiny", "--rgb", "--out", str(out), "--quiet"]) == 0
    return out


def test_rgb_needs_a_renderer_that_draws_it(tmp_path, capsys):
    out = tmp_path / "fast-rgb"
    assert main(["demos", "collect", *RGB_SETTINGS, "--renderer", "fast", "--rgb", "--out", str(out), "--quiet"]) == 2
    assert (
        "--rgb with --renderer fast: that renderer draws depth only; choose a renderer that draws RGB (tiny or egl"
        in capsys.readouterr().err
    )
    assert not out.exists()


def test_each_first_rgb_step_is_what_the_env_shows_at_reset(collected_rgb):
    from skena_bench.env import SkeNaEnv

    demos = DemoDataset(collected_rgb)
    records = demos.episodes()
    firsts = np.cumsum([0] + [r["steps"] for r in records])[:-1]
    env = SkeNaEnv(split="train", renderer="tiny", rgb=True, resolution=32, sketch_size=64)
    try:
        for record, first in zip(records, firsts):
            obs, _ = env.reset(seed=record["index"], options={"episode_index": record["index"]})  # seed 0 + index
            step = demos.numpy_batch([first])
            assert step["step"][0] == 0 and step["episode_index"][0] == record["index"]
            assert np.array_equal(step["rgb"][0], obs["rgb"].transpose(2, 0, 1))
            assert np.abs(step["depth"][0, 0] - obs["depth"][..., 0]).max() <= 0.0005
    finally:
        env.close()


def test_the_loader_returns_rgb_only_from_an_rgb_collection(collected_rgb, collected):
    demos = DemoDataset(collected_rgb, verify=True)
    index = json.loads((collected_rgb / "index.json").read_text())
    assert demos.has_rgb and index["settings"]["rgb"] is True and index["task"]["rgb"] is True
    assert "rgb" in index["arrays"] and all((collected_rgb / s["name"] / "rgb.npy").is_file() for s in index["shards"])
    n = len(demos)
    b = demos.numpy_batch([n - 1, 0, 1])
    assert b["rgb"].shape == (3, 3, 32, 32) and b["rgb"].dtype == np.uint8 and b["rgb"].max() > 0
    assert b["depth"].shape == (3, 1, 32, 32)
    assert isinstance(demos._shard(0)["rgb"], np.memmap)
    # a collection without --rgb: no rgb anywhere, as before the option existed
    plain = DemoDataset(collected)
    plain_index = json.loads((collected / "index.json").read_text())
    assert not plain.has_rgb and "rgb" not in plain.numpy_batch([0]) and "rgb" not in plain_index["settings"]
    assert "rgb" not in plain_index["arrays"] and not list(collected.glob("shard-*/rgb.npy"))
    torch = pytest.importorskip("torch")
    tb = demos.batch([0, 1])
    assert tb["rgb"].shape == (2, 3, 32, 32) and tb["rgb"].dtype == torch.uint8


def test_rgb_is_checksummed_and_part_of_the_settings(collected_rgb, collected, tmp_path):
    out = tmp_path / "corrupt-rgb"
    shutil.copytree(collected_rgb, out)
    rgb = out / "shard-00001" / "rgb.npy"
    data = bytearray(rgb.read_bytes())
    data[-5] ^= 0x01
    rgb.write_bytes(bytes(data))
    with pytest.raises(DemoDataError, match=r"shard-00001/rgb\.npy does not match its sha256"):
        DemoDataset(out).verify()
    # a depth-only collection (its settings without rgb) cannot be resumed with --rgb
    plain = tmp_path / "plain"
    shutil.copytree(collected, plain)
    with pytest.raises(RunError, match="rgb: False then, True now"):
        collect_demos(config(plain, renderer="tiny", rgb=True, resume=True), progress=False)
