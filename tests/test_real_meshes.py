"""Meshes as real models come: floors cut into many triangles, closed rooms seen from inside, ceilings, other units
and up axes, and the import report a user checks before building episodes.

Every model here is made in the test from a procedural apartment or a box room whose box scene is known, and must
give that box scene's navigable grid (IoU >= 0.98, the importer's target)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from skena_bench.cli import main
from skena_bench.config import TaskConfig
from skena_bench.scenes import Box, Room, Scene, generate_apartment
from skena_bench.scenes.grid import navigability_grid
from skena_bench.scenes.import_config import ImportOptions, MeshImportError
from skena_bench.scenes.import_report import StoreyReport
from skena_bench.scenes.meshes import FLOOR_STYLES, export_scene, floor_triangles, scene_trimesh
from skena_bench.scenes.scene_import import import_mesh
from tests.test_scene_import import iou

TASK = TaskConfig()


@pytest.fixture(scope="module")
def apartment() -> Scene:
    return generate_apartment(7)


@pytest.mark.parametrize("style", FLOOR_STYLES)
def test_a_floor_cut_any_way_gives_the_box_scenes_navigable_space(apartment, tmp_path, style):
    """The floor mask is the union of the floor's triangles: a fan, shared edges and overlapping duplicates fill
    it as one quad does (one even-odd fill over them all cancelled overlaps and left diagonal holes)."""
    path = tmp_path / f"{style}.obj"
    scene_trimesh(apartment, floor=style).export(path)
    [scene], _ = import_mesh(path, ImportOptions(up="z"))
    assert iou(navigability_grid(apartment), navigability_grid(scene)) >= 0.98


def box_room() -> tuple[trimesh.Trimesh, Scene]:
    """A 10 x 8 x 3 m room as one closed shell seen from inside (walls, floor and ceiling; negative volume) with
    two inner walls, solid boxes; and the box scene it is (its outer walls outside the shell). Offset by ``D`` so
    that no face lies exactly on a grid cell's edge, where the box and the mesh rasterisers settle the tie on
    opposite sides (one cell, 3 % of this room's IoU; neither is wrong, both are conservative)."""
    d = D
    shell = trimesh.creation.box(bounds=[[d, d, 0], [10 + d, 8 + d, 3]])
    shell.invert()
    inner = [Box(4 + d, d, 0, 4.1 + d, 5 + d, 3), Box(7 + d, 3 + d, 0, 7.1 + d, 8 + d, 3)]
    mesh = trimesh.util.concatenate([shell, *(trimesh.creation.box(bounds=[[b.x0, b.y0, b.z0], [b.x1, b.y1, b.z1]])
                                              for b in inner)])  # fmt: skip
    t = 0.12
    outer = [Box(d - t, d - t, 0, 10 + d + t, d, 3), Box(d - t, 8 + d, 0, 10 + d + t, 8 + d + t, 3),
             Box(d - t, d, 0, d, 8 + d, 3), Box(10 + d, d, 0, 10 + d + t, 8 + d, 3)]  # fmt: skip
    inside = Room(id=0, type="room", polygon=((d, d), (10 + d, d), (10 + d, 8 + d), (d, 8 + d)))
    return mesh, Scene(name="room", walls=(*outer, *inner), rooms=(inside,))


D = 0.013
"""Metres the box room is offset by (``box_room``)."""


@pytest.mark.parametrize(("up", "scale"), [("z", 1.0), ("y", 1.0), ("z", 100.0)])
def test_a_closed_room_with_a_ceiling_imports_as_the_room_it_is(tmp_path, up, scale):
    """Inverted shells are surfaces, not solids: the rooms stay free and the walls block (filled as a solid, the
    room came out solid and its walls free). Its ceiling is above the agent and said to be ignored. z up and y up,
    metres and centimetres (``--scale 0.01``)."""
    mesh, boxes = box_room()
    assert mesh.volume < 0 or not mesh.is_watertight  # the shell is seen from inside
    mesh.apply_scale(scale)
    if up == "y":  # (x, y, z) z up -> (x, z, -y): y up, as glTF has it
        mesh.apply_transform(np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float))
    path = tmp_path / "room.obj"
    mesh.export(path)
    reports: list[StoreyReport] = []
    [scene], _ = import_mesh(path, ImportOptions(up=up, scale=1 / scale), reports)
    assert iou(navigability_grid(boxes), navigability_grid(scene)) >= 0.98
    [report] = reports
    assert report.refusal is None and any("a ceiling" in item for item in report.ignored)
    assert report.floor_area == pytest.approx(80.0, rel=0.03)


def test_a_ceiling_slab_is_no_storey(apartment, tmp_path):
    """The top of a ceiling slab faces up 2.8 m above the floor, but nothing stands on it: one storey, said so."""
    path = export_scene(apartment, tmp_path / "ceiling.glb", up="y", ceiling=True)
    [scene], notes = import_mesh(path)
    assert any("2.79 m is a roof, a ceiling's top or an attic, not a storey" in n for n in notes)
    assert iou(navigability_grid(apartment), navigability_grid(scene)) >= 0.98
    lower = scene_trimesh(apartment, ceiling=True)  # two such storeys stacked are still two
    upper = lower.copy()
    upper.apply_translation([0.0, 0.0, 3.0])
    (tmp_path / "two.obj").write_text("")
    trimesh.util.concatenate([lower, upper]).export(tmp_path / "two.obj")
    assert len(import_mesh(tmp_path / "two.obj", ImportOptions(up="z"))[0]) == 2


def test_the_report_measures_islands_and_floor_outside_the_walls(tmp_path, capsys):
    """A room walled off (a closed door) is an island named by its room; a floor slab overhanging the walls by
    2 m is navigable floor outside the walls, flagged; the navigable area is within 10 % of the free floor shrunk
    by the agent's radius; the figure is written beside the scene."""
    h, t = 2.6, 0.1
    walls = (
        Box(-t, -t, 0, 12 + t, 0, h), Box(-t, 6, 0, 12 + t, 6 + t, h), Box(-t, 0, 0, 0, 6, h),
        Box(12, 0, 0, 12 + t, 6, h), Box(8, 0, 0, 8 + t, 6, h),  # the right room closed off: an island
    )  # fmt: skip
    house = Scene(name="house", walls=walls)
    mesh = scene_trimesh(house, floor=False)
    v, f = floor_triangles((-t, -2.0, 12 + t, 6 + t), "quad")  # the floor overhangs the front wall by 2 m
    trimesh.util.concatenate([mesh, trimesh.Trimesh(v, f, process=False)]).export(tmp_path / "house.obj")
    assert main(["scenes", "import", str(tmp_path / "house.obj"), "--up", "z", "--out", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    reports: list[StoreyReport] = []
    [scene], _ = import_mesh(tmp_path / "house.obj", ImportOptions(up="z"), reports)
    [report] = reports
    main_region, *islands = report.regions
    assert len(islands) == 2  # the closed room, and the strip in front of the house
    strip = min(islands, key=lambda i: i.area)  # 12 x 2 m, less the agent's margins
    closed = max(islands, key=lambda i: i.area)  # 3.9 x 6 m, less the margins
    assert 8 < strip.area < 24 and 12 < closed.area < 23.4
    assert strip.outside_walls == pytest.approx(strip.area) and main_region.outside_walls == 0
    assert closed.rooms and all(scene.rooms[r] for r in closed.rooms) and closed.outside_walls == 0
    assert abs(report.navigable_area - report.shrunk_area) <= 0.1 * report.shrunk_area
    assert "island of" in out and "outside the walls" in out and "navigable" in out
    assert (tmp_path / "s" / "house.import.png").stat().st_size > 1000


def test_a_refusal_names_its_cause_and_prints_the_report(tmp_path, capsys):
    """A model too small for metres is told to use --scale; one whose floor lies under a solid slab at the agent's
    height is told so, not to check its scale; both print the report and write the figure."""
    tiny = scene_trimesh(generate_apartment(7))
    tiny.apply_scale(0.01)  # metres read as centimetres' worth
    tiny.export(tmp_path / "tiny.obj")
    with pytest.raises(MeshImportError, match=r"pass --scale"):
        import_mesh(tmp_path / "tiny.obj", ImportOptions(up="z", min_floor_area=0.001))
    slab = Scene(name="slab", obstacles=(Box(0, 0, 0.3, 10, 8, 0.6),), walls=(Box(-0.1, -0.1, 0, 10.1, 0, 2.5),))
    export_scene(slab, tmp_path / "slab.obj")
    code = main(["scenes", "import", str(tmp_path / "slab.obj"), "--up", "z", "--out", str(tmp_path / "s")])
    captured = capsys.readouterr()
    assert code == 2
    assert "under geometry between the step height and the agent's height" in captured.err
    assert "--scale" not in captured.err
    assert "REFUSED" in captured.out and "cause:" in captured.out
    assert "slab.obj: 1 floor(s) at 0.00 m" in captured.out  # the notes on the file, printed on refusal too
    assert (tmp_path / "s" / "slab.import.png").is_file()
