"""Scenes that cannot yield an episode, reported by name when a build starts (issue 24, "real meshes as they come").

Before any episode is drawn, every scene is checked for floor enough for an episode (``scene_feasibility``: the
geodesic reach of its navigable regions, the rooms they touch). A scene that fails is skipped with a note naming it
and why, when other scenes remain, and the build is refused in one line naming every scene otherwise; a scene that
passes the check but whose draws still find nothing is skipped the same way. All on tiny box scenes made here.
"""

from __future__ import annotations

import json
import math
import shutil
import warnings
from pathlib import Path

import pytest

from skena_bench.cli import main
from skena_bench.config import TaskConfig
from skena_bench.dataset.build import NoUsableScene, SceneSkipped, build_dataset
from skena_bench.dataset.generate import DatasetConfig
from skena_bench.dataset.manifest import MANIFEST, Manifest
from skena_bench.dataset.sampling import EpisodeConstraints, scene_feasibility
from skena_bench.dataset.store import Dataset
from skena_bench.scenes.types import Box, Scene
from tests.conftest import HEIGHT, box_room, outer_walls

TASK = TaskConfig()


def rooms_with_door(name: str, width: float, depth: float) -> Scene:
    """Two ``width`` x ``depth`` m rooms side by side, a 0.9 m door near one end of the wall between them."""
    x = width
    walls = [*outer_walls(0, 0, 2 * width, depth), Box(x - 0.05, 0, 0, x + 0.05, 0.3, HEIGHT),
             Box(x - 0.05, 1.2, 0, x + 0.05, depth, HEIGHT)]  # fmt: skip
    rooms = (box_room(0, 0, x, depth, 0, "bedroom"), box_room(x, 0, 2 * width, depth, 1, "kitchen"))
    return Scene(name=name, walls=tuple(walls), rooms=rooms)


def good(name: str) -> Scene:
    """Room enough: two 5 x 4 m rooms, their far corners about 11 m apart through the door."""
    return rooms_with_door(name, 5.0, 4.0)


def small(name: str) -> Scene:
    """Two 2 x 2 m rooms: no two points of their floor are 5 m apart."""
    return rooms_with_door(name, 2.0, 2.0)


def corridor(name: str) -> Scene:
    """A straight 12 x 1.5 m corridor, two rooms end to end: long enough for the check, but every shortest path is
    the straight line, so no draw keeps the geodesic / Euclidean ratio."""
    rooms = (box_room(0, 0, 6, 1.5, 0, "hallway"), box_room(6, 0, 12, 1.5, 1, "hallway"))
    return Scene(name=name, walls=tuple(outer_walls(0, 0, 12, 1.5)), rooms=rooms)


def scene_dir(folder: Path, *scenes: Scene) -> Path:
    """A folder of scene files as ``skena-bench scenes import`` writes them (``<name>.json.gz``)."""
    folder.mkdir()
    for scene in scenes:
        scene.save(folder / f"{scene.name}.json.gz")
    return folder


def build_cli(capsys, scenes: Path, out: Path) -> tuple[int, str]:
    """``skena-bench dataset build --scene-dir`` with 2 episodes per val split: (exit code, stderr)."""
    code = main(["dataset", "build", "--scene-dir", str(scenes), "--out", str(out), "--val-episodes", "2"])
    return code, capsys.readouterr().err


def episodes(root: Path, group: str) -> list[dict]:
    return json.loads((root / "episodes" / f"{group}.json").read_text())


# -- the check's numbers ---------------------------------------------------------------------------------------------


def test_the_check_measures_an_empty_room_from_corner_to_corner():
    scene = Scene(name="long", walls=tuple(outer_walls(0, 0, 12, 3)), rooms=(box_room(0, 0, 12, 3),))
    grid = scene.navigability()
    one_room = EpisodeConstraints(min_rooms=1)
    check = scene_feasibility(grid, one_room)
    # a start or goal keeps the agent radius plus the clearance margin (and half a cell's diagonal, as the grid is
    # conservative) from the walls: the far corners of that inset rectangle are the farthest apart
    inset = TASK.agent_radius + one_room.min_clearance + grid.cell * math.sqrt(2) / 2
    corner_to_corner = math.hypot(12 - 2 * inset, 3 - 2 * inset)
    assert check.ok and abs(check.reach - corner_to_corner) < 2 * grid.cell
    walkable = TASK.agent_radius + grid.cell * math.sqrt(2) / 2  # a centre this far from the walls is navigable
    assert (
        check.navigable_area == check.region_area == pytest.approx((12 - 2 * walkable) * (3 - 2 * walkable), rel=0.03)
    )
    assert check.rooms == 1

    far = scene_feasibility(grid, EpisodeConstraints(min_geodesic=12.0, min_rooms=1))
    assert not far.ok and far.reach == check.reach
    assert f"longest geodesic reach is {check.reach:.2f} m" in far.problem
    assert f"{check.navigable_area:.1f} m^2" in far.problem and "at least 12 m" in far.problem
    rooms = scene_feasibility(grid)  # one room, and an episode's path crosses two
    assert not rooms.ok and "touching 1 room(s)" in rooms.problem and "at least 2 rooms" in rooms.problem


def test_the_check_measures_each_connected_region_not_the_whole_floor():
    # two 4.5 x 3 m rooms with no door: 2 x 13.5 m^2 of floor, yet no two points of one room are 5 m apart
    walls = [*outer_walls(0, 0, 9, 3), Box(4.45, 0, 0, 4.55, 3, HEIGHT)]
    scene = Scene(name="shut", walls=tuple(walls), rooms=(box_room(0, 0, 4.5, 3, 0), box_room(4.5, 0, 9, 3, 1)))
    check = scene_feasibility(scene.navigability())
    assert not check.ok and check.reach < 5.0 and check.rooms == 1
    assert check.region_area == pytest.approx(check.navigable_area / 2, rel=0.02)
    assert "an episode needs a geodesic distance of at least 5 m" in check.problem
    assert scene_feasibility(good("g").navigability()).ok and not scene_feasibility(small("s").navigability()).ok
    closet = Scene(name="closet", walls=tuple(outer_walls(0, 0, 0.4, 0.4)), rooms=(box_room(0, 0, 0.4, 0.4),))
    none = scene_feasibility(closet.navigability())
    assert none.reach == none.navigable_area == 0 and "no floor with the clearance a start or goal" in none.problem


# -- the build -------------------------------------------------------------------------------------------------------


def test_a_scene_too_small_is_skipped_with_a_note_and_the_others_build(tmp_path, capsys):
    # sorted by name: a-good and b-small are seen, c-good unseen (60:11)
    scenes = scene_dir(tmp_path / "scenes", good("a-good"), small("b-small"), good("c-good"))
    code, err = build_cli(capsys, scenes, tmp_path / "data")
    assert code == 0, err
    [note] = [line for line in err.splitlines() if "note:" in line]
    assert "scene 'b-small' (scene 1, seen) skipped" in note and "longest geodesic reach is" in note
    assert "at least 5 m" in note and "goes on with the other 2 scene(s)" in note
    dataset = Dataset(tmp_path / "data")
    assert sorted(dataset.manifest.scenes) == ["a-good", "c-good"]
    assert {e["scene_id"] for e in episodes(dataset.root, "val_seen")} == {"a-good"}
    assert {e["scene_id"] for e in episodes(dataset.root, "val_unseen")} == {"c-good"}
    skipped = dataset.manifest.skipped
    assert list(skipped) == ["b-small"] and skipped["b-small"].seed == 1 and skipped["b-small"].group == "seen"
    assert dataset.manifest.config.seen_scenes == (0,) and dataset.manifest.config.unseen_scenes == (2,)
    assert (
        "scenes/b-small.json.gz" not in dataset.manifest.files
        and not (dataset.root / "scenes/b-small.json.gz").exists()
    )
    assert set(dataset.manifest.files) == set(dataset.verify())
    raw = (dataset.root / MANIFEST).read_bytes()
    assert Manifest.from_bytes(raw).to_bytes() == raw  # the new field reads back as it was written
    assert dataset.train_episode(0).scene_id == "a-good"  # train, regenerated from the config, keeps out of it too


def test_a_build_with_no_usable_scene_is_refused_naming_each(tmp_path, capsys):
    scenes = scene_dir(tmp_path / "scenes", small("a-small"), small("b-small"))
    code, err = build_cli(capsys, scenes, tmp_path / "data")
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"skena-bench dataset: error: --scene-dir {scenes}: no scene can yield an episode")
    assert "'a-small' (seen): its longest geodesic reach is" in err and "'b-small' (unseen): its longest" in err
    assert "--scale" in err and "--floor" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenes"]  # no --out, no .partial

    # a good seen scene does not save a build whose only unseen scene is too small
    lonely = scene_dir(tmp_path / "lonely", good("a-good"), small("b-small"))
    with pytest.raises(NoUsableScene, match=r"no unseen scene \(a dataset needs a seen and an unseen one\).*b-small"):
        build_dataset(tmp_path / "data", DatasetConfig.imported(2, val_episodes=2), progress=False, scene_dir=lonely)


def test_a_scene_whose_draws_find_nothing_is_skipped_mid_build_and_the_rest_is_as_without_it(tmp_path):
    config = DatasetConfig(seen_scenes=(0, 1), unseen_scenes=(2,), val_episodes=2)
    scenes = scene_dir(tmp_path / "scenes", good("a-good"), corridor("b-corridor"), good("c-good"))
    with warnings.catch_warnings(record=True) as notes:
        warnings.simplefilter("always")
        built = Dataset(build_dataset(tmp_path / "data", config, progress=False, scene_dir=scenes).parent)
    [note] = [str(n.message) for n in notes if n.category is SceneSkipped]
    assert note.startswith("scene 'b-corridor' (scene 1, seen) skipped while drawing the val_seen episodes")
    assert "times the straight line" in note
    assert built.manifest.skipped["b-corridor"].group == "seen" and sorted(built.manifest.scenes) == [
        "a-good",
        "c-good",
    ]
    assert "scenes/b-corridor.json.gz" not in built.manifest.files
    assert set(built.manifest.files) == set(built.verify())

    # the same episodes and sketches as a build that never had the corridor
    clean = scene_dir(tmp_path / "clean", good("a-good"), good("c-good"))
    plain = DatasetConfig(seen_scenes=(0,), unseen_scenes=(1,), val_episodes=2)
    other = Dataset(build_dataset(tmp_path / "other", plain, progress=False, scene_dir=clean).parent)
    for group in ("val_seen", "val_unseen"):
        assert episodes(built.root, group) == episodes(other.root, group)
    sketches = {rel: digest for rel, digest in built.manifest.files.items() if rel.startswith("sketches/")}
    assert sketches == {rel: digest for rel, digest in other.manifest.files.items() if rel.startswith("sketches/")}
    assert "skipped" not in json.loads((other.root / MANIFEST).read_text())  # a build that skips nothing: as before

    # the corridor as the only unseen scene: refused, and nothing is left behind
    shutil.rmtree(tmp_path / "data")
    only = DatasetConfig(seen_scenes=(0,), unseen_scenes=(1,), val_episodes=2)
    with pytest.raises(NoUsableScene, match="no unseen scene.*'b-corridor' \\(unseen\\): no start keeps"):
        build_dataset(tmp_path / "data", only, progress=False, scene_dir=scenes)
    assert not (tmp_path / "data").exists() and not (tmp_path / "data.partial").exists()
