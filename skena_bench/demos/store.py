"""The on-disk format of a collection, its checks, and ``DemoDataset``, the loader (numpy; torch on first use)."""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from skena_bench.core import sha256_file
from skena_bench.errors import UserError

if TYPE_CHECKING:
    import torch

FORMAT = "skena-demos"
FORMAT_VERSION = 1
INDEX = "index.json"
META = "meta.json"
DEPTH_SCALE = 1000.0
"""Stored depth units per metre (uint16 millimetres)."""

ARRAYS = {
    "depth": "(N, H, W) uint16: depth in millimetres (metres = value / 1000)",
    "rgb": "(N, 3, H, W) uint8: the RGB camera, channels first (only in collections made with --rgb)",
    "pose": "(N, 3) float32: the odometry observation (x forward, y left, yaw) in the start frame",
    "action": "(N,) uint8: the action taken (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT)",
    "expert_action": "(N,) uint8: the shortest-path expert's action in the same state",
    "goal": "(N, 2) float32: the goal in the start frame (x forward, y left), metres",
    "distance": "(N,) float32: geodesic distance from the agent to the goal, metres",
    "episode": "(N,) int32: row of the step's episode in the per-episode arrays",
    "step": "(N,) int16: step number within the episode (0 at reset)",
    "sketch": "(E, 3, S, S) uint8: the episode's sketch (RGB, channels first as a network takes it)",
    "sketch_start": "(E, 2) float32: start marker in sketch coordinates (0..1)",
    "sketch_goal": "(E, 2) float32: goal marker in sketch coordinates (0..1)",
    "sketch_heading": "(E, 1) float32: start heading on the sketch, radians (NaN under task v2, which gives none)",
    "episode_index": "(E,) int64: the split index the episode was played for (its seed; see meta.json)",
    "offsets": "(E + 1,) int64: first transition of each episode, then N",
}
"""Every array of a shard and what it holds (N transitions, E episodes; episodes in index order).

``rgb`` is there only in a collection whose settings say ``"rgb": true``; ``shard_arrays`` gives a
collection's own list."""
MAPPED = ("depth", "rgb", "sketch")
"""The large arrays the loader memory-maps; it reads the small ones whole."""
RECOLLECT = "delete {0} and rerun the collection with --resume to collect it again"


class DemoDataError(UserError, ValueError):
    """A collection is missing a file, or a file does not match its recorded sha256."""


def shard_name(number: int) -> str:
    """The folder name of shard ``number``."""
    return f"shard-{number:05d}"


def has_rgb(settings: dict[str, Any]) -> bool:
    """Whether a collection with ``settings`` stores the RGB camera (settings without ``rgb``: it does not)."""
    return bool(settings.get("rgb", False))


def shard_arrays(settings: dict[str, Any]) -> dict[str, str]:
    """The entries of ``ARRAYS`` that each shard of a collection with ``settings`` holds, in ``ARRAYS`` order."""
    return {key: doc for key, doc in ARRAYS.items() if key != "rgb" or has_rgb(settings)}


def meta_bytes(meta: dict[str, Any]) -> bytes:
    """A shard's ``meta.json`` as written (sorted keys: the same meta gives the same bytes)."""
    return (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode()


def read_index(root: Path) -> dict[str, Any]:
    """A collection's index; DemoDataError when it is missing or of another format version."""
    path = root / INDEX
    if not path.is_file():
        raise DemoDataError(
            f"no demonstrations at {root} (missing {path}); collect some with `skena-bench demos collect`"
        )
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise DemoDataError(f"{path} is not valid JSON") from None
    if index.get("format") != FORMAT or index.get("format_version") != FORMAT_VERSION:
        raise DemoDataError(
            f"{path} is format {index.get('format')!r} version {index.get('format_version')!r}; this skena-bench "
            f"reads {FORMAT!r} version {FORMAT_VERSION}: collect again with this version"
        )
    return index


def check_shard(folder: Path, meta_sha256: str | None = None) -> dict[str, Any]:
    """The shard's meta after checking every file against its sha256; DemoDataError naming the first bad file.

    ``meta_sha256`` (from the index) checks ``meta.json`` itself; the meta holds each array's sha256.
    """
    meta_path = folder / META
    if not meta_path.is_file():
        raise DemoDataError(f"{meta_path} is missing: the shard is gone or incomplete; {RECOLLECT.format(folder)}")
    data = meta_path.read_bytes()
    if meta_sha256 is not None and hashlib.sha256(data).hexdigest() != meta_sha256:
        raise DemoDataError(f"{meta_path} does not match its sha256 in the index; {RECOLLECT.format(folder)}")
    try:
        meta = json.loads(data)
    except json.JSONDecodeError:
        raise DemoDataError(f"{meta_path} is not valid JSON; {RECOLLECT.format(folder)}") from None
    for key, described in meta["arrays"].items():
        path = folder / f"{key}.npy"
        if not path.is_file():
            raise DemoDataError(f"{path} is missing; {RECOLLECT.format(folder)}")
        if sha256_file(path) != described["sha256"]:
            raise DemoDataError(f"{path} does not match its sha256 in {meta_path}; {RECOLLECT.format(folder)}")
    return meta


class DemoDataset:
    """The transitions of a collection, as torch tensors read through numpy memory maps.

    A map-style dataset for ``torch.utils.data.DataLoader``: ``ds[i]`` is one transition (a dict of
    tensors), ``ds[list_of_indices]`` a batch (pass ``sampler=BatchSampler(...)`` and
    ``batch_size=None`` to fetch whole batches at once, much faster than collating samples).
    Batches hold ``depth`` (B, 1, H, W) float32 metres, ``pose`` (B, 3), ``action`` and
    ``expert_action`` (B,) int64, ``goal`` (B, 2), ``distance`` (B,), the episode's ``sketch``
    (B, 3, S, S) uint8 with ``sketch_start``, ``sketch_goal`` (B, 2) and ``sketch_heading`` (B, 1),
    and ``episode_index`` and ``step`` (B,) int64 (to encode each sketch once per episode); a
    collection made with ``--rgb`` (``has_rgb``) adds ``rgb`` (B, 3, H, W) uint8, the RGB camera
    channels first, and one made without it has no ``rgb`` key. Sketches are stored once per
    episode and fetched per sample. ``numpy_batch`` needs no torch.
    """

    OPEN_SHARDS = 32
    """Shards kept open at a time (each holds two memory maps, three with RGB, and as many file descriptors)."""

    def __init__(self, root: str | Path, verify: bool = False):
        """Over the finished shards of the collection in ``root``; ``verify`` first checks every sha256."""
        self.root = Path(root)
        self.index = read_index(self.root)
        self.shards: list[dict[str, Any]] = self.index["shards"]
        for entry in self.shards:
            meta = self.root / entry["name"] / META
            if not meta.is_file():
                raise DemoDataError(f"{meta} is missing (the index lists {entry['name']}); "
                                    f"{RECOLLECT.format(meta.parent)}")  # fmt: skip
        self._starts = np.cumsum([0] + [s["transitions"] for s in self.shards])
        self._open: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        if verify:
            self.verify()

    @property
    def settings(self) -> dict[str, Any]:
        """The collection settings (split, episodes, resolution, renderer, seed, dataset hash ...)."""
        return self.index["settings"]

    @property
    def has_rgb(self) -> bool:
        """Whether the collection stores the RGB camera (collected with ``--rgb``): batches then hold ``rgb``."""
        return has_rgb(self.settings)

    @property
    def complete(self) -> bool:
        """Whether every planned shard is there (a collection still running, or killed, is not)."""
        return bool(self.index["complete"])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def verify(self) -> list[Path]:
        """Check every shard file against its sha256; the shard folders checked. DemoDataError names a bad file."""
        folders = [self.root / entry["name"] for entry in self.shards]
        for folder, entry in zip(folders, self.shards):
            check_shard(folder, entry["sha256"])
        return folders

    def episodes(self) -> list[dict[str, Any]]:
        """Every collected episode's record (index, episode_id, scene_id, d0, steps, success, ...), in order."""
        out = []
        for entry in self.shards:
            out += json.loads((self.root / entry["name"] / META).read_text())["episodes"]
        return out

    def _shard(self, number: int) -> dict[str, np.ndarray]:
        if number in self._open:
            self._open.move_to_end(number)
            return self._open[number]
        folder = self.root / self.shards[number]["name"]
        arrays = {}
        for key in shard_arrays(self.settings):
            path = folder / f"{key}.npy"
            try:
                arrays[key] = np.load(path, mmap_mode="r" if key in MAPPED else None, allow_pickle=False)
            except FileNotFoundError:
                raise DemoDataError(f"{path} is missing; {RECOLLECT.format(folder)}") from None
            except (ValueError, OSError) as exc:
                raise DemoDataError(f"{path} cannot be read ({exc}); check the collection with "
                                    f"`skena-bench demos verify {self.root}`") from None  # fmt: skip
        expected = self.shards[number]["transitions"]
        for key in ("depth", "rgb") if self.has_rgb else ("depth",):
            if len(arrays[key]) != expected:
                raise DemoDataError(f"{folder / f'{key}.npy'} holds {len(arrays[key])} transitions, the index "
                                    f"{expected}; {RECOLLECT.format(folder)}")  # fmt: skip
        self._open[number] = arrays
        while len(self._open) > self.OPEN_SHARDS:
            self._open.popitem(last=False)
        return arrays

    def numpy_batch(
        self, indices: Sequence[int] | np.ndarray, keys: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]:
        """Transitions ``indices`` (into 0..len-1) as numpy arrays, shaped as the class docstring says.

        ``keys`` limits the batch to those arrays (None: all), e.g. to skip the per-sample copies of the sketch.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"transition index outside 0..{len(self) - 1}")
        r, s, b = self.settings["resolution"], self.settings["sketch_size"], len(idx)
        out = {
            "depth": np.empty((b, 1, r, r), np.float32),
            "pose": np.empty((b, 3), np.float32),
            "action": np.empty(b, np.int64),
            "expert_action": np.empty(b, np.int64),
            "goal": np.empty((b, 2), np.float32),
            "distance": np.empty(b, np.float32),
            "sketch": np.empty((b, 3, s, s), np.uint8),
            "sketch_start": np.empty((b, 2), np.float32),
            "sketch_goal": np.empty((b, 2), np.float32),
            "sketch_heading": np.empty((b, 1), np.float32),
            "episode_index": np.empty(b, np.int64),
            "step": np.empty(b, np.int64),
        }
        if self.has_rgb:
            out["rgb"] = np.empty((b, 3, r, r), np.uint8)
        if keys is not None:
            unknown = sorted(set(keys) - set(out))
            if unknown:
                raise KeyError(f"no array {', '.join(unknown)} in these demonstrations; they hold {', '.join(out)}")
            out = {k: out[k] for k in keys}
        shard_of = np.searchsorted(self._starts, idx, side="right") - 1
        for number in np.unique(shard_of):
            where = np.nonzero(shard_of == number)[0]
            rows = idx[where] - self._starts[number]
            order = np.argsort(rows, kind="stable")  # a memory map reads fastest front to back
            where, rows = where[order], rows[order]
            a = self._shard(int(number))
            if "depth" in out:
                out["depth"][where, 0] = a["depth"][rows] / np.float32(DEPTH_SCALE)
            for key in ("rgb", "pose", "action", "expert_action", "goal", "distance", "step"):
                if key in out:
                    out[key][where] = a[key][rows]
            episodes = a["episode"][rows]
            for key in ("sketch", "sketch_start", "sketch_goal", "sketch_heading", "episode_index"):
                if key in out:
                    out[key][where] = a[key][episodes]
        return out

    def episode_sketches(self) -> dict[str, np.ndarray]:
        """Every episode's ``sketch`` (E, 3, S, S), ``sketch_start``, ``sketch_goal`` and ``sketch_heading``, in order.

        Stored once per episode, so this reads E sketches, not one per transition as ``numpy_batch`` would.
        """
        keys = ("sketch", "sketch_start", "sketch_goal", "sketch_heading")
        parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for number in range(len(self.shards)):
            a = self._shard(number)
            for key in keys:
                parts[key].append(np.asarray(a[key]))
        return {k: np.concatenate(v) for k, v in parts.items()}

    def batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, torch.Tensor]:
        """Transitions ``indices`` as a dict of torch tensors with a leading batch dimension."""
        import torch

        return {k: torch.from_numpy(v) for k, v in self.numpy_batch(indices).items()}

    def __getitem__(self, item: int | Sequence[int]) -> dict[str, torch.Tensor]:
        if isinstance(item, (int, np.integer)):
            return {k: v[0] for k, v in self.batch([int(item)]).items()}
        return self.batch(item)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_open"] = OrderedDict()  # a DataLoader worker opens its own memory maps
        return state
