"""The Embree ray caster: agreement with PyBullet's TinyRenderer, exact distances, clipping, the registry, the env."""

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from skena_bench.config import CameraConfig
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.meshes import mesh_scene
from skena_bench.scenes.types import Box, Mesh, Scene
from skena_bench.sim.renderer import RENDERERS, make_renderer, renderer_class, renderer_help
from skena_bench.sim.world import World
from tests.conftest import centre_depth, cube_mesh_scene, env_at

needs_embreex = pytest.mark.skipif(importlib.util.find_spec("embreex") is None, reason="needs pip install embreex")


def cameras(scene: Scene, resolution: int | tuple[int, int] = 64, **camera):
    """(world, tiny, embree) on ``scene`` with the same intrinsics; the world has PyBullet's visuals for tiny."""
    width, height = resolution if isinstance(resolution, tuple) else (resolution, resolution)
    config = CameraConfig(width=width, image_height=height, **camera)
    world = World(scene)
    return world, make_renderer("tiny", world, config), make_renderer("embree", world, config)


def random_poses(scene: Scene, n: int, seed: int = 0):
    """``n`` poses (x, y, yaw) on navigable cells of ``scene``, with uniform headings."""
    rng = np.random.default_rng(seed)
    grid = scene.navigability()
    cells = np.argwhere(grid.navigable)
    for row, col in cells[rng.choice(len(cells), n, replace=False)]:
        x, y = grid.to_world(row, col)
        yield float(x), float(y), float(rng.uniform(-np.pi, np.pi))


def within(a: np.ndarray, b: np.ndarray, tolerance: float = 0.03) -> float:
    return float(np.mean(np.abs(a - b) <= tolerance))


@needs_embreex
@pytest.mark.parametrize("as_meshes", [True, False], ids=["meshes", "boxes"])
def test_depth_agrees_with_the_tiny_renderer(two_rooms, as_meshes):
    scene = mesh_scene(two_rooms) if as_meshes else two_rooms
    assert bool(scene.meshes) == as_meshes
    world, tiny, embree = cameras(scene, 64)
    for pose in random_poses(scene, 6):
        assert within(tiny.render(*pose).depth, embree.render(*pose).depth) >= 0.98
    world.close()


@needs_embreex
def test_rgb_follows_the_tiny_renderers_shading(two_rooms):
    """On boxes the colours come out as the TinyRenderer's to one grey level; on meshes too, but where two
    coplanar floors fight (the mesh scene's floor lies on the rooms' floor slabs)."""
    world, tiny, embree = cameras(two_rooms, (48, 32))
    for pose in random_poses(two_rooms, 4, seed=1):
        a, b = tiny.render(*pose, rgb=True).rgb, embree.render(*pose, rgb=True).rgb
        assert np.mean(np.abs(a.astype(int) - b).max(axis=2) <= 1) >= 0.99
    world.close()
    from skena_bench.sim.embree_render import scene_triangles

    scene = mesh_scene(two_rooms)
    world, tiny, embree = cameras(scene, 48)
    floor = np.append(scene_triangles(scene).labels == "floor", False)  # the last: rays that hit nothing
    for pose in random_poses(scene, 4, seed=2):
        a, b = tiny.render(*pose, rgb=True).rgb, embree.render(*pose, rgb=True).rgb
        agree = np.abs(a.astype(int) - b).max(axis=2) <= 1
        off_floor = ~floor[embree.triangle_ids(*pose)]
        assert off_floor.mean() > 0.3 and agree[off_floor].mean() >= 0.99
    world.close()


@needs_embreex
def test_a_wall_straight_ahead_reads_its_distance_on_every_pixel(empty_room):
    """Z-depth, not the ray's length: every pixel that sees the wall 3 m ahead reads 3 m."""
    from skena_bench.sim.embree_render import pixel_offsets

    config = CameraConfig(width=64, image_height=48)
    world = World(empty_room, visuals=False)
    depth = make_renderer("embree", world, config).render(5.0, 3.0, 0.0).depth[..., 0]
    right, up = (a.reshape(48, 64) for a in pixel_offsets(config))
    on_wall = (np.abs(up * 3.0 + config.height - 1.25) < 1.2) & (np.abs(right * 3.0) < 2.9)
    assert on_wall.sum() > 0.5 * on_wall.size
    np.testing.assert_allclose(depth[on_wall], 3.0, atol=1e-4)
    assert depth[23, 32] == pytest.approx(3.0, abs=1e-5)  # the optical axis: row H/2 - 1, column W/2
    world.close()


@needs_embreex
def test_depth_is_clipped_to_the_cameras_range(empty_room):
    world = World(empty_room, visuals=False)
    near = make_renderer("embree", world, CameraConfig(width=32, image_height=32))
    assert near.render(7.7, 3.0, 0.0).depth[15, 16, 0] == pytest.approx(0.5)  # a wall 0.3 m ahead reads min_depth
    narrow = make_renderer("embree", world, CameraConfig(width=32, image_height=32, min_depth=1.0, max_depth=2.0))
    depth = narrow.render(5.0, 3.0, 0.0).depth
    assert depth.min() >= 1.0 and depth.max() <= 2.0
    assert depth[15, 16, 0] == pytest.approx(2.0)  # the wall 3 m ahead lies beyond max_depth
    world.close()


@needs_embreex
def test_rays_into_nothing_read_max_depth_and_the_background():
    scene = Scene(name="one-box", walls=(Box(0, 0, 0, 1, 1, 1),))
    world, tiny, embree = cameras(scene, 32)
    frame = embree.render(5.0, 5.0, 0.0, rgb=True)  # outside the scene's floor and ceiling, looking away
    assert np.all(frame.depth == 5.0) and np.all(frame.rgb == 255)
    assert np.array_equal(tiny.render(5.0, 5.0, 0.0, rgb=True).rgb, frame.rgb)
    world.close()


@needs_embreex
def test_back_faces_are_culled_as_the_tiny_renderer_culls_them():
    """A one-sided quad 3 m ahead: seen when its winding faces the camera, seen through (the wall 8 m off reads
    max_depth) when it faces away; both renderers agree on each."""
    v = np.array([[3, -1, 0], [3, 1, 0], [3, 1, 2], [3, -1, 2]], dtype=float)
    away = np.array([[0, 1, 2], [0, 2, 3]])  # normal +x
    for faces, expected in ((away, 5.0), (away[:, ::-1], 3.0)):
        scene = Scene(name="quad", meshes=(Mesh(v, faces, color=(0.2, 0.4, 0.8)),), walls=(Box(8, -5, 0, 8.1, 5, 2.5),))
        world, tiny, embree = cameras(scene, 32)
        a, b = tiny.render(0.0, 0.0, 0.0, rgb=True), embree.render(0.0, 0.0, 0.0, rgb=True)
        assert b.depth[15, 16, 0] == pytest.approx(expected, abs=1e-4)
        assert within(a.depth, b.depth) == 1.0
        assert np.abs(a.rgb.astype(int) - b.rgb).max() <= 1
        world.close()


@needs_embreex
def test_frames_have_the_declared_shapes_and_types():
    world = World(cube_mesh_scene(), visuals=False)
    embree = make_renderer("embree", world, CameraConfig(width=48, image_height=32))
    frame = embree.render(3.0, 1.5, np.pi, rgb=True)
    assert frame.depth.shape == (32, 48, 1) and frame.depth.dtype == np.float32
    assert frame.rgb.shape == (32, 48, 3) and frame.rgb.dtype == np.uint8
    assert embree.render(3.0, 1.5, np.pi).rgb is None
    raw = embree.render_raw(3.0, 1.5, np.pi)
    assert np.array_equal(raw, frame.depth)
    embree.close()
    world.close()


def test_found_by_name_in_the_registry():
    cls = renderer_class("embree")
    assert cls.__name__ == "EmbreeCamera" and cls.supports_rgb and not cls.needs_world_visuals
    assert "embree" in RENDERERS and "embree (" in renderer_help()


def test_boxes_become_outward_facing_triangles_with_the_worlds_floor_and_ceiling(two_rooms):
    from skena_bench.sim.embree_render import drawn_boxes, scene_triangles

    boxes = drawn_boxes(two_rooms)
    assert [b.label for b in boxes[-3:]] == ["floor", "floor", "ceiling"]  # one floor per room, then the ceiling
    assert boxes[-1].z0 == two_rooms.ceiling_height and boxes[-2].z1 == 0.0
    tris = scene_triangles(two_rooms)
    assert tris.faces.shape == (12 * len(boxes), 3)
    corners = tris.vertices[tris.faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    centres = np.repeat(np.array([b.center for b in boxes]), 12, axis=0)
    assert np.all(np.einsum("ij,ij->i", normals, corners.mean(axis=1) - centres) > 0)
    np.testing.assert_allclose(tris.normals[:, 0], normals / np.linalg.norm(normals, axis=1, keepdims=True))


@needs_embreex
def test_works_through_the_env_on_a_val_split():
    from skena_bench.env import SkeNaEnv

    tiny = SkeNaEnv(split="val_seen_low", resolution=32, rgb=True)
    embree = SkeNaEnv(split="val_seen_low", renderer="embree", resolution=32, rgb=True)
    o1, _ = tiny.reset(options={"episode_index": 3})
    o2, _ = embree.reset(options={"episode_index": 3})
    for action in (1, 2, 1, 3, 1):
        assert within(o1["depth"], o2["depth"]) >= 0.98
        assert o2["rgb"].shape == (32, 32, 3) and o2["rgb"].dtype == np.uint8
        o1, *_ = tiny.step(action)
        o2, *_ = embree.step(action)
    assert tiny.position == embree.position
    tiny.close()
    embree.close()


@needs_embreex
def test_works_through_the_env_on_a_mesh_scene():
    """The test cube's triangles face inwards: both renderers cull its near face and see its far one (x = 1,
    2.2 m ahead); wound outwards, its near face (x = 2) reads 1.2 m."""
    inward = cube_mesh_scene()
    mesh = inward.meshes[0]
    outward = Scene(name="outward", meshes=(Mesh(mesh.vertices, mesh.faces[:, ::-1]),), walls=inward.walls)
    for scene, expected in ((inward, 2.2), (outward, 1.2)):
        observations = []
        for renderer in ("tiny", "embree"):
            env, obs, _ = env_at(scene, (3.2, 1.5), np.pi, (0.5, 0.5), renderer=renderer, resolution=32)
            observations.append(obs["depth"])
            env.close()
        assert centre_depth({"depth": observations[1]}) == pytest.approx(expected, abs=0.01)
        assert within(*observations) >= 0.98


def test_a_missing_embreex_is_a_clear_error(monkeypatch, empty_room):
    from skena_bench.env import SkeNaEnv
    from skena_bench.sim.embree_render import EmbreeCamera

    monkeypatch.setitem(sys.modules, "embreex", None)  # ``import embreex`` now raises ImportError
    with pytest.raises(InvalidArgument, match="renderer='embree' needs .*pip install embreex"):
        EmbreeCamera.check_scene(empty_room)
    world = World(empty_room, visuals=False)
    with pytest.raises(InvalidArgument, match="pip install embreex"):
        EmbreeCamera(world, CameraConfig())
    world.close()
    env = SkeNaEnv(renderer="embree", resolution=32)  # the table finds the class without embreex
    with pytest.raises(InvalidArgument, match="pip install embreex"):
        env.reset(seed=0)
    assert env.world is None  # refused before any world was built


def test_importing_the_package_or_the_renderer_does_not_import_embreex():
    code = (
        "import sys, skena_bench, skena_bench.env, skena_bench.sim.embree_render, skena_bench.bench; "
        "sys.exit('embreex' in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@needs_embreex
def test_bench_times_the_renderers_on_a_subdivided_mesh_scene(monkeypatch):
    from skena_bench import bench
    from skena_bench.bench import bench_resolution, dense_mesh_scene, format_report, run_benchmark

    scene = dense_mesh_scene(0, 4000)
    assert sum(len(m.faces) for m in scene.meshes) >= 4000 and not scene.walls and not scene.obstacles
    row = bench_resolution(32, 5, 0, "embree", scene)
    assert row["scene"] == scene.name and row["env_steps_per_s"] > 0
    memory = {"after_imports_mb": 1.0, "one_env_mb": 2.0, "per_extra_env_mb": 1.0}
    monkeypatch.setattr(bench, "bench_memory", lambda renderer: {"renderer": renderer, **memory})
    report = run_benchmark((32,), 3, renderers=("embree",), worker_episodes=0, agreement_scenes=0,
                           reset_episodes=0, mesh_triangles=4000)  # fmt: skip
    assert report["scene"] == {"name": "proc-00000", "triangles": sum(len(m.faces) for m in scene.meshes)}
    assert "renderers timed on proc-00000 as triangle meshes" in format_report(report)
