"""Importing mesh files: a procedural apartment exported to .glb / .obj / .ply and imported back is the same scene
for navigation (grid, geodesics, depth), storeys and Matterport3D rooms are read, and bad files get clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from skena_bench.cli import main
from skena_bench.config import TaskConfig
from skena_bench.nav.geodesic import GeodesicField
from skena_bench.scenes import Box, NavGrid, Scene, generate_apartment
from skena_bench.scenes.grid import navigability_grid
from skena_bench.scenes.import_config import ImportOptions, MeshImportError
from skena_bench.scenes.meshes import export_scene, scene_trimesh
from skena_bench.scenes.scene_import import import_mesh, import_scenes

TASK = TaskConfig()


@pytest.fixture(scope="module")
def apartment() -> Scene:
    return generate_apartment(7)


def navigable_at(grid: NavGrid, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    rows, cols = np.floor((ys - grid.y0) / grid.cell).astype(int), np.floor((xs - grid.x0) / grid.cell).astype(int)
    inside = (rows >= 0) & (rows < grid.shape[0]) & (cols >= 0) & (cols < grid.shape[1])
    out = np.zeros(len(xs), dtype=bool)
    out[inside] = grid.navigable[rows[inside], cols[inside]]
    return out


def iou(a: NavGrid, b: NavGrid) -> float:
    """Intersection over union of the navigable cells, compared at the cell centres of ``a`` in world metres."""
    rows, cols = np.indices(a.shape)
    xs, ys = a.to_world(rows.ravel(), cols.ravel())
    na, nb = a.navigable.ravel(), navigable_at(b, xs, ys)
    return float((na & nb).sum() / (na | nb).sum())


@pytest.mark.parametrize(("suffix", "up", "option"), [(".glb", "y", "auto"), (".obj", "z", "auto"), (".ply", "z", "z")])
def test_an_exported_apartment_imports_back_with_the_same_navigable_space(apartment, tmp_path, suffix, up, option):
    path = export_scene(apartment, tmp_path / f"flat{suffix}", up=up)
    [scene], notes = import_mesh(path, ImportOptions(up=option))
    assert scene.meshes and not scene.walls and scene.rooms
    assert any("floor" in n for n in notes)
    assert iou(navigability_grid(apartment), navigability_grid(scene)) >= 0.98
    assert scene.source["file"] == path.name and scene.source["rooms"] == "watershed"


def test_geodesic_distances_and_depth_agree_with_the_box_scene(apartment, tmp_path):
    from skena_bench.sim.camera import TinyCamera
    from skena_bench.sim.world import World

    [scene], _ = import_mesh(export_scene(apartment, tmp_path / "flat.glb", up="y"))
    a, b = apartment.navigability(), scene.navigability()
    rng = np.random.default_rng(0)
    cells = np.argwhere(a.navigable & a.surely_free)
    picks = cells[rng.choice(len(cells), size=12, replace=False)]
    points = [tuple(float(v) for v in a.to_world(r, c)) for r, c in picks]
    goal = points[0]
    fa, fb = GeodesicField(a, goal), GeodesicField(b, goal)
    for x, y in points[1:]:
        da, db = fa.distance(x, y), fb.distance(x, y)
        assert math.isfinite(da) and abs(db - da) <= 0.02 * da + 1e-6
    task = TASK.with_resolution(64)
    worlds = World(apartment, task), World(scene, task)
    try:
        cams = [TinyCamera(w, task.camera) for w in worlds]
        close = []
        for (x, y), yaw in zip(points[1:7], np.linspace(0, 2 * math.pi, 6, endpoint=False)):
            da, db = (c.render(x, y, float(yaw)).depth for c in cams)
            close.append(np.mean(np.abs(da - db) <= 0.03))
        assert min(close) >= 0.98, close
    finally:
        for w in worlds:
            w.close()


def test_each_storey_is_a_scene_and_floor_picks_one(apartment, tmp_path):
    lower = scene_trimesh(apartment)
    upper = lower.copy()
    upper.apply_translation([0.0, 0.0, 3.0])
    path = tmp_path / "house.obj"
    trimesh.util.concatenate([lower, upper]).export(path)
    scenes, notes = import_mesh(path, ImportOptions(up="z"))
    assert [s.name for s in scenes] == ["house-floor0", "house-floor1"]
    assert [s.source["floor_height"] for s in scenes] == [pytest.approx(0.0, abs=1e-6), pytest.approx(3.0, abs=1e-6)]
    for s in scenes:  # each storey holds its own triangles, its floor at z = 0
        z = np.concatenate([m.vertices[:, 2] for m in s.meshes])
        assert z.min() == pytest.approx(-0.05, abs=1e-6) and z.max() < 2.95
    [second], _ = import_mesh(path, ImportOptions(up="z", floor=1))
    assert second.name == "house-floor1" and second.content_hash() == scenes[1].content_hash()
    with pytest.raises(MeshImportError, match="has 2 floor"):
        import_mesh(path, ImportOptions(up="z", floor=2))


HOUSE = """ASCII 1.1
H house label 0 0 8 2 0 0 0 2 0 1  0 0 0 0 0  0 0 0 8 4 3  0 0 0 0 0
L 0 2 - 4 2 0  0 0 0 8 4 3  0 0 0 0 0
R 0 0 0 0 k  2 2 0  0 0 0 4 4 3  2.6  0 0 0 0
R 1 0 0 0 b  6 2 0  4 0 0 8 4 3  2.6  0 0 0 0
S 0 0 0 - 2 2 0  0 0 1  0 0 0 4 4 0  0 0 0 0 0
S 1 1 0 - 6 2 0  0 0 1  4 0 0 8 4 0  0 0 0 0 0
V 0 0 - 0 0 0  0 0 1  0 0 0
V 1 0 - 4 0 0  0 0 1  0 0 0
V 2 0 - 4 4 0  0 0 1  0 0 0
V 3 0 - 0 4 0  0 0 1  0 0 0
V 4 1 - 4 0 0  0 0 1  0 0 0
V 5 1 - 8 0 0  0 0 1  0 0 0
V 6 1 - 8 4 0  0 0 1  0 0 0
V 7 1 - 4 4 0  0 0 1  0 0 0
"""


def two_rooms() -> Scene:
    """Two 4 x 4 m rooms side by side with a doorway, boxes only."""
    h, t = 2.6, 0.1
    walls = (
        Box(-t, -t, 0, 8 + t, 0, h), Box(-t, 4, 0, 8 + t, 4 + t, h), Box(-t, 0, 0, 0, 4, h), Box(8, 0, 0, 8 + t, 4, h),
        Box(4 - t / 2, 0, 0, 4 + t / 2, 1.5, h), Box(4 - t / 2, 2.5, 0, 4 + t / 2, 4, h),
    )  # fmt: skip
    return Scene(name="two", walls=walls)


def test_matterport_house_regions_become_typed_rooms(tmp_path):
    path = export_scene(two_rooms(), tmp_path / "mp.glb", up="y")
    (tmp_path / "mp.house").write_text(HOUSE)
    [scene], _ = import_mesh(path)
    assert [r.type for r in scene.rooms] == ["kitchen", "bedroom"]
    assert scene.rooms[1].polygon == ((4.0, 0.0), (8.0, 0.0), (8.0, 4.0), (4.0, 4.0))
    assert scene.source["rooms"] == "house file"
    grid = scene.navigability()
    assert grid.room_at(2.0, 2.0) == 0 and grid.room_at(6.0, 2.0) == 1


def test_the_command_writes_scene_files_and_an_index(tmp_path, capsys):
    path = export_scene(two_rooms(), tmp_path / "flat.glb", up="y")
    assert main(["scenes", "import", str(tmp_path), "--out", str(tmp_path / "scenes")]) == 0
    out = capsys.readouterr().out
    assert "up axis y" in out and "flat.json.gz" in out
    loaded = Scene.load(tmp_path / "scenes" / "flat.json.gz")
    index = json.loads((tmp_path / "scenes" / "index.json").read_text())
    assert index["scenes"]["flat"]["content_hash"] == loaded.content_hash()
    [again], _ = import_mesh(path)
    assert again.content_hash() == loaded.content_hash()  # an import is deterministic


def test_bad_files_get_clear_errors(tmp_path, capsys):
    broken = tmp_path / "broken.glb"
    broken.write_bytes(b"glTF this is not")
    with pytest.raises(MeshImportError, match="cannot be read"):
        import_mesh(broken)
    walls_only = trimesh.creation.box(bounds=[[0, 0, 0], [0.1, 8, 2.5]])  # a wall, no floor anywhere
    walls_only.export(tmp_path / "wall.obj")
    with pytest.raises(MeshImportError, match="no floor found"):
        import_mesh(tmp_path / "wall.obj", ImportOptions(up="z"))
    centimetres = scene_trimesh(two_rooms())
    centimetres.apply_scale(100.0)
    centimetres.export(tmp_path / "cm.obj")
    with pytest.raises(MeshImportError, match="--scale 0.01"):
        import_mesh(tmp_path / "cm.obj")
    [scene], _ = import_mesh(tmp_path / "cm.obj", ImportOptions(scale=0.01))
    assert scene.bounds()[2] == pytest.approx(8.1, abs=1e-6)
    closet = Scene(name="closet", walls=(Box(-0.1, -0.1, 0, 2.1, 0, 2.5), Box(-0.1, 2, 0, 2.1, 2.1, 2.5),
                                          Box(-0.1, 0, 0, 0, 2, 2.5), Box(2, 0, 0, 2.1, 2, 2.5)))  # fmt: skip
    with pytest.raises(MeshImportError, match="no episode fits this storey: the model is only 2.20 x 2.20 m"):
        import_mesh(export_scene(closet, tmp_path / "closet.glb", up="y"))
    assert main(["scenes", "import", str(broken), "--out", str(tmp_path / "o")]) == 2
    assert "cannot be read" in capsys.readouterr().err
    with pytest.raises(MeshImportError, match="no mesh files"):
        import_scenes([tmp_path / "o"], tmp_path / "o2")


# -- a dataset over imported scenes ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def imported_dataset(tmp_path_factory):
    """Two procedural apartments exported to .glb, imported, and built into a dataset of 2 episodes per val split."""
    root = tmp_path_factory.mktemp("imported")
    for seed in (3, 20):
        export_scene(generate_apartment(seed), root / f"flat{seed}.glb", up="y")
    assert main(["scenes", "import", str(root), "--out", str(root / "scenes")]) == 0
    data = root / "data"
    args = ["dataset", "build", "--scene-dir", str(root / "scenes"), "--out", str(data), "--val-episodes", "2"]
    assert main(args) == 0
    return data


def test_a_dataset_builds_on_imported_scenes_and_the_oracle_solves_its_episodes(imported_dataset, tmp_path):
    from skena_bench.dataset.store import Dataset
    from tests.conftest import evaluate

    dataset = Dataset(imported_dataset)
    assert dataset.version == "sor-imported-v3"
    entries = dataset.manifest.scenes
    assert {e.group for e in entries.values()} == {"seen", "unseen"}
    assert all(e.file == f"scenes/{name}.json.gz" and e.file in dataset.manifest.files for name, e in entries.items())
    assert set(dataset.manifest.files) <= set(dataset.verify())  # every file, scene files too, matches its sha256
    for split in ("val_seen_low", "val_unseen_high"):
        [episode, *_] = dataset.split(split).episodes
        assert dataset.scene(episode.scene_id).meshes and dataset.split(split).sketch_image(episode).shape[2] == 3
    results = evaluate(tmp_path, agent="oracle", data=str(imported_dataset), split="val_unseen_high")
    assert results["aggregates"]["success"]["mean"] == 100.0 and results["dataset"]["name"] == "sor-imported"


def test_a_changed_scene_file_and_a_folder_of_one_scene_are_refused(imported_dataset, tmp_path, capsys):
    import shutil

    from skena_bench.dataset.store import Dataset, DatasetError

    copy = tmp_path / "copy"
    shutil.copytree(imported_dataset, copy)
    name = sorted(Dataset(copy).manifest.scenes)[0]
    other = generate_apartment(5)
    [imported], _ = import_mesh(export_scene(other, tmp_path / "other.glb", up="y"))
    imported.save(copy / "scenes" / f"{name}.json.gz")
    with pytest.raises(DatasetError, match="restore it or rebuild"):
        Dataset(copy).scene(name)
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    imported.save(lonely / "one.json.gz")
    assert main(["dataset", "build", "--scene-dir", str(lonely), "--out", str(tmp_path / "d")]) == 2
    assert "at least 2 scenes" in capsys.readouterr().err
