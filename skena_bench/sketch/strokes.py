"""Free-hand pen strokes: line drawings that look quickly sketched by a person, not traced.

``plan_strokes`` turns wall outlines (pixel polylines) into the strokes a quick hand would draw: one
cubic Bezier curve per corner-to-corner side (nearly straight runs merged, long runs split as if the
pen were lifted), with wobble, overshoot or falling short at corners, small gaps and varying width;
now and then a stroke is gone over twice, or stopped and restarted, as a hesitant hand does.
``draw_strokes`` inks them onto a canvas. All randomness comes from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

REFERENCE_SIZE = 256
"""Canvas size (px) at which the pixel quantities of ``FreehandStyle`` are given."""

_SUPERSAMPLE = 4
# cv2 only draws integer thicknesses; drawing at 4x and averaging down gives quarter-pixel widths
# and anti-aliasing in one step.
# fractional bits of the coordinates handed to cv2, so curve points are not snapped to sub-pixels
_SHIFT = 3
# width at the very ends of a stroke, as a fraction of its body width (the pen landing and lifting)
_END_TAPER = 0.55
_EPS = 1e-9


@dataclass(frozen=True)
class FreehandStyle:
    """Ranges of the free-hand stroke model (one place for all of them)."""

    wobble: tuple[float, float] = (0.01, 0.04)
    """Control-point offset perpendicular to the stroke, as a fraction of stroke length (min, max)."""
    overshoot: tuple[float, float] = (0.02, 0.12)
    """Extension beyond each corner end, as a fraction of the stroke length (clamped to ``max_overshoot_px``)."""
    gap_probability: float = 0.2
    """Chance that a pen lift inside a long stroke leaves a small gap instead of an overlap."""
    short_probability: float = 0.1
    """Chance a stroke stops short of a corner end instead of overshooting it."""
    width_px: tuple[float, float] = (1.0, 2.3)
    """Pen width range in pixels at a 256-px canvas (scaled with the canvas size)."""
    max_segment_px: float = 140.0
    """Strokes longer than this (px at 256) are drawn as several Bezier curves, as when a person lifts the pen (a
    high sketch sets it from its layout's complexity, ``HighStyle.segment_px``)."""
    jitter_px: float = 1.2
    """Largest endpoint displacement in pixels at 256 px."""
    color_jitter: int = 14
    """Largest change of the pen's grey level from ``ink_gray`` per stroke."""
    ink_gray: int = 40
    """Grey level (0-255) of the pen at full coverage."""
    max_overshoot_px: float = 6.0
    """Cap on a corner overshoot in pixels at 256 px, so corners cross only slightly."""
    max_wobble_px: float = 3.5
    """Cap on a control point's perpendicular offset in pixels at 256 px, so long strokes only bow a little."""
    short_px: tuple[float, float] = (1.5, 4.0)
    """How far a stroke that stops short ends before its corner, pixels at 256 px."""
    gap_px: tuple[float, float] = (2.0, 4.5)
    """Size of the gap left at a pen lift, pixels at 256 px."""
    overlap_px: tuple[float, float] = (1.0, 6.0)
    """How far two strokes overlap at a pen lift without a gap, pixels at 256 px."""
    merge_angle_deg: float = 10.0
    """Consecutive segments turning less than this (degrees) are drawn as one stroke."""
    corner_angle_deg: float = 30.0
    """Turns sharper than this (degrees) are corners a hand overshoots or stops short of; gentler ones lift the pen."""
    s_curve_probability: float = 0.3
    """Chance the two interior control points bend to opposite sides (an S-curve instead of a bow)."""
    repeat_probability: float = 0.05
    """Chance a stroke is drawn twice, the second time slightly beside the first (a hand going over a line)."""
    restart_probability: float = 0.05
    """Chance a stroke stops partway and is restarted from a little before the stop, slightly beside the line."""
    repeat_offset_px: tuple[float, float] = (0.8, 2.2)
    """How far beside the line a repeated or restarted stroke runs, pixels at 256 px."""

    def __post_init__(self) -> None:
        for name in ("wobble", "overshoot", "width_px", "short_px", "gap_px", "overlap_px", "repeat_offset_px"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"FreehandStyle.{name} must be a range 0 <= min <= max, got {(lo, hi)}")
        for name in ("gap_probability", "short_probability", "s_curve_probability", "repeat_probability",
                     "restart_probability"):  # fmt: skip
            p = getattr(self, name)
            if not 0 <= p <= 1:
                raise ValueError(f"FreehandStyle.{name} must be a probability in [0, 1], got {p}")
        if self.repeat_probability + self.restart_probability > 1:
            raise ValueError("FreehandStyle.repeat_probability + restart_probability must be at most 1")
        if self.width_px[0] <= 0:
            raise ValueError(f"FreehandStyle.width_px must be positive, got {self.width_px}")
        if self.max_segment_px <= 0:
            raise ValueError(f"FreehandStyle.max_segment_px must be positive, got {self.max_segment_px}")


@dataclass(frozen=True, eq=False)
class Stroke:
    """One pen stroke: a cubic Bezier curve and its width profile."""

    control_points: np.ndarray
    """float64 (4, 2) pixel coordinates (x=col, y=row), read-only."""
    width_start: float
    """Pen width (px) where the stroke starts."""
    width_end: float
    """Pen width (px) where the stroke ends."""
    color: tuple[int, int, int]
    """RGB of the ink at full coverage."""

    def __post_init__(self) -> None:
        cp = np.array(self.control_points, dtype=np.float64)
        if cp.shape != (4, 2) or not np.all(np.isfinite(cp)):
            raise ValueError(f"Stroke.control_points must be a finite (4, 2) array, got shape {cp.shape}")
        if not (self.width_start > 0 and self.width_end > 0):
            raise ValueError(f"Stroke widths must be positive, got {self.width_start}, {self.width_end}")
        cp.setflags(write=False)
        object.__setattr__(self, "control_points", cp)


def bezier_points(control_points: np.ndarray, n: int) -> np.ndarray:
    """n points (n, 2) along a cubic Bezier curve."""
    cp = np.asarray(control_points, dtype=np.float64)
    if cp.shape != (4, 2):
        raise ValueError(f"control_points must have shape (4, 2), got {cp.shape}")
    if n < 2:
        raise ValueError(f"need at least 2 points along the curve, got n={n}")
    t = np.linspace(0.0, 1.0, n)[:, None]
    s = 1.0 - t
    return s**3 * cp[0] + 3 * s**2 * t * cp[1] + 3 * s * t**2 * cp[2] + t**3 * cp[3]


def plan_strokes(
    polylines: list[np.ndarray],
    rng: np.random.Generator,
    style: FreehandStyle,
    canvas_size: int,
    closed: list[bool] | None = None,
) -> list[Stroke]:
    """The strokes a quick hand would draw for these polylines (pixel coordinates).

    ``closed[i]`` says whether polyline i is a loop; without ``closed`` a polyline is a loop when its
    last point repeats its first. Every corner-to-corner side gives at least one stroke.
    """
    if canvas_size <= 0:
        raise ValueError(f"canvas_size must be positive, got {canvas_size}")
    if isinstance(polylines, np.ndarray) and polylines.ndim == 2:
        raise ValueError("polylines must be a list of (N, 2) arrays, got a single array")
    lines = [_checked_polyline(p, i) for i, p in enumerate(polylines)]
    if closed is None:
        loops = [len(p) > 2 and bool(np.allclose(p[0], p[-1])) for p in lines]
    else:
        if len(closed) != len(lines):
            raise ValueError(f"closed has {len(closed)} entries for {len(lines)} polylines")
        loops = [bool(c) for c in closed]

    scale = canvas_size / REFERENCE_SIZE
    strokes: list[Stroke] = []
    for pts, loop in zip(lines, loops):
        runs = _runs(pts, loop, math.radians(style.merge_angle_deg), math.radians(style.corner_angle_deg))
        for path, start_kind, end_kind in runs:
            for a, b, ka, kb in _pieces(path, start_kind, end_kind, rng, style, scale):
                strokes.extend(_hesitate(_make_stroke(a, b, ka, kb, rng, style, scale), rng, style, scale))
    return strokes


def draw_strokes(canvas: np.ndarray, strokes: list[Stroke]) -> np.ndarray:
    """Draw strokes onto an (S, S, 3) uint8 canvas in place (anti-aliased, varying width); returns a (S, S) bool mask of the pixels the pen touched.

    Ink multiplies the paper (darker where strokes cross, like a felt pen). On white paper, with pens
    darker than mid-grey, the mask is exactly the set of pixels whose value changed.
    """  # noqa: E501 - the first docstring line is fixed by the public API
    if not isinstance(canvas, np.ndarray):
        raise ValueError(f"canvas must be a numpy array, got {type(canvas).__name__}")
    if canvas.dtype != np.uint8 or canvas.ndim != 3 or canvas.shape[2] != 3 or canvas.shape[0] != canvas.shape[1]:
        raise ValueError(f"canvas must be a square (S, S, 3) uint8 image, got shape {canvas.shape} {canvas.dtype}")
    size = canvas.shape[0]
    mask = np.zeros((size, size), dtype=bool)
    for stroke in strokes:
        if not isinstance(stroke, Stroke):
            raise ValueError(f"strokes must be Stroke objects, got {type(stroke).__name__}")
        _ink(canvas, mask, stroke)
    return mask


def _checked_polyline(p: object, i: int) -> np.ndarray:
    try:
        arr = np.asarray(p, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"polyline {i} is not a numeric array: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"polyline {i} must have shape (N, 2), got {arr.shape}")
    if arr.shape[0] < 2:
        raise ValueError(f"polyline {i} needs at least 2 points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"polyline {i} has non-finite coordinates")
    return arr


def _runs(pts: np.ndarray, loop: bool, merge_angle: float, corner_angle: float) -> list[tuple[np.ndarray, str, str]]:
    """Paths a hand draws in one go: corner to corner, nearly straight stretches merged; with their end kinds."""
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > _EPS
    pts = pts[keep]
    if loop and len(pts) > 1 and np.linalg.norm(pts[-1] - pts[0]) <= _EPS:
        pts = pts[:-1]
    if len(pts) < 2:
        return []
    if loop and len(pts) == 2:
        loop = False
    verts = np.concatenate([pts, pts[:1]]) if loop else pts
    edges = np.diff(verts, axis=0)
    dirs = edges / np.linalg.norm(edges, axis=1, keepdims=True)
    # turn[i] is the turn at the vertex where edge i starts (edge i-1 -> edge i)
    turn = np.arccos(np.clip(np.sum(np.roll(dirs, 1, axis=0) * dirs, axis=1), -1.0, 1.0))
    if loop:
        # start on the sharpest corner so no merged run straddles the loop's seam
        k = int(np.argmax(turn))
        order = np.r_[k : len(edges), 0:k]
        verts = np.concatenate([pts[order], pts[order[:1]]])
        dirs, turn = dirs[order], turn[order]
    else:
        turn[0] = math.pi

    runs: list[tuple[np.ndarray, str, str]] = []
    first = 0
    for j in range(1, len(dirs) + 1):
        # compare with the run's first direction, so a gentle curve cannot merge into one long chord
        ends_here = j == len(dirs) or turn[j] >= merge_angle or float(dirs[first] @ dirs[j]) < math.cos(merge_angle)
        if ends_here:
            start_kind = _vertex_kind(turn[first], corner_angle) if (loop or first > 0) else "open"
            end_kind = "open"
            if loop or j < len(dirs):
                end_kind = _vertex_kind(turn[j % len(dirs)], corner_angle)
            runs.append((verts[first : j + 1].copy(), start_kind, end_kind))
            first = j
    return runs


def _vertex_kind(turn: float, corner_angle: float) -> str:
    return "corner" if turn >= corner_angle else "joint"


def _point_at(path: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    s = min(max(s, 0.0), float(cum[-1]))
    i = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(path) - 2)
    seg = cum[i + 1] - cum[i]
    u = 0.0 if seg <= _EPS else (s - cum[i]) / seg
    return path[i] + u * (path[i + 1] - path[i])


def _uniform(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def _pieces(
    path: np.ndarray,
    start_kind: str,
    end_kind: str,
    rng: np.random.Generator,
    style: FreehandStyle,
    scale: float,
) -> list[tuple[np.ndarray, np.ndarray, str, str]]:
    """Chords of one run, split where the pen is lifted; each with the kinds of its two ends."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    length = float(cum[-1])
    k = max(1, math.ceil(length / (style.max_segment_px * scale)))
    bounds = [(0.0, length)]
    if k > 1:
        step = length / k
        # pen lifts fall roughly, not exactly, at equal spacing
        cuts = [step * j + step * float(rng.uniform(-0.15, 0.15)) for j in range(1, k)]
        starts, ends = [0.0], []
        for c in cuts:
            if rng.random() < style.gap_probability:
                half = 0.5 * _uniform(rng, style.gap_px) * scale
                ends.append(c - half)
                starts.append(c + half)
            else:
                half = 0.5 * _uniform(rng, style.overlap_px) * scale
                ends.append(c + half)
                starts.append(c - half)
        ends.append(length)
        bounds = list(zip(starts, ends))
    out = []
    for j, (s0, s1) in enumerate(bounds):
        ka = start_kind if j == 0 else "joint"
        kb = end_kind if j == len(bounds) - 1 else "joint"
        out.append((_point_at(path, cum, s0), _point_at(path, cum, s1), ka, kb))
    return out


def _end_shift(kind: str, length: float, rng: np.random.Generator, style: FreehandStyle, scale: float) -> float:
    """How far past (positive) or before (negative) its nominal end a stroke stops."""
    if kind != "corner":
        return 0.0
    if rng.random() < style.short_probability:
        # never shorten a short wall to nothing
        return -min(_uniform(rng, style.short_px) * scale, 0.25 * length)
    return min(_uniform(rng, style.overshoot) * length, style.max_overshoot_px * scale)


def _disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    r = radius * math.sqrt(float(rng.random()))
    a = 2 * math.pi * float(rng.random())
    return np.array([r * math.cos(a), r * math.sin(a)])


def _make_stroke(
    a: np.ndarray,
    b: np.ndarray,
    ka: str,
    kb: str,
    rng: np.random.Generator,
    style: FreehandStyle,
    scale: float,
) -> Stroke:
    chord = b - a
    length = math.hypot(chord[0], chord[1])
    u = chord / length if length > _EPS else np.array([1.0, 0.0])
    a = a - u * _end_shift(ka, length, rng, style, scale) + _disc(rng, style.jitter_px * scale)
    b = b + u * _end_shift(kb, length, rng, style, scale) + _disc(rng, style.jitter_px * scale)
    if rng.random() < 0.5:
        # people draw a wall from either end; it decides where the pen lands heavy and where it lifts
        a, b = b, a
    chord = b - a
    length = math.hypot(chord[0], chord[1])
    normal = np.array([-chord[1], chord[0]]) / length if length > _EPS else np.array([0.0, 1.0])
    cap = style.max_wobble_px * scale
    side = 1.0 if rng.random() < 0.5 else -1.0
    off1 = side * min(_uniform(rng, style.wobble) * length, cap)
    side2 = -side if rng.random() < style.s_curve_probability else side
    off2 = side2 * min(_uniform(rng, style.wobble) * length, cap)
    # the hand's speed is uneven, so the inner control points sit only roughly at the thirds
    t1 = 1 / 3 + float(rng.uniform(-0.06, 0.06))
    t2 = 2 / 3 + float(rng.uniform(-0.06, 0.06))
    c1 = a + t1 * chord + off1 * normal
    c2 = a + t2 * chord + off2 * normal
    w0 = _uniform(rng, style.width_px) * scale
    w1 = _uniform(rng, style.width_px) * scale
    gray = min(max(style.ink_gray + int(rng.integers(-style.color_jitter, style.color_jitter + 1)), 0), 255)
    return Stroke(np.stack([a, c1, c2, b]), w0, w1, (gray, gray, gray))


def _hesitate(stroke: Stroke, rng: np.random.Generator, style: FreehandStyle, scale: float) -> list[Stroke]:
    """The stroke as drawn: once; twice, the second pass beside the first; or stopped and restarted."""
    chance = style.repeat_probability + style.restart_probability
    if chance <= 0:
        return [stroke]
    r = float(rng.random())
    if r >= chance:
        return [stroke]
    cp = stroke.control_points
    chord = cp[3] - cp[0]
    length = math.hypot(chord[0], chord[1])
    normal = np.array([-chord[1], chord[0]]) / length if length > _EPS else np.array([0.0, 1.0])
    side = 1.0 if rng.random() < 0.5 else -1.0
    shift = side * _uniform(rng, style.repeat_offset_px) * scale * normal
    w0, w1 = stroke.width_start, stroke.width_end
    if r < style.repeat_probability:
        # the second pass is lighter: the pen barely touches on the way over
        return [stroke, Stroke(cp + shift, 0.8 * w0, 0.8 * w1, stroke.color)]
    stop = float(rng.uniform(0.3, 0.7))
    resume = stop - float(rng.uniform(0.02, 0.08))
    w_stop, w_resume = w0 + (w1 - w0) * stop, w0 + (w1 - w0) * resume
    # the restart lands beside the line and drifts back onto it by the far end
    second = _bezier_part(cp, resume, 1.0) + np.array([1.0, 0.6, 0.3, 0.0])[:, None] * shift
    return [Stroke(_bezier_part(cp, 0.0, stop), w0, w_stop, stroke.color), Stroke(second, w_resume, w1, stroke.color)]


def _bezier_part(cp: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Control points (4, 2) of the part of a cubic Bezier curve between parameters t0 < t1 (de Casteljau)."""

    def split(c: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        a = c[:-1] + t * (c[1:] - c[:-1])
        b = a[:-1] + t * (a[1:] - a[:-1])
        d = b[0] + t * (b[1] - b[0])
        return np.stack([c[0], a[0], b[0], d]), np.stack([d, b[1], a[2], c[3]])

    head, _ = split(np.asarray(cp, dtype=np.float64), t1)
    return split(head, t0 / t1)[1] if t0 > 0 else head


def _width_profile(t: np.ndarray, w0: float, w1: float, taper: float) -> np.ndarray:
    body = w0 + (w1 - w0) * t
    # the pen lands quickly and lifts more slowly, so the end thins over a longer stretch than the start
    land = np.clip(t / 0.06, 0.0, 1.0)
    lift = np.clip((1.0 - t) / 0.15, 0.0, 1.0)
    return body * (taper + (1.0 - taper) * np.minimum(np.sqrt(land), np.sqrt(lift)))


def _ink(canvas: np.ndarray, mask: np.ndarray, stroke: Stroke) -> None:
    size = canvas.shape[0]
    cp = stroke.control_points
    approx_len = float(np.sum(np.linalg.norm(np.diff(cp, axis=0), axis=1)))
    n = min(max(math.ceil(approx_len / 2.5) + 1, 4), 400)
    pts = bezier_points(cp, n)
    t = np.linspace(0.0, 1.0, n)
    widths = _width_profile(t, stroke.width_start, stroke.width_end, _END_TAPER)
    reach = 0.5 * float(widths.max()) + 1.0
    x0 = max(int(math.floor(pts[:, 0].min() - reach)), 0)
    y0 = max(int(math.floor(pts[:, 1].min() - reach)), 0)
    x1 = min(int(math.ceil(pts[:, 0].max() + reach)) + 1, size)
    y1 = min(int(math.ceil(pts[:, 1].max() + reach)) + 1, size)
    if x1 <= x0 or y1 <= y0:
        return
    ss = _SUPERSAMPLE
    buf = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), dtype=np.uint8)
    # canvas pixel centres sit at integer coordinates, as in cv2; map them to sub-pixel centres
    sub = ((pts - [x0, y0] + 0.5) * ss - 0.5) * (1 << _SHIFT)
    sub = np.round(sub).astype(np.int32)
    seg_w = 0.5 * (widths[:-1] + widths[1:])
    thick = np.maximum(1, np.round(seg_w * ss)).astype(int)
    # one polyline call per run of equal thickness keeps the cv2 call count low
    i = 0
    while i < n - 1:
        j = i + 1
        while j < n - 1 and thick[j] == thick[i]:
            j += 1
        cv2.polylines(buf, [sub[i : j + 1]], False, 255, int(thick[i]), cv2.LINE_8, _SHIFT)
        i = j
    cov = cv2.resize(buf, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    touched = cov > 0
    if not touched.any():
        return
    alpha = cov.astype(np.float32) * (1.0 / 255.0)
    ink = 1.0 - np.asarray(stroke.color, dtype=np.float32) / 255.0
    crop = canvas[y0:y1, x0:x1]
    crop[...] = np.rint(crop * (1.0 - alpha[..., None] * ink)).astype(np.uint8)
    mask[y0:y1, x0:x1] |= touched
