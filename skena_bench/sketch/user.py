"""Sketches drawn by a person: find the blue start and purple goal dots, store them for an episode."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skena_bench.core import file_stem
from skena_bench.errors import UserError
from skena_bench.sketch.markers import GOAL_COLOR, START_COLOR


class MarkerError(UserError, ValueError):
    """A user sketch's markers are missing or ambiguous."""


@dataclass(frozen=True)
class FoundMarkers:
    """Marker positions in a user sketch, as fractions of width and height."""

    start: np.ndarray
    goal: np.ndarray
    heading: float | None
    """Start heading from the arrow drawn on the blue dot (radians, image +x, counter-clockwise); None if no arrow."""


def _hue(rgb: tuple[int, int, int]) -> int:
    return int(cv2.cvtColor(np.uint8([[rgb]]), cv2.COLOR_RGB2HSV)[0, 0, 0])


def _blobs(hsv: np.ndarray, hue: int, min_area: int) -> list[np.ndarray]:
    """Masks of saturated blobs within 12 hue steps (of 180) of ``hue``."""
    h, s, v = hsv[..., 0].astype(int), hsv[..., 1], hsv[..., 2]
    diff = np.minimum(np.abs(h - hue), 180 - np.abs(h - hue))
    mask = ((diff <= 12) & (s >= 90) & (v >= 60)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return [labels == k for k in range(1, count) if stats[k, cv2.CC_STAT_AREA] >= min_area]


def find_markers(image: np.ndarray) -> FoundMarkers:
    """The blue start and purple goal dots of an RGB sketch; MarkerError when missing or ambiguous."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise MarkerError(f"expected an RGB uint8 image, got shape {image.shape} and dtype {image.dtype}")
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    h, w = image.shape[:2]
    min_area = max(6, int(h * w * 2e-4))
    found = {}
    for name, color, what in (("start", START_COLOR, "blue"), ("goal", GOAL_COLOR, "purple")):
        blobs = _blobs(hsv, _hue(color), min_area)
        if not blobs:
            raise MarkerError(f"no {what} {name} dot found; draw a filled {what} dot (RGB about {color}) at the {name}")
        if len(blobs) > 1:
            raise MarkerError(f"{len(blobs)} {what} blobs found, so the {name} is ambiguous; leave exactly one")
        found[name] = blobs[0]
    start_mask = found["start"]
    # The disc is the thickest part of the blob: its centre is the distance transform's maximum.
    dist = cv2.distanceTransform(start_mask.astype(np.uint8), cv2.DIST_L2, 5)
    sr, sc = np.unravel_index(int(np.argmax(dist)), dist.shape)
    radius = float(dist.max())
    ys, xs = np.nonzero(start_mask)
    far = np.hypot(xs - sc, ys - sr)
    heading = None
    if far.max() > 2.0 * radius:  # an arrow sticks out of the disc
        tip = far > 0.8 * far.max()
        heading = math.atan2(-(float(ys[tip].mean()) - sr), float(xs[tip].mean()) - sc)
    gy, gx = np.argwhere(found["goal"]).mean(axis=0)
    return FoundMarkers(
        start=np.array([sc / w, sr / h], dtype=np.float32),
        goal=np.array([gx / w, gy / h], dtype=np.float32),
        heading=heading,
    )


MAX_PIXELS = 400_000_000
"""Larger images are refused: no scan of a drawing needs more, and decoding one would take gigabytes."""
WORK_SIZE = 1024
"""Markers are found on the drawing downscaled to at most this many pixels a side."""


def read_drawing(path: str | Path, max_side: int = WORK_SIZE) -> np.ndarray:
    """A drawing as RGB uint8 on white paper (transparency filled white), downscaled to at most ``max_side``.

    JPEGs are decoded at a reduced scale directly; other formats are decoded once and reduced at
    once, so a 10000 x 10000 scan never exists as more than one full-size 8-bit copy.
    """
    import warnings

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit is below
            image = Image.open(path)
            if image.width * image.height > MAX_PIXELS:
                raise MarkerError(
                    f"{path} is {image.width} x {image.height} pixels; scan or export the drawing at most "
                    f"{MAX_PIXELS // 1_000_000} megapixels (1000-2000 pixels a side is plenty)"
                )
            image.draft("RGB", (max_side, max_side))
            image.thumbnail((max_side, max_side), Image.Resampling.LANCZOS)
    except (UnidentifiedImageError, OSError) as exc:
        raise MarkerError(f"cannot read {path} as an image ({exc}); give a PNG or JPEG file") from None
    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info):
        paper = Image.new("RGBA", image.size, (255, 255, 255, 255))
        image = Image.alpha_composite(paper, image.convert("RGBA"))
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def import_user_sketch(
    image_path: str | Path,
    store: str | Path,
    split: str,
    episode_id: str,
    heading_degrees: float | None = None,
    size: int = 256,
    keep_original: bool = False,
    extra: dict | None = None,
) -> Path:
    """Store a person's sketch for an episode: squared onto white paper, markers found, ``size`` pixels a side.

    ``size`` is the sketch size the env shows (its default, 256); with ``keep_original`` the file
    as given is copied beside the stored sketch. ``extra`` adds fields to the stored metadata (over its own
    ``source``, say). Returns the path of the stored metadata.
    """
    if not 16 <= size <= 1024:
        raise MarkerError(f"size={size} must lie in 16..1024, like the env's sketch_size")
    path = Path(image_path)
    rgb = read_drawing(path)
    h, w = rgb.shape[:2]
    side = max(h, w)
    square = np.full((side, side, 3), 255, dtype=np.uint8)
    square[(side - h) // 2 : (side - h) // 2 + h, (side - w) // 2 : (side - w) // 2 + w] = rgb
    markers = find_markers(square)
    heading = math.radians(heading_degrees) if heading_degrees is not None else markers.heading
    if heading is None:
        raise MarkerError("the blue start dot has no heading arrow; draw one or pass --heading DEGREES")
    out = Path(store) / split
    out.mkdir(parents=True, exist_ok=True)
    safe = file_stem(episode_id)
    stored = cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA if side > size else cv2.INTER_CUBIC)
    cv2.imwrite(str(out / f"{safe}.png"), cv2.cvtColor(stored, cv2.COLOR_RGB2BGR))
    meta = {
        "episode_id": episode_id,
        "source": str(path),
        "sketch_file": f"{safe}.png",
        "sketch_start": [float(v) for v in markers.start],
        "sketch_goal": [float(v) for v in markers.goal],
        "sketch_heading": float(heading),
    }
    if keep_original:
        original = out / f"{safe}.original{path.suffix.lower()}"
        shutil.copyfile(path, original)
        meta["original_file"] = original.name
    meta.update(extra or {})
    meta_path = out / f"{safe}.json"
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return meta_path


def stored_user_sketches(store: str | Path, split: str) -> dict[str, str]:
    """{episode id: sha256 of its stored sketch image} for every user sketch of ``split`` in ``store``."""
    import hashlib

    found = {}
    folder = Path(store) / split
    for meta_path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(meta, dict) or "episode_id" not in meta or "sketch_file" not in meta:
            continue  # the strokes of a drawing, or a file that is not a stored sketch's metadata
        image = meta_path.parent / meta["sketch_file"]
        if not image.is_file():
            raise MarkerError(f"user sketch image for {meta['episode_id']} is missing beside {meta_path}")
        found[meta["episode_id"]] = hashlib.sha256(image.read_bytes()).hexdigest()
    return found


def load_user_sketch(store: str | Path, split: str, episode_id: str) -> tuple[np.ndarray, dict] | None:
    """(RGB image, metadata) of a stored user sketch for the episode, or None when there is none."""
    safe = file_stem(episode_id)
    meta_path = Path(store) / split / f"{safe}.json"
    if not meta_path.is_file():
        return None
    meta = json.loads(meta_path.read_text())
    bgr = cv2.imread(str(meta_path.parent / meta["sketch_file"]), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MarkerError(f"user sketch image for {episode_id} is missing beside {meta_path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), meta
