"""Sketches drawn by a person: find the blue start and purple goal dots, store them for an episode."""

from __future__ import annotations

import json
import math
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from skena_bench.core import file_stem, sha256_file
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


MAX_PIXELS = 100_000_000
"""Larger drawings are refused: a 10000 x 10000 scan is the most any needs, and decoding more takes gigabytes."""
MAX_STORED_PIXELS = 16_000_000
"""Larger stored sketches are refused (4000 x 4000; import stores them at most 1024 pixels a side)."""
WORK_SIZE = 1024
"""Markers are found on the drawing downscaled to at most this many pixels a side."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) that a PNG file's header declares, read without decoding; None for a file that is no PNG.

    MarkerError for a PNG cut short before its header ends.
    """
    with open(path, "rb") as f:
        head = f.read(24)  # the signature, then the IHDR chunk's length and type, then width and height
    if not head.startswith(PNG_SIGNATURE):
        return None
    if len(head) < 24 or head[12:16] != b"IHDR":
        raise MarkerError(f"{path} is a broken PNG: its header is cut short or missing; export the drawing again")
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def _refuse_larger(path: Path, width: int, height: int, max_pixels: int, what: str) -> None:
    """MarkerError when ``width`` x ``height`` is more than ``max_pixels``, before anything is decoded."""
    if width * height > max_pixels:
        raise MarkerError(f"{path} declares {width} x {height} pixels, more than the {max_pixels / 1e6:g} megapixels "
                          f"{what}")  # fmt: skip


def read_drawing(path: str | Path, max_side: int = WORK_SIZE) -> np.ndarray:
    """A drawing as RGB uint8 on white paper (transparency filled white), downscaled to at most ``max_side``.

    The size is checked from the file's header before anything is decoded (a tiny file can declare 100000 x 100000
    pixels). JPEGs are decoded at a reduced scale directly; other formats are decoded once and reduced at
    once, so a 10000 x 10000 scan never exists as more than one full-size 8-bit copy. MarkerError names the file
    and what is wrong with it when it is too large, not an image, or broken.
    """
    import warnings

    from PIL import Image

    path = Path(path)
    too_large = "a drawing may have; scan or export it at 1000-2000 pixels a side"
    try:
        declared = png_size(path)
        if declared is not None:
            _refuse_larger(path, *declared, MAX_PIXELS, too_large)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit is below
            image = Image.open(path)
            _refuse_larger(path, image.width, image.height, MAX_PIXELS, too_large)
            image.draft("RGB", (max_side, max_side))
            image.thumbnail((max_side, max_side), Image.Resampling.LANCZOS)
            image.load()  # thumbnail decodes only what it shrinks: a small broken file fails here, not later
    except MarkerError:
        raise
    except Image.DecompressionBombError as exc:  # Pillow's own limit, above ours, for formats we do not read
        raise MarkerError(f"{path} declares too many pixels ({exc}); scan or export the drawing at 1000-2000 pixels "
                          "a side") from None  # fmt: skip
    except (OSError, ValueError, SyntaxError) as exc:  # Pillow raises SyntaxError for some broken headers
        raise MarkerError(f"cannot read {path} as an image ({exc}): it is not a picture, or it is cut short or "
                          "corrupt; give a PNG or JPEG file") from None  # fmt: skip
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
        found[meta["episode_id"]] = sha256_file(image)
    return found


def user_sketch_sha256(store: str | Path, split: str, episode_id: str) -> str | None:
    """sha256 of the stored sketch image of one episode, as ``stored_user_sketches`` gives it (None: none stored).

    Reads that episode's metadata and image only; call it for an episode ``load_user_sketch`` has read (which
    says what is wrong with an unreadable one)."""
    meta_path = Path(store) / split / f"{file_stem(episode_id)}.json"
    if not meta_path.is_file():
        return None
    return sha256_file(meta_path.parent / json.loads(meta_path.read_text())["sketch_file"])


def load_user_sketch(store: str | Path, split: str, episode_id: str) -> tuple[np.ndarray, dict] | None:
    """(RGB image, metadata) of a stored user sketch for the episode, or None when there is none.

    MarkerError naming the file when the metadata or the image is unreadable, or the image is no PNG or declares
    more than ``MAX_STORED_PIXELS`` (checked from its header, before it is decoded).
    """
    safe = file_stem(episode_id)
    meta_path = Path(store) / split / f"{safe}.json"
    if not meta_path.is_file():
        return None
    again = (
        f"import the sketch again (skena-bench sketch import, or skena-bench draw --overwrite) or delete {meta_path}"
    )
    try:
        meta = json.loads(meta_path.read_text())
        image_path = meta_path.parent / meta["sketch_file"]
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise MarkerError(f"cannot read the user sketch metadata {meta_path} ({exc!r}); {again}") from None
    if not image_path.is_file():
        raise MarkerError(f"user sketch image for {episode_id} is missing beside {meta_path}")
    declared = png_size(image_path)
    if declared is None:
        raise MarkerError(f"the user sketch image {image_path} is no PNG; {again}")
    _refuse_larger(image_path, *declared, MAX_STORED_PIXELS, f"a stored sketch may have; {again}")
    bgr = cv2.imdecode(np.frombuffer(image_path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MarkerError(f"the user sketch image {image_path} cannot be decoded (cut short or corrupt); {again}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), meta
