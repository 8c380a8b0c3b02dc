"""The high-abstraction style of pipeline v2: each room at its own scale, doorways sometimes closed, walls merged,
small rooms left out; low sketches unchanged; markers with or without the heading arrow."""

from __future__ import annotations

import hashlib
import math

import cv2
import numpy as np
import pytest

from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, sample_episode
from skena_bench.scenes.procedural import cached_apartment, generate_apartment
from skena_bench.scenes.types import Box, Scene
from skena_bench.sketch import START_COLOR, SketchConfig, SketchQualityError, SketchStyle, draw_sketch, stages
from skena_bench.sketch.markers import MarkerStyle, marker_radius
from skena_bench.sketch.pipeline import _quality_problem
from skena_bench.sketch.reading import goal_read_off, marker_pixels, true_goal
from skena_bench.sketch.styles import HighStyle, drawn_rooms, drawn_walls, high_walls, merge_collinear
from skena_bench.sketch.transform import Distortion, distorted
from skena_bench.sketch.warp import AxisMap, AxisWarp
from tests.conftest import HEIGHT, box_room, make_episode, outer_walls

V1_HIGH = SketchConfig(distortion=Distortion(room_scale=(1.0, 1.0)))
"""High sketches under one global distortion only: the mapping of pipeline v1's high style."""


def canvas_polygon(sketch, room) -> np.ndarray:
    """A room's outline as the sketch maps it, canvas pixels."""
    return sketch.transform.curve(np.asarray(room.polygon, dtype=np.float64), closed=True)


def filled(polygon: np.ndarray, size: int = 256) -> np.ndarray:
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(polygon * 16).astype(np.int32)], 1, shift=4)
    return mask.astype(bool)


# Low sketches of pipeline v1 (commit b6f3ecf): sha256 of the image bytes, then the heading as drawn.
V1_LOW = {
    "two-rooms": ("47d9269fb0233f06bcf1887ef6c14a1b02f54df7372821f847a56ba8d54ca181", 0.2999999999999969),
    "proc-3": ("9ffddff61c57f7cac996502d6bd321f7a7855d9875b7f3390992546330a1127a", 0.3500000000000005),
    "proc-3-128px": ("e0185cddd5aa00d4fd6b5e9a3b6235408d9da28d099eee5b65cba73eb7dd8482", 2.0000000000000013),
}


def test_low_sketches_are_byte_for_byte_those_of_pipeline_v1(two_rooms):
    apartment = generate_apartment(3)
    cases = {
        "two-rooms": (two_rooms, (1.0, 1.0), 0.3, (8.5, 1.5), 256),
        "proc-3": (apartment, (3.925, 0.375), 0.35, (5.025, 4.775), 256),
        "proc-3-128px": (apartment, (3.925, 0.375), 2.0, (5.025, 4.775), 128),
    }
    for name, (scene, start, heading, goal, size) in cases.items():
        sketch = draw_sketch(scene, make_episode(scene, start, heading, goal), "low", config=SketchConfig(size=size))
        assert (hashlib.sha256(sketch.image.tobytes()).hexdigest(), sketch.heading) == V1_LOW[name], name


def test_a_high_sketch_is_a_function_of_episode_style_and_seed(two_rooms):
    ep = make_episode(two_rooms, (1.0, 1.0), 0.3, (8.5, 1.5))
    a, b = draw_sketch(two_rooms, ep, "high", seed=4), draw_sketch(two_rooms, ep, "high", seed=4)
    assert a.image.tobytes() == b.image.tobytes() and a.transform == b.transform and a.heading == b.heading
    assert draw_sketch(two_rooms, ep, "high", seed=5).image.tobytes() != a.image.tobytes()
    assert a.transform.pre is not None  # rooms rescaled one by one
    assert draw_sketch(two_rooms, ep, "high", config=V1_HIGH).transform.pre is None


def test_two_rooms_of_one_size_are_drawn_at_different_sizes(two_rooms):
    ep = make_episode(two_rooms, (1.0, 1.0), 0.3, (8.5, 1.5))
    ratios = {}
    for name, config in (("v2", SketchConfig()), ("v1", V1_HIGH)):
        ratios[name] = []
        for seed in range(40):
            sketch = draw_sketch(two_rooms, ep, "high", seed=seed, config=config)
            left, right = (cv2.contourArea(canvas_polygon(sketch, r).astype(np.float32)) for r in two_rooms.rooms)
            ratios[name].append(left / right)
    outside = [not 0.8 <= r <= 1.25 for r in ratios["v2"]]
    assert np.mean(outside) > 0.6
    assert all(0.8 <= r <= 1.25 for r in ratios["v1"])  # one global distortion keeps relative size


def episodes(count: int) -> list:
    """``count`` episodes of the seen procedural scenes, one scene after the other."""
    out = []
    for i in range(count):
        scene = cached_apartment(SEEN_SCENE_SEEDS[i % len(SEEN_SCENE_SEEDS)])
        out.append((scene, sample_episode(scene, scene.navigability(), np.random.default_rng([7, i]), f"hs-{i}")))
    return out


@pytest.fixture(scope="module")
def drawn() -> list[tuple[Scene, object, dict]]:
    """38 procedural episodes, each drawn low, high under v1's global distortion, and high as now."""
    out = []
    for scene, ep in episodes(42):
        st = stages(scene, ep)
        try:
            sketches = {
                "low": draw_sketch(scene, ep, "low", stage_data=st),
                "v1": draw_sketch(scene, ep, "high", config=V1_HIGH, stage_data=st),
                "v2": draw_sketch(scene, ep, "high", stage_data=st),
            }
        except SketchQualityError:  # a low sketch that fails its checks: the dataset drops such episodes too
            continue
        out.append((scene, ep, sketches))
    assert len(out) >= 38
    return out[:38]


def test_the_pixels_per_metre_of_high_sketches_vary_across_episodes(drawn):
    """The start-goal line's pixels per metre, across episodes, spreads wider with the per-room rescaling, and so
    does the part of it the style adds (its ratio to the same episode's low sketch). Most of the spread is the crop's
    (a sketch fills its canvas whatever the region's size), and the canvas fit renormalises every sketch, so the
    per-room factors show only partly in the length of the line between two markers."""
    metres = np.array([ep.euclidean_distance for _, ep, _ in drawn])
    ppm = {name: np.array([marker_pixels(sk[name]) for _, _, sk in drawn]) / metres for name in ("low", "v1", "v2")}

    def cv(x: np.ndarray) -> float:
        return float(x.std() / x.mean())

    # measured here: 0.267 against 0.245 (low) and 0.230 (v1); the style's own part 0.112 against 0.086
    assert cv(ppm["v2"]) > cv(ppm["low"]) and cv(ppm["v2"]) > cv(ppm["v1"])
    assert cv(ppm["v2"] / ppm["low"]) > 1.2 * cv(ppm["v1"] / ppm["low"])


def test_a_reader_trusting_the_scale_misplaces_the_goal_more_on_high_sketches(drawn):
    """The goal read off the markers at one scale for all sketches (the low sketches' median pixels per metre)."""
    truth = np.array([true_goal(ep) for _, ep, _ in drawn])
    metres = np.array([ep.euclidean_distance for _, ep, _ in drawn])
    k = float(np.median([marker_pixels(sk["low"]) for _, _, sk in drawn] / metres))
    error = {
        name: np.linalg.norm(np.array([goal_read_off(sk[name], k) for _, _, sk in drawn]) - truth, axis=1)
        for name in ("low", "v1", "v2")
    }
    # measured here: 1.11 m (low), 1.34 m (v1), 1.85 m (v2) on average
    assert (error["v2"] - error["low"]).mean() > 0.3 and (error["v2"] - error["v1"]).mean() > 0.2
    assert (error["v2"] > error["low"]).mean() > 0.6


def test_rooms_that_share_a_wall_still_share_it_and_markers_stay_in_their_rooms(drawn):
    pairs = 0
    for scene, ep, sketches in drawn:
        sk = sketches["v2"]
        shown = [r for r in scene.rooms if r.id in sk.room_ids]
        masks = {r.id: filled(canvas_polygon(sk, r)) for r in shown}
        for i, a in enumerate(shown):
            for b in shown[i + 1 :]:
                if shared_wall(np.asarray(a.polygon), np.asarray(b.polygon)) < 0.5:
                    continue
                pairs += 1
                grown = cv2.dilate(masks[a.id].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
                assert (grown & masks[b.id]).sum() >= 5, (ep.episode_id, a.id, b.id)  # they touch ...
                shrunk = [cv2.erode(masks[k].astype(np.uint8), np.ones((3, 3), np.uint8)) for k in (a.id, b.id)]
                assert not (shrunk[0] & shrunk[1]).any()  # ... and do not overlap (filled edges share a pixel row)
        for point, marker in ((ep.start_position, sk.start), (ep.goal_position, sk.goal)):
            room = next(r for r in shown if inside(np.asarray(r.polygon), point))
            assert cv2.pointPolygonTest(canvas_polygon(sk, room).astype(np.float32), tuple(marker * 256), True) > -1
    assert pairs >= 30


def shared_wall(a: np.ndarray, b: np.ndarray) -> float:
    """Length of the axis-aligned edges two rectangles-like polygons share, metres."""
    total = 0.0
    for p, q in zip(a, np.roll(a, -1, axis=0)):
        for r, s in zip(b, np.roll(b, -1, axis=0)):
            for axis in (0, 1):
                other = 1 - axis
                if p[axis] == q[axis] == r[axis] == s[axis]:
                    lo = max(min(p[other], q[other]), min(r[other], s[other]))
                    hi = min(max(p[other], q[other]), max(r[other], s[other]))
                    total += max(0.0, hi - lo)
    return total


def inside(polygon: np.ndarray, point: tuple[float, float]) -> bool:
    return cv2.pointPolygonTest(polygon.astype(np.float32), (float(point[0]), float(point[1])), False) >= 0


def test_the_heading_is_drawn_through_the_whole_warp(two_rooms):
    polys = [np.asarray(r.polygon, dtype=np.float64) for r in two_rooms.rooms]
    points = np.concatenate(polys)
    for seed in range(10):
        t = distorted((-0.5, -0.5, 10.5, 4.5), points, 256, np.random.default_rng(seed), Distortion(), rooms=polys)
        for origin, yaw in (((4.0, 2.0), 0.7), ((5.0, 1.0), 2.5), ((2.0, 3.0), -1.2)):
            step = 1e-5
            a, b = t(np.array([origin, (origin[0] + step * math.cos(yaw), origin[1] + step * math.sin(yaw))]))
            expected = math.atan2(-(b - a)[1], (b - a)[0])
            assert abs(math.remainder(t.heading(origin, yaw) - expected, 2 * math.pi)) < 1e-3


def test_markers_only_draws_no_arrow_and_records_the_heading(two_rooms):
    ep = make_episode(two_rooms, (1.0, 1.0), 0.3, (8.5, 1.5))
    discs = draw_sketch(two_rooms, ep, "high", config=SketchConfig(markers=MarkerStyle(heading_arrow=False)))
    arrow = draw_sketch(two_rooms, ep, "high")
    assert discs.heading == arrow.heading and np.array_equal(discs.start, arrow.start)
    r = marker_radius(256, MarkerStyle())
    for sk, arrow_pixels in ((discs, 0), (arrow, 10)):
        near_blue = np.abs(sk.image.astype(int) - START_COLOR).max(axis=2) < 90
        yy, xx = np.mgrid[0:256, 0:256]
        outside_disc = np.hypot(xx - sk.start[0] * 256, yy - sk.start[1] * 256) > r + 1.5
        if arrow_pixels:
            assert (near_blue & outside_disc).sum() >= arrow_pixels
        else:
            assert (near_blue & outside_disc).sum() == 0


def three_rooms_scene() -> Scene:
    """Three 4 m x 4 m rooms in a row, doors at y in [1, 2] (x = 4) and y in [2.5, 3.4] (x = 8)."""
    walls = outer_walls(0, 0, 12, 4)
    walls += [Box(3.95, 0, 0, 4.05, 1.0, HEIGHT), Box(3.95, 2.0, 0, 4.05, 4, HEIGHT)]
    walls += [Box(7.95, 0, 0, 8.05, 2.5, HEIGHT), Box(7.95, 3.4, 0, 8.05, 4, HEIGHT)]
    rooms = (box_room(0, 0, 4, 4, 0), box_room(4, 0, 8, 4, 1), box_room(8, 0, 12, 4, 2))
    return Scene(name="test-three", walls=tuple(walls), rooms=rooms)


def test_doorways_are_found_and_some_drawn_closed_fewer_on_the_route():
    three_rooms = three_rooms_scene()
    ep = make_episode(three_rooms, (1.0, 3.0), 0.0, (6.0, 3.0))  # rooms 0 and 1: through the door at x = 4
    st = stages(three_rooms, ep)
    walls = high_walls(st.region.rooms, st.layout, st.route, HighStyle())
    doors = sorted(zip((float(d[:, 0].mean()) for d in walls.doors), walls.door_on_route))
    assert doors == [(pytest.approx(4.0), True), (pytest.approx(8.0), False)]

    def wall_at(segments: list[np.ndarray], x: float) -> list[tuple[float, float]]:
        return sorted(tuple(sorted(s[:, 1].round(2))) for s in segments if np.allclose(s[:, 0], x, atol=0.01))

    forgetful = drawn_walls(walls, np.random.default_rng(0), HighStyle(door_closed=1.0, route_door_closed=0.0))
    assert wall_at(forgetful, 8.0) == [(0.0, 4.0)]  # the door off the route closed: one wall, one line
    assert len(wall_at(forgetful, 4.0)) == 2  # the route's door open
    closed = {True: 0, False: 0}
    for seed in range(400):
        segments = drawn_walls(walls, np.random.default_rng(seed), HighStyle())
        for x, on_route in doors:
            closed[on_route] += len(wall_at(segments, x)) == 1
    assert 40 < closed[False] < 160 and closed[True] < closed[False] / 2


def test_only_low_sketches_must_connect_start_and_goal_on_paper():
    """A high sketch may close the route's doorway, so the review does not ask its paper to connect the markers."""
    ink = np.zeros((64, 64), dtype=bool)
    ink[:, 31:33] = True  # a wall across the whole sheet
    free = np.ones_like(ink)
    start, goal = np.array([12.0, 30.0]), np.array([50.0, 30.0])
    low = _quality_problem(ink, free, start, goal, 3, SketchStyle.LOW, SketchConfig())
    assert low == "start and goal not connected through the sketch's free space"
    assert _quality_problem(ink, free, start, goal, 3, SketchStyle.HIGH, SketchConfig()) is None
    ep = make_episode(three_rooms_scene(), (1.0, 3.0), 0.0, (6.0, 3.0))
    always = SketchConfig(high=HighStyle(route_door_closed=1.0))
    assert draw_sketch(three_rooms_scene(), ep, "high", config=always).attempts == 1


def test_collinear_wall_pieces_are_merged_and_doorways_kept_apart():
    a, b = np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[2.1, 0.01], [4.0, 0.01]])
    (merged,) = merge_collinear([a, b], gap=0.15, offset=0.06, angle_degrees=3.0)
    assert sorted(merged[:, 0]) == pytest.approx([0.0, 4.0]) and abs(merged[:, 1].mean()) < 0.01
    assert len(merge_collinear([a, b + [0.8, 0.0]], gap=0.15, offset=0.06, angle_degrees=3.0)) == 2  # a doorway
    assert len(merge_collinear([a, b + [0.0, 0.2]], gap=0.15, offset=0.06, angle_degrees=3.0)) == 2  # parallel
    turned = np.array([[2.0, 0.0], [4.0, 0.4]])
    assert len(merge_collinear([a, turned], gap=0.15, offset=0.06, angle_degrees=3.0)) == 2


def test_the_outer_wall_of_two_rooms_is_one_line(two_rooms):
    ep = make_episode(two_rooms, (1.0, 1.0), 0.3, (8.5, 1.5))
    st = stages(two_rooms, ep)
    segments = drawn_walls(high_walls(st.region.rooms, st.layout, st.route, HighStyle()), np.random.default_rng(0),
                           HighStyle())  # fmt: skip
    top = [s for s in segments if np.allclose(s[:, 1], 4.0, atol=0.01)]
    assert len(top) == 1 and sorted(top[0][:, 0]) == pytest.approx([0.0, 10.0], abs=0.05)


def test_small_rooms_are_left_out_unless_a_marker_is_in_them():
    """A 1.5 m x 1.5 m vestibule (2.25 m^2) between two rooms: the route crosses it, the high sketch leaves it out."""
    walls = outer_walls(0, 0, 9.5, 4)
    walls += [Box(3.95, 0, 0, 4.05, 0.3, HEIGHT), Box(3.95, 1.2, 0, 4.05, 4, HEIGHT)]
    walls += [Box(5.45, 0, 0, 5.55, 0.3, HEIGHT), Box(5.45, 1.2, 0, 5.55, 4, HEIGHT)]
    walls += [Box(4.05, 1.5, 0, 5.45, 4, HEIGHT)]  # solid above the vestibule
    rooms = (box_room(0, 0, 4, 4, 0), box_room(4, 0, 5.5, 1.5, 1), box_room(5.5, 0, 9.5, 4, 2))
    scene = Scene(name="vestibule", walls=tuple(walls), rooms=rooms)
    ep = make_episode(scene, (1.0, 2.0), 0.0, (8.0, 2.0))
    st = stages(scene, ep)
    assert st.region.room_ids == (0, 1, 2)
    assert [r.id for r in drawn_rooms(st.region, ep.start_position, ep.goal_position, HighStyle())] == [0, 2]
    assert [r.id for r in drawn_rooms(st.region, (4.7, 0.7), ep.goal_position, HighStyle())] == [0, 1, 2]
    sk = draw_sketch(scene, ep, "high")
    assert sk.room_ids == (0, 1, 2)  # the rooms crossed, as the low sketch's


def test_simple_layouts_get_longer_strokes():
    style = HighStyle()
    lengths = [style.stroke_length_px(n) for n in (1, 8, 20, 40, 200)]
    assert lengths[0] == lengths[1] == style.segment_px[0] and lengths[-1] == lengths[-2] == style.segment_px[1]
    assert lengths[1] > lengths[2] > lengths[3]


def test_axis_maps_are_monotone_and_densified_polylines_are_exact_images():
    m = AxisMap((0.0, 1.0, 3.0), (0.0, 2.0, 3.0))
    assert m(np.array([-1.0, 0.5, 2.0, 4.0])).tolist() == [-2.0, 1.0, 2.5, 3.5]
    assert (m.slope(1.0, forward=True), m.slope(1.0, forward=False)) == (0.5, 2.0)
    warp = AxisWarp(m, AxisMap((0.0, 2.0), (0.0, 1.0)))
    seg = np.array([[-0.5, 0.0], [2.5, 1.5]])
    dense = warp.densify(seg)
    assert len(dense) == 4  # two knots crossed in x, none inside in y
    t = np.linspace(0, 1, 50)[:, None]
    images = warp(seg[0] + t * (seg[1] - seg[0]))
    drawn = warp(dense)

    # every image point lies on the warped polyline
    def off_line(q: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> float:
        (ax, ay), (bx, by) = q - p0, p1 - p0
        return abs(ax * by - ay * bx) / math.hypot(bx, by)

    assert max(min(off_line(q, p0, p1) for p0, p1 in zip(drawn, drawn[1:])) for q in images) < 1e-9
    with pytest.raises(ValueError, match="increasing"):
        AxisMap((0.0, 0.0), (0.0, 1.0))
