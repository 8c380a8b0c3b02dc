"""Procedural apartments: determinism, the issue's ranges, reachability, serialisation."""

import numpy as np
import pytest
from scipy import ndimage

from skena_bench.dataset import scene_sources, store
from skena_bench.scenes import ApartmentConfig, Box, Mesh, NavGrid, Room, Scene, generate_apartment
from skena_bench.scenes.procedural import ROOM_TYPES
from tests.conftest import cube_mesh_scene

SEEDS = range(24)
# sha256 of generate_apartment(0). If this changes, the generator changed: bump
# GENERATOR_VERSION (every dataset built on it changes too) and update this value.
SEED0_HASH = "d7848146abbcbbdef6101e10d59986f78b5988e8d4efce78888ebf97dde04003"


@pytest.fixture(scope="module")
def scenes():
    return [generate_apartment(s) for s in SEEDS]


def test_same_seed_same_scene_and_hash():
    a, b = generate_apartment(7), generate_apartment(7)
    assert a.to_dict() == b.to_dict()
    assert a.content_hash() == b.content_hash()
    assert generate_apartment(8).content_hash() != a.content_hash()


def test_hash_is_pinned_across_machines():
    assert generate_apartment(0).content_hash() == SEED0_HASH


def test_ranges_from_the_issue(scenes):
    for s in scenes:
        assert 4 <= len(s.rooms) <= 12, s.name
        assert 60.0 <= s.floor_area <= 250.0, s.name
        assert {r.type for r in s.rooms} <= set(ROOM_TYPES)
        assert len({r.id for r in s.rooms}) == len(s.rooms)
        for door in s.source["doors"]:
            assert 0.8 - 1e-9 <= door["width"] <= 1.0 + 1e-9
    types = {r.type for s in scenes for r in s.rooms}
    assert {"living room", "kitchen", "bedroom", "bathroom", "corridor"} <= types


def test_furniture_both_under_and_over_the_camera(scenes):
    heights = np.array([b.z1 for s in scenes for b in s.obstacles])
    assert (heights < 0.88).sum() > 50 and (heights > 0.88).sum() > 50
    assert not np.any(np.isclose(heights, 0.88, atol=0.015)), "no furniture exactly at camera height"


def test_every_room_reachable_and_doors_open(scenes):
    for s in scenes:
        grid = s.navigability()
        assert grid.cell <= 0.05
        labels, count = ndimage.label(grid.navigable)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        main = labels == sizes.argmax()
        for room in s.rooms:
            assert (main & (grid.room_ids == room.id)).sum() * grid.cell**2 > 1.0, f"{s.name} room {room.id}"
        for door in s.source["doors"]:
            assert main[grid.to_cell(*door["center"])], f"{s.name} door {door}"


def test_navigability_is_eroded_by_the_agent_radius(empty_room):
    grid = empty_room.navigability(radius=0.18, cell=0.05)
    assert grid.is_navigable(4.0, 3.0)
    assert grid.is_navigable(0.25, 3.0)  # 0.25 m from the wall face
    assert not grid.is_navigable(0.15, 3.0)  # the body would overlap the wall
    assert not grid.is_navigable(-1.0, 3.0)  # outside the rooms


def test_serialisation_round_trip(tmp_path):
    scene = generate_apartment(3)
    for name in ("scene.json", "scene.json.gz"):
        path = scene.save(tmp_path / name)
        loaded = Scene.load(path)
        assert loaded.content_hash() == scene.content_hash()
        assert loaded.to_dict() == scene.to_dict()


def assert_same_grid(a: NavGrid, b: NavGrid) -> None:
    """Byte-identical grids: origin, cell size, and every raster with its dtype and shape."""
    assert (a.x0, a.y0, a.cell) == (b.x0, b.y0, b.cell)
    for name in ("occupied", "navigable", "clearance", "room_ids"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), f"{name}: {(x != y).sum()} cells differ"


def awkward_scene() -> Scene:
    """Two rooms whose edges carry float noise (0.1 + 0.2, 3 * 1.1, ...) and lie on 5 cm cell boundaries."""
    x0, y0, x1, y1 = 0.1 + 0.2, 0.7 + 0.1, 3 * 1.1, 0.1 * 33
    mid, t = 0.15 * 11, 0.1
    walls = (
        Box(x0 - t, y0 - t, 0, x1 + t, y0, 2.5),
        Box(x0 - t, y1, 0, x1 + t, y1 + t, 2.5),
        Box(x0 - t, y0, 0, x0, y1, 2.5),
        Box(x1, y0, 0, x1 + t, y1, 2.5),
        Box(mid, y0, 0, mid + 0.05 * 3, 0.35 * 7, 2.5),
    )
    rooms = (
        Room(0, "kitchen", ((x0, y0), (mid, y0), (mid, y1), (x0, y1))),
        Room(1, "bedroom", ((mid, y0), (x1, y0), (x1, y1), (mid, y1))),
    )
    return Scene(name="awkward", walls=walls, rooms=rooms, ceiling_height=0.1 * 26, ceiling_color=(0.1 * 3,) * 3)


def test_scenes_are_canonical_at_construction():
    scene = awkward_scene()
    assert (scene.walls[0].x0, scene.walls[2].x1, scene.walls[3].x0) == (0.2, 0.3, 3.3)
    assert scene.rooms[0].polygon[0] == (0.3, 0.8) and scene.rooms[1].polygon[0] == (1.65, 0.8)
    assert scene.ceiling_height == 2.6 and scene.ceiling_color == (0.3, 0.3, 0.3)
    mesh = Mesh(np.array([[0.1 + 0.2, 0, 0], [1, 0, 0], [0, 1, 1]]), np.array([[0, 1, 2]]))
    assert mesh.vertices[0, 0] == 0.3


@pytest.mark.parametrize("seed", [None, 0, 7, 41], ids=lambda s: "awkward" if s is None else f"seed{s}")
def test_generate_save_load_is_the_identity(seed, tmp_path):
    scene = awkward_scene() if seed is None else generate_apartment(seed)
    loaded = Scene.load(scene.save(tmp_path / "scene.json.gz"))
    assert loaded.to_dict() == scene.to_dict()
    assert loaded.content_hash() == scene.content_hash()
    assert_same_grid(loaded.navigability(), scene.navigability())
    assert Scene.load(loaded.save(tmp_path / "again.json.gz")).content_hash() == scene.content_hash()


def test_dataset_scene_is_the_same_from_an_empty_and_a_warm_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SKENA_BENCH_CACHE", str(tmp_path))
    scene_ids = ["proc-00007", "proc-00041", "proc-1000003"]
    fresh = [store.Dataset().scene(s) for s in scene_ids]
    assert len(list((tmp_path / "scenes").glob("*.json.gz"))) == len(scene_ids)

    def no_generation(seed):
        raise AssertionError(f"scene seed {seed} regenerated although it is cached")

    monkeypatch.setattr(scene_sources, "generate_apartment", no_generation)
    cached = [store.Dataset().scene(s) for s in scene_ids]
    for a, b in zip(fresh, cached):
        assert a is not b and a.content_hash() == b.content_hash()
        assert_same_grid(a.navigability(), b.navigability())


def test_newer_format_is_refused():
    d = generate_apartment(1).to_dict()
    d["format_version"] = 99
    with pytest.raises(ValueError, match="format_version"):
        Scene.from_dict(d)


def test_mesh_scene_rasterises_and_hashes():
    scene = cube_mesh_scene()
    grid = scene.navigability()
    assert not grid.is_navigable(1.5, 1.5)
    assert not grid.is_navigable(0.9, 1.5)  # within the radius of the cube
    assert grid.is_navigable(3.2, 1.0)
    assert not scene.is_extruded
    assert Scene.from_dict(scene.to_dict()).content_hash() == scene.content_hash()


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(ValueError, match="non-negative"):
        generate_apartment(-1)
    with pytest.raises(ValueError, match="rooms range"):
        ApartmentConfig(rooms=(6, 3))
    with pytest.raises(ValueError, match="degenerate"):
        Box(1, 1, 0, 0, 2, 1)
    with pytest.raises(ValueError, match="faces"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 5]]))


def test_mesh_scene_collides_in_pybullet():
    from skena_bench.sim import World

    world = World(cube_mesh_scene())
    assert world.collides(1.5, 0.85)  # the body's edge reaches into the cube (face at y = 1)
    assert not world.collides(1.5, 0.7)
    assert world.path_collides(0.5, 1.5, 2.5, 1.5)
    world.close()


def test_a_replaced_scene_forgets_what_the_original_remembered():
    """``dataclasses.replace`` makes a new scene: its hash and grid are its own, not the original's."""
    import dataclasses

    scene = generate_apartment(0)
    grid, digest = scene.navigability(), scene.content_hash()
    fewer_walls = dataclasses.replace(scene, walls=scene.walls[:-1])
    assert fewer_walls.content_hash() != digest and fewer_walls.navigability() is not grid
    assert scene.memo("answer", lambda: 42) == 42 and scene.memo("answer", lambda: 0) == 42
