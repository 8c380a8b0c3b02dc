"""Builds that cannot destroy, and bad input that gets one clear line (issue 21, items 1 and 10).

A build writes into ``<out>.partial``, made by itself, and moves the dataset into place; it never removes a file
the dataset did not make. Each bad value (scene count, seed, episode count, --out, a Ray address, a mesh with NaN
vertices, a figure path) is a ``UserError`` naming what was wrong and what to do.
"""

from __future__ import annotations

import shutil
import sys
import types

import numpy as np
import pytest
import trimesh

from skena_bench import cluster
from skena_bench.cli import main
from skena_bench.dataset import build
from skena_bench.dataset.build import OutputInUse, build_dataset
from skena_bench.dataset.generate import DatasetConfig
from skena_bench.dataset.stats import stats_figure
from skena_bench.dataset.store import Dataset
from skena_bench.errors import ClusterUnreachable, InvalidArgument, RunInterrupted
from skena_bench.scenes.import_config import MeshImportError
from skena_bench.scenes.scene_import import import_mesh, import_scenes
from tests.conftest import free_port
from tests.test_dataset import TINY

CLI_TINY = ["--scenes", "3", "--val-episodes", "2"]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Dataset:
    """A tiny dataset, copied by the tests that change one."""
    root = tmp_path_factory.mktemp("built") / "ds"
    build_dataset(root, TINY, progress=False)
    return Dataset(root)


def _cli_error(capsys, args: list[str], code: int = 2) -> str:
    """The one line ``skena-bench`` prints on stderr for ``args``, which must exit with ``code``."""
    assert main(args) == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


def test_a_folder_of_other_files_is_refused_and_its_files_survive(tmp_path, capsys):
    folder = tmp_path / "d"
    folder.mkdir()
    (folder / "precious.txt").write_text("x")
    for overwrite in (False, True):
        with pytest.raises(OutputInUse, match="holding precious.txt, and no dataset"):
            build_dataset(folder, TINY, progress=False, overwrite=overwrite)
    err = _cli_error(capsys, ["dataset", "build", "--out", str(folder), "--overwrite", *CLI_TINY])
    assert "never removes files it did not make" in err
    assert (folder / "precious.txt").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no .partial left either


def test_out_that_is_the_current_folder_or_one_above_it_is_refused(tmp_path, monkeypatch, capsys):
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "mine.txt").write_text("x")
    monkeypatch.chdir(sub)
    for out in ("..", ".", str(tmp_path)):
        with pytest.raises(InvalidArgument, match="is the current folder or one above it"):
            build_dataset(out, TINY, progress=False, overwrite=True)
    assert "the current folder or one above it" in _cli_error(capsys, ["dataset", "build", "--out", "..", *CLI_TINY])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"] and (sub / "mine.txt").exists()


def test_a_stale_partial_folder_is_refused_and_kept(tmp_path):
    stale = tmp_path / "new.partial"
    stale.mkdir()
    (stale / "keep.txt").write_text("earlier")
    with pytest.raises(OutputInUse, match=r"new.partial already exists.*remove it \(rm -r .*new.partial\)"):
        build_dataset(tmp_path / "new", TINY, progress=False)
    assert (stale / "keep.txt").read_text() == "earlier"
    assert not (tmp_path / "new").exists()


def test_an_existing_dataset_needs_overwrite_which_keeps_foreign_files(built, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(built.root, root)
    (root / "notes.txt").write_text("mine")
    (root / "sketches" / "mine.png").write_bytes(b"mine")
    with pytest.raises(FileExistsError, match=r"already holds a dataset; .*--overwrite"):
        build_dataset(root, TINY, progress=False)
    assert "already holds a dataset" in _cli_error(capsys, ["dataset", "build", "--out", str(root), *CLI_TINY])
    other = DatasetConfig.with_scene_count(3, val_episodes=2, seed=1)
    build_dataset(root, other, progress=False, overwrite=True)
    replaced = Dataset(root)
    assert replaced.manifest.config == other and len(replaced.verify()) == len(replaced.manifest.files)
    assert (root / "notes.txt").read_text() == "mine" and (root / "sketches" / "mine.png").read_bytes() == b"mine"
    gone = set(built.manifest.files) - set(replaced.manifest.files)  # val episode 2 of each split: not rebuilt
    assert gone and not any((root / rel).exists() for rel in gone)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    (root / "episodes" / "train.json").write_text("mine")  # where the next build's train episodes would go
    with pytest.raises(OutputInUse, match="train.json is in the way .* nothing was changed"):
        build_dataset(root, other, materialise_train=1, progress=False, overwrite=True)
    assert Dataset(root).manifest == replaced.manifest and (root / "episodes" / "train.json").read_text() == "mine"


def test_out_naming_a_regular_file_is_one_clear_line(tmp_path, capsys):
    file = tmp_path / "f"
    file.write_text("x")
    with pytest.raises(OutputInUse, match="--out .*f is a file, not a folder"):
        build_dataset(file, TINY, progress=False)
    assert "is a file, not a folder" in _cli_error(capsys, ["dataset", "build", "--out", str(file), *CLI_TINY])
    assert file.read_text() == "x"


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: DatasetConfig.with_scene_count(1), r"--scenes 1: a dataset needs at least 2 scenes"),
        (lambda: DatasetConfig.with_scene_count(0), r"--scenes 0: a dataset needs at least 2 scenes"),
        (lambda: DatasetConfig(seed=-1), r"--seed -1: a seed is a whole number 0 or more"),
        (lambda: DatasetConfig(val_episodes=0), r"--val-episodes 0: each val split needs at least 1 episode"),
    ],
    ids=["scenes-1", "scenes-0", "seed-minus-1", "val-episodes-0"],
)
def test_a_bad_config_value_is_a_clear_error(make, message):
    with pytest.raises(InvalidArgument, match=message):
        make()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenes", "1"], "--scenes 1: a dataset needs at least 2 scenes"),
        (["--scenes", "3", "--seed", "-1"], "--seed -1: a seed is a whole number"),
        (["--scenes", "3", "--val-episodes", "0"], "--val-episodes 0: each val split needs at least 1"),
        (["--scenes", "3", "--workers", "0"], "--workers 0: give 1 or more"),
    ],
    ids=["scenes-1", "seed-minus-1", "val-episodes-0", "workers-0"],
)
def test_bad_build_numbers_are_one_line_from_the_command(args, message, tmp_path, capsys):
    assert message in _cli_error(capsys, ["dataset", "build", "--out", str(tmp_path / "d"), *args])
    assert not list(tmp_path.iterdir())


def _interrupt_after(monkeypatch, episodes: int) -> None:
    """Ctrl-C while the build draws val episode ``episodes`` (its workers are called here: workers=1)."""
    real = build._val_worker

    def worker(args):
        if args[2] >= episodes:
            raise KeyboardInterrupt
        return real(args)

    monkeypatch.setattr(build, "_val_worker", worker)


def test_ctrl_c_during_a_build_removes_its_partial_folder_and_never_touches_the_target(built, tmp_path, monkeypatch):
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(RunInterrupted, match=r"\(Ctrl-C\): .*new was not touched .*\(.*new.partial removed\)"):
        build_dataset(tmp_path / "new", TINY, progress=False)
    assert not list(tmp_path.iterdir())
    root = tmp_path / "ds"
    shutil.copytree(built.root, root)
    before = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    with pytest.raises(RunInterrupted) as caught:
        build_dataset(root, TINY, progress=False, overwrite=True)
    assert caught.value.exit_code == 130
    assert {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_a_bad_ray_address_fails_fast_without_calling_ray(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # importing ray would fail: these checks come first
    with pytest.raises(InvalidArgument, match="'not an address' is not a Ray cluster's address: give auto"):
        build_dataset(tmp_path / "d", TINY, backend="ray", address="not an address", progress=False)
    args = ["dataset", "build", "--out", str(tmp_path / "d"), "--backend", "ray", "--address", "not an address"]
    assert "is not a Ray cluster's address" in _cli_error(capsys, [*args, *CLI_TINY])
    port = free_port()
    with pytest.raises(ClusterUnreachable, match=f"at --address 127.0.0.1:{port}: Connection refused"):
        build_dataset(tmp_path / "d", TINY, backend="ray", address=f"127.0.0.1:{port}", progress=False)
    assert not list(tmp_path.iterdir())


def test_joining_a_ray_cluster_gets_one_attempt_not_twenty(tmp_path, monkeypatch):
    budgets = []

    def init(address, **kwargs):
        budgets.append(cluster.os.environ.get(cluster.RAY_CONNECT_TRIES))
        raise ConnectionError("Could not find any running Ray instance")

    monkeypatch.delenv(cluster.RAY_CONNECT_TRIES, raising=False)
    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(is_initialized=lambda: False, init=init))
    with pytest.raises(ClusterUnreachable, match="--address auto: Could not find"):
        build_dataset(tmp_path / "d", TINY, backend="ray", address="auto", progress=False)
    assert budgets == ["1"] and cluster.RAY_CONNECT_TRIES not in cluster.os.environ
    assert not list(tmp_path.iterdir())


def test_dataset_stats_figure_paths_are_checked(tmp_path, capsys):
    dataset = Dataset()
    (tmp_path / "file").write_text("x")
    for out, message in [
        (tmp_path / "stats.txt", r"has no picture format matplotlib writes \(.txt\); end it in .png"),
        (tmp_path, "is a folder; give a file name such as"),
        (tmp_path / "file" / "stats.png", "cannot be written: .*file is a file, not a folder"),
    ]:
        with pytest.raises(InvalidArgument, match=message):
            stats_figure(dataset, out)
    assert main(["dataset", "stats", "--figure", str(tmp_path / "stats.txt")]) == 2
    assert "error: --figure" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_mesh_with_nan_or_inf_vertices_is_refused(bad, tmp_path):
    box = trimesh.creation.box(extents=[8.0, 8.0, 2.5])
    vertices = np.array(box.vertices)
    vertices[3, 1] = bad
    trimesh.Trimesh(vertices, box.faces, process=False).export(tmp_path / "bad.obj")
    with pytest.raises(MeshImportError, match=r"1 of 8 vertices have NaN or infinite coordinates .*vertex 3"):
        import_mesh(tmp_path / "bad.obj")


def test_scenes_import_out_naming_a_file_is_one_clear_line(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    with pytest.raises(InvalidArgument, match="--out .*f is a file, not a folder"):
        import_scenes([tmp_path / "nothing.obj"], tmp_path / "f")
    err = _cli_error(capsys, ["scenes", "import", str(tmp_path / "nothing.obj"), "--out", str(tmp_path / "f")])
    assert "is a file, not a folder" in err and (tmp_path / "f").read_text() == "x"
