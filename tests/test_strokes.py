"""The free-hand stroke model: deterministic, corner-driven, bounded, and honest about what it inks."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from skena_bench.sketch.strokes import FreehandStyle, Stroke, bezier_points, draw_strokes, plan_strokes

STYLE = FreehandStyle()
STEADY = {"repeat_probability": 0.0, "restart_probability": 0.0}
"""A hand that never hesitates: each side exactly one stroke, for the tests that count strokes or place their ends."""


def square(x0: float = 60, y0: float = 60, side: float = 80) -> np.ndarray:
    return np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]], dtype=float)


def staircase(x0: float = 60, y0: float = 60, step: float = 16, steps: int = 5) -> np.ndarray:
    """A closed staircase polygon with 2 * steps + 2 corners (12 for 5 steps), as large as ``square()``."""
    pts = [(x0, y0)]
    for k in range(steps):
        pts += [(x0 + (k + 1) * step, y0 + k * step), (x0 + (k + 1) * step, y0 + (k + 1) * step)]
    pts += [(x0, y0 + steps * step)]
    return np.array(pts, dtype=float)


def rooms() -> tuple[list[np.ndarray], list[bool]]:
    """Two rooms side by side with a door gap in the shared wall."""
    return (
        [
            square(20, 40, 100),
            np.array([[120, 40], [220, 40], [220, 140], [120, 140]], dtype=float),
            np.array([[120, 40], [120, 80]], dtype=float),
            np.array([[120, 104], [120, 140]], dtype=float),
        ],
        [True, False, False, False],
    )


def render(seed: int, size: int = 256) -> tuple[np.ndarray, list[Stroke]]:
    polys, closed = rooms()
    polys = [p * size / 256 for p in polys]
    strokes = plan_strokes(polys, np.random.default_rng(seed), STYLE, size, closed)
    canvas = np.full((size, size, 3), 255, dtype=np.uint8)
    draw_strokes(canvas, strokes)
    return canvas, strokes


def test_same_seed_same_bytes_different_seed_different():
    a, sa = render(7)
    b, sb = render(7)
    c, _ = render(8)
    assert a.tobytes() == b.tobytes()
    assert all(np.array_equal(x.control_points, y.control_points) for x, y in zip(sa, sb))
    assert a.tobytes() != c.tobytes()


def test_global_random_state_untouched():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    render(3)
    assert np.array_equal(np.random.get_state()[1], before)


def test_more_corners_give_more_strokes():
    for seed in range(10):
        sq = plan_strokes([square()], np.random.default_rng(seed), STYLE, 256, [True])
        st = plan_strokes([staircase()], np.random.default_rng(seed), STYLE, 256, [True])
        assert len(sq) >= 4
        assert len(st) >= 12
        assert len(st) > len(sq)


def test_every_side_is_a_stroke_when_short():
    style = FreehandStyle(max_segment_px=1000, **STEADY)
    assert len(plan_strokes([square()], np.random.default_rng(0), style, 256, [True])) == 4
    assert len(plan_strokes([staircase()], np.random.default_rng(0), style, 256, [True])) == 12
    # the same square, open: three sides
    assert len(plan_strokes([square()], np.random.default_rng(0), style, 256, [False])) == 3


def test_nearly_collinear_segments_merge_sharp_turns_do_not():
    style = FreehandStyle(max_segment_px=1000, **STEADY)

    def bent(deg: float) -> np.ndarray:
        a = np.deg2rad(deg)
        return np.array([[20, 100], [100, 100], [100 + 60 * np.cos(a), 100 + 60 * np.sin(a)]])

    assert len(plan_strokes([bent(4)], np.random.default_rng(0), style, 256)) == 1
    assert len(plan_strokes([bent(30)], np.random.default_rng(0), style, 256)) == 2
    # a gentle arc turning 90 degrees in 3-degree steps must not become one chord
    t = np.deg2rad(np.arange(0, 91, 3))
    arc = np.stack([128 + 100 * np.cos(t), 128 + 100 * np.sin(t)], axis=1)
    strokes = plan_strokes([arc], np.random.default_rng(0), style, 256)
    # each run turns under 10 degrees and 3 more to the next: at least 90 / 13 runs
    assert len(strokes) >= 7
    mids = np.array([bezier_points(s.control_points, 3)[1] for s in strokes])
    assert np.all(np.abs(np.linalg.norm(mids - 128, axis=1) - 100) < 6)


def test_gentle_bends_are_pen_lifts_not_corners():
    # a 40-gon turns 9 degrees per vertex: run ends there meet on the outline, with no overshoot
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.stack([128 + 100 * np.cos(t), 128 + 100 * np.sin(t)], axis=1)
    style = FreehandStyle(jitter_px=0.0, **STEADY)
    strokes = plan_strokes([circle], np.random.default_rng(0), style, 256, [True])
    ends = np.concatenate([s.control_points[[0, 3]] for s in strokes])
    assert np.allclose(np.linalg.norm(ends - 128, axis=1), 100)


def test_long_segment_becomes_several_strokes():
    line = np.array([[10, 128], [246, 128]], dtype=float)
    strokes = plan_strokes([line], np.random.default_rng(0), FreehandStyle(max_segment_px=80, **STEADY), 256)
    assert len(strokes) == 3
    xs = sorted((min(s.control_points[[0, 3], 0]), max(s.control_points[[0, 3], 0])) for s in strokes)
    # together they still span the line, pen lifts leaving at most a small gap
    assert xs[0][0] < 14 and xs[-1][1] > 242
    for (_, end), (start, _) in zip(xs, xs[1:]):
        assert start - end < 8


@pytest.mark.parametrize("size", [256, 512])
def test_overshoot_is_bounded_and_happens(size: int):
    scale = size / 256
    # overshoot + endpoint jitter + wobble caps: every control point stays this close to the outline's box
    tol = (STYLE.max_overshoot_px + STYLE.jitter_px + STYLE.max_wobble_px) * scale + 1e-6
    beyond = 0.0
    for seed in range(30):
        for poly in (square(60 * scale, 60 * scale, 120 * scale), staircase(60 * scale, 60 * scale, 20 * scale)):
            lo, hi = poly.min(axis=0), poly.max(axis=0)
            for s in plan_strokes([poly], np.random.default_rng(seed), STYLE, size, [True]):
                cp = s.control_points
                assert np.all(cp >= lo - tol) and np.all(cp <= hi + tol)
                beyond = max(beyond, float(np.max(np.maximum(lo - cp, cp - hi))))
    assert tol > beyond > 2 * scale  # corners cross, slightly


def test_hesitant_strokes_go_over_a_line_twice_or_restart_it():
    line = np.array([[40.0, 128.0], [200.0, 128.0]])
    base = {"max_segment_px": 1000, "jitter_px": 0.0, "wobble": (0.0, 0.0)}
    (steady,) = plan_strokes([line], np.random.default_rng(0), FreehandStyle(**base, **STEADY), 256)
    again = plan_strokes(
        [line], np.random.default_rng(0), FreehandStyle(**base, repeat_probability=1.0, restart_probability=0.0), 256
    )
    assert len(again) == 2
    lo, hi = STYLE.repeat_offset_px
    beside = np.abs(again[1].control_points[:, 1] - again[0].control_points[:, 1])
    assert np.allclose(again[1].control_points[:, 0], again[0].control_points[:, 0])
    assert np.all((beside >= lo - 1e-9) & (beside <= hi + 1e-9))
    restarted = plan_strokes(
        [line], np.random.default_rng(0), FreehandStyle(**base, repeat_probability=0.0, restart_probability=1.0), 256
    )
    assert len(restarted) == 2
    first, second = (s.control_points for s in restarted)
    # the first part stops partway, the second starts a little before the stop and ends where the line ends
    span = sorted(steady.control_points[[0, 3], 0])
    stop, resume = first[3, 0], second[0, 0]
    assert span[0] + 0.25 * (span[1] - span[0]) < stop < span[1] - 0.25 * (span[1] - span[0])
    assert 0 < abs(stop - resume) < 0.1 * (span[1] - span[0])
    assert np.allclose(first[0], steady.control_points[0]) and np.allclose(second[3], steady.control_points[3])
    assert 0.5 < abs(second[0, 1] - 128.0) < 2.5


def test_a_steady_hand_draws_what_the_stroke_model_drew_before_hesitation():
    """With no hesitation the generator is not drawn from for it: the strokes of commit b6f3ecf, byte for byte."""
    polys, closed = rooms()
    strokes = plan_strokes(polys, np.random.default_rng(7), FreehandStyle(**STEADY), 256, closed)
    canvas = np.full((256, 256, 3), 255, dtype=np.uint8)
    draw_strokes(canvas, strokes)
    digest = hashlib.sha256(canvas.tobytes()).hexdigest()
    assert (len(strokes), digest) == (9, "c90b5e59c1be754f64919d7386ec581f955f9faf7c7321b39bcd6d41fe309c39")


def test_some_strokes_stop_short():
    style = FreehandStyle(short_probability=1.0, jitter_px=0.0, max_segment_px=1000, **STEADY)
    for s in plan_strokes([square()], np.random.default_rng(0), style, 256, [True]):
        ends = s.control_points[[0, 3]]
        # both ends lie inside the square's box, short of the corners
        assert np.all(ends >= 60 - 1e-9) and np.all(ends <= 140 + 1e-9)
        assert np.linalg.norm(ends[1] - ends[0]) < 80 - 2 * style.short_px[0] + 1e-9


def test_mask_is_exactly_the_changed_pixels():
    polys, closed = rooms()
    strokes = plan_strokes(polys, np.random.default_rng(1), STYLE, 256, closed)
    canvas = np.full((256, 256, 3), 255, dtype=np.uint8)
    before = canvas.copy()
    mask = draw_strokes(canvas, strokes)
    assert mask.shape == (256, 256) and mask.dtype == bool
    assert mask.any()
    assert np.array_equal(mask, np.any(canvas != before, axis=2))
    # the pen only darkens, and stays near the outlines
    assert np.all(canvas <= before)
    assert mask.sum() < 0.1 * mask.size


def test_strokes_near_canvas_edge_are_clipped():
    line = np.array([[-20, 3], [300, 3]], dtype=float)
    strokes = plan_strokes([line], np.random.default_rng(0), STYLE, 64)
    canvas = np.full((64, 64, 3), 255, dtype=np.uint8)
    mask = draw_strokes(canvas, strokes)
    assert mask[:8].any() and not mask[12:].any()


def test_widths_vary_and_scale_with_canvas():
    _, small = render(5, 256)
    _, large = render(5, 512)
    widths = np.array([(s.width_start, s.width_end) for s in small])
    assert len(np.unique(np.round(widths, 3))) > len(small)
    assert np.any(np.abs(widths[:, 0] - widths[:, 1]) > 0.2)
    lo, hi = STYLE.width_px
    assert widths.min() >= lo and widths.max() <= hi
    big = np.array([(s.width_start, s.width_end) for s in large])
    assert big.min() >= 2 * lo and big.max() <= 2 * hi


def test_pen_is_dark_grey_with_jitter():
    _, strokes = render(2)
    grays = {s.color[0] for s in strokes}
    assert all(s.color[0] == s.color[1] == s.color[2] for s in strokes)
    assert len(grays) > 1
    assert all(abs(g - STYLE.ink_gray) <= STYLE.color_jitter for g in grays)


def test_closed_is_inferred_from_a_repeated_first_point():
    style = FreehandStyle(max_segment_px=1000, **STEADY)
    loop = np.vstack([square(), square()[:1]])
    assert len(plan_strokes([loop], np.random.default_rng(0), style, 256)) == 4
    assert len(plan_strokes([square()], np.random.default_rng(0), style, 256)) == 3


def test_bezier_points_ends_and_straight_line():
    cp = np.array([[0, 0], [10, 5], [20, -5], [30, 0]], dtype=float)
    pts = bezier_points(cp, 11)
    assert pts.shape == (11, 2)
    assert np.allclose(pts[0], cp[0]) and np.allclose(pts[-1], cp[3])
    line = np.array([[0, 0], [1, 2], [2, 4], [3, 6]], dtype=float)
    assert np.allclose(bezier_points(line, 7)[:, 1], 2 * bezier_points(line, 7)[:, 0])
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        bezier_points(cp[:3], 5)
    with pytest.raises(ValueError, match="at least 2"):
        bezier_points(cp, 1)


@pytest.mark.parametrize(
    ("polylines", "closed", "message"),
    [
        ([np.array([[1.0, 2.0]])], None, "at least 2 points"),
        ([np.zeros((4, 3))], None, r"shape \(N, 2\)"),
        ([np.zeros(6)], None, r"shape \(N, 2\)"),
        ([np.array([[0.0, 0.0], [np.nan, 1.0]])], None, "non-finite"),
        ([square()], [True, False], "2 entries for 1 polylines"),
        (square(), None, "list of"),
    ],
)
def test_plan_rejects_bad_polylines(polylines, closed, message):
    with pytest.raises(ValueError, match=message):
        plan_strokes(polylines, np.random.default_rng(0), STYLE, 256, closed)


@pytest.mark.parametrize(
    "canvas",
    [
        np.zeros((64, 64), dtype=np.uint8),
        np.zeros((64, 64, 3), dtype=np.float32),
        np.zeros((64, 32, 3), dtype=np.uint8),
        np.zeros((64, 64, 4), dtype=np.uint8),
    ],
)
def test_draw_rejects_bad_canvas(canvas):
    with pytest.raises(ValueError, match=r"\(S, S, 3\) uint8"):
        draw_strokes(canvas, [])


def test_bad_stroke_and_style_rejected():
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        Stroke(np.zeros((3, 2)), 1.0, 1.0, (0, 0, 0))
    with pytest.raises(ValueError, match="positive"):
        Stroke(np.zeros((4, 2)), 0.0, 1.0, (0, 0, 0))
    with pytest.raises(ValueError, match="probability"):
        FreehandStyle(gap_probability=1.5)
    with pytest.raises(ValueError, match="at most 1"):
        FreehandStyle(repeat_probability=0.6, restart_probability=0.6)
    with pytest.raises(ValueError, match="canvas_size"):
        plan_strokes([square()], np.random.default_rng(0), STYLE, 0)
