"""The sketch pipeline, stage by stage, on scenes built in the test."""

import math

import cv2
import numpy as np
import pytest

from skena_bench.scenes.types import Box, Scene
from skena_bench.sketch import GOAL_COLOR, START_COLOR, SketchConfig, SketchQualityError, draw_sketch, stages
from skena_bench.sketch.occupancy import denoise, occupancy_map
from skena_bench.sketch.region import segment_rooms
from skena_bench.sketch.route import route
from skena_bench.sketch.user import MarkerError, find_markers, import_user_sketch, load_user_sketch
from tests.conftest import HEIGHT, box_room, make_episode, outer_walls, user_drawing


@pytest.fixture
def three_rooms() -> Scene:
    """Three 4 m x 4 m rooms in a row, doors at y in [1, 2] (x = 4) and y in [2.5, 3.4] (x = 8)."""
    walls = outer_walls(0, 0, 12, 4)
    walls += [Box(3.95, 0, 0, 4.05, 1.0, HEIGHT), Box(3.95, 2.0, 0, 4.05, 4, HEIGHT)]
    walls += [Box(7.95, 0, 0, 8.05, 2.5, HEIGHT), Box(7.95, 3.4, 0, 8.05, 4, HEIGHT)]
    rooms = (
        box_room(0, 0, 4, 4, 0, "bedroom"),
        box_room(4, 0, 8, 4, 1, "corridor"),
        box_room(8, 0, 12, 4, 2, "kitchen"),
    )
    return Scene(name="test-three", walls=tuple(walls), obstacles=(Box(1.8, 1.8, 0, 2.2, 2.2, 0.7, label="stool"),),
                 rooms=rooms)  # fmt: skip


def test_denoise_drops_scattered_obstacles_and_keeps_walls(three_rooms):
    occ = occupancy_map(three_rooms)
    assert not occ.is_free(2.0, 2.0)  # the stool is in the raw occupancy
    layout = denoise(occ)
    assert layout.is_free(2.0, 2.0)  # ... and dropped as a scattered obstacle
    assert not layout.is_free(6.0, 0.0) and not layout.is_free(4.0, 3.0)  # walls stay
    assert layout.is_free(4.0, 1.5)  # doorways stay open


def test_denoise_keeps_only_the_largest_free_region():
    walls = outer_walls(0, 0, 8, 5) + outer_walls(10, 0, 12, 2)  # a sealed 2 m x 2 m closet beside
    scene = Scene(name="sealed", walls=tuple(walls), rooms=(box_room(0, 0, 8, 5), box_room(10, 0, 12, 2, 1)))
    layout = denoise(occupancy_map(scene))
    assert layout.is_free(4.0, 2.5) and not layout.is_free(11.0, 1.0)


def test_route_goes_through_the_doorways(three_rooms):
    layout = denoise(occupancy_map(three_rooms))
    path = route(layout, (1.0, 3.0), (11.0, 1.0))
    at_first_wall = path[np.abs(path[:, 0] - 4.0) < 0.03]
    assert np.all((at_first_wall[:, 1] > 1.0) & (at_first_wall[:, 1] < 2.0))
    length = np.sum(np.hypot(*np.diff(path, axis=0).T))
    geodesic = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0)).geodesic_distance
    # An 8-connected grid path is at most 8 % longer than the true shortest path.
    assert geodesic <= length <= 1.08 * geodesic
    with pytest.raises(ValueError, match="not on the scene's free layout"):
        route(layout, (-3.0, 1.0), (11.0, 1.0))


def test_region_keeps_crossed_rooms_whole_and_drops_the_rest(three_rooms):
    near = make_episode(three_rooms, (1.0, 3.0), 0.0, (6.0, 3.0))
    st = stages(three_rooms, near)
    assert st.region.room_ids == (0, 1)
    xmin, _, xmax, _ = st.region.bounds
    assert xmin < 0.0 and 8.0 < xmax < 9.0  # room 1 kept whole, room 2 cropped away
    far = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0))
    assert stages(three_rooms, far).region.room_ids == (0, 1, 2)


def test_rooms_are_segmented_when_the_scene_has_none(three_rooms):
    bare = Scene(name="bare", walls=three_rooms.walls)
    rooms = segment_rooms(denoise(occupancy_map(bare)))
    assert len(rooms) == 3
    centres = sorted(np.mean(r.polygon, axis=0)[0] for r in rooms)
    assert centres == pytest.approx([2.0, 6.0, 10.0], abs=0.5)
    ep = make_episode(bare, (1.0, 3.0), 0.0, (11.0, 1.0))
    assert len(draw_sketch(bare, ep, "high").room_ids) == 3


def marker_colour_at(sketch, key):
    s = sketch.image.shape[0]
    x, y = (getattr(sketch, key) * s).astype(int)
    return sketch.image[y, x].astype(int)


@pytest.mark.parametrize("style", ["low", "high"])
def test_sketch_markers_are_where_the_data_says(three_rooms, style):
    ep = make_episode(three_rooms, (1.0, 3.0), math.pi / 2, (11.0, 1.0))
    sk = draw_sketch(three_rooms, ep, style)
    assert sk.image.shape == (256, 256, 3) and sk.image.dtype == np.uint8
    assert np.abs(marker_colour_at(sk, "start") - START_COLOR).max() < 40
    assert np.abs(marker_colour_at(sk, "goal") - GOAL_COLOR).max() < 40
    assert sk.start.min() >= 0 and sk.start.max() <= 1 and sk.goal[0] > sk.start[0]  # goal is east of the start
    assert abs(math.remainder(sk.heading - math.pi / 2, 2 * math.pi)) < (0.3 if style == "high" else 1e-6)


def test_low_and_high_show_the_same_rooms_in_different_styles(three_rooms):
    ep = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0))
    low, high = draw_sketch(three_rooms, ep, "low"), draw_sketch(three_rooms, ep, "high")
    assert low.room_ids == high.room_ids == (0, 1, 2)
    ink_low = (low.image.min(axis=2) < 128).mean()
    ink_high = (high.image.min(axis=2) < 128).mean()
    assert not np.array_equal(low.image, high.image) and abs(ink_low - ink_high) > 1e-3


def test_high_sketches_are_seeded_and_not_a_template(three_rooms):
    a = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0))
    b = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0))
    b = type(b)(**{**b.__dict__, "episode_id": "another"})
    assert np.array_equal(draw_sketch(three_rooms, a, "high").image, draw_sketch(three_rooms, a, "high").image)
    assert not np.array_equal(draw_sketch(three_rooms, a, "high").image, draw_sketch(three_rooms, b, "high").image)
    assert not np.array_equal(draw_sketch(three_rooms, a, "high", seed=0).image,
                              draw_sketch(three_rooms, a, "high", seed=1).image)  # fmt: skip


def test_more_rooms_more_strokes(three_rooms):
    two = draw_sketch(three_rooms, make_episode(three_rooms, (1.0, 3.0), 0.0, (6.0, 3.0)), "high")
    three = draw_sketch(three_rooms, make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0)), "high")
    assert three.strokes > two.strokes


def test_failed_checks_are_regenerated_then_reported(three_rooms):
    ep = make_episode(three_rooms, (1.0, 3.0), 0.0, (11.0, 1.0))
    with pytest.raises(SketchQualityError, match="buried"):
        draw_sketch(three_rooms, ep, "high", config=SketchConfig(max_marker_ink=-1.0, max_attempts=3))


def test_user_sketch_markers_are_found():
    m = find_markers(user_drawing())
    assert m.start * [400, 300] == pytest.approx([80, 220], abs=2)
    assert m.goal * [400, 300] == pytest.approx([320, 70], abs=2)
    assert m.heading == pytest.approx(math.pi / 2, abs=0.15)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"purple": 0}, "no purple"), ({"blue": 0}, "no blue"), ({"blue": 2}, "ambiguous"), ({"purple": 2}, "ambiguous")],
)
def test_user_sketch_errors_say_what_is_wrong(kwargs, message):
    with pytest.raises(MarkerError, match=message):
        find_markers(user_drawing(**kwargs))


def test_user_sketch_import_round_trip(tmp_path):
    path = tmp_path / "mine.png"
    cv2.imwrite(str(path), cv2.cvtColor(user_drawing(arrow=False), cv2.COLOR_RGB2BGR))
    with pytest.raises(MarkerError, match="--heading"):
        import_user_sketch(path, tmp_path / "store", "val_seen_high", "val_seen-00001")
    import_user_sketch(path, tmp_path / "store", "val_seen_high", "val_seen-00001", heading_degrees=90)
    image, meta = load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00001")
    assert image.shape == (256, 256, 3)  # padded square, stored at the env's sketch size
    assert meta["sketch_heading"] == pytest.approx(math.pi / 2)
    assert load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00002") is None
    assert not list((tmp_path / "store" / "val_seen_high").glob("*.original.*"))
    import_user_sketch(path, tmp_path / "kept", "val_seen_high", "val_seen-00001", 90, size=512, keep_original=True)
    image, meta = load_user_sketch(tmp_path / "kept", "val_seen_high", "val_seen-00001")
    assert image.shape == (512, 512, 3)
    assert (tmp_path / "kept" / "val_seen_high" / meta["original_file"]).read_bytes() == path.read_bytes()


def test_transparent_drawings_are_put_on_white_paper(tmp_path):
    rgba = np.zeros((300, 400, 4), np.uint8)  # a drawing app's transparent background
    drawing = user_drawing()
    ink = drawing.min(axis=2) < 250
    rgba[ink, :3], rgba[ink, 3] = drawing[ink], 255
    path = tmp_path / "transparent.png"
    cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    import_user_sketch(path, tmp_path / "store", "val_seen_high", "val_seen-00001")
    image, meta = load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00001")
    assert image[0, 0].tolist() == [255, 255, 255]
    assert meta["sketch_goal"] == pytest.approx([320 / 400, (70 + 50) / 400], abs=0.01)


def test_a_huge_scan_is_imported_in_bounded_memory(tmp_path):
    """A 10000 x 10000 scan: downscaled on import, so the process stays far below the 4.5 GB a full-size pass took."""
    import subprocess
    import sys

    big = cv2.resize(user_drawing(), (10000, 7500), interpolation=cv2.INTER_NEAREST)
    path = tmp_path / "scan.png"
    cv2.imwrite(str(path), cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    del big
    # VmHWM, the peak of this process's own memory: ru_maxrss would also count the forking pytest's pages
    code = (
        "import re; from pathlib import Path; from skena_bench.sketch.user import import_user_sketch; "
        f"import_user_sketch({str(path)!r}, {str(tmp_path / 'store')!r}, 'val_seen_high', 'val_seen-00001'); "
        "print(re.search(r'VmHWM:\\s+(\\d+) kB', Path('/proc/self/status').read_text()).group(1))"
    )
    peak_kb = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert peak_kb < 900_000, f"peak {peak_kb / 1e6:.2f} GB"
    image, meta = load_user_sketch(tmp_path / "store", "val_seen_high", "val_seen-00001")
    assert image.shape == (256, 256, 3)
    assert meta["sketch_start"] == pytest.approx([80 / 400, (220 + 50) / 400], abs=0.01)
