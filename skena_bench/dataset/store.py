"""A built dataset on disk: manifest, episodes, sketches, checksums; the embedded default."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from skena_bench.dataset.episode import Episode
from skena_bench.dataset.splits import SPLITS, check_split, episode_group, split_style
from skena_bench.scenes.procedural import generate_apartment
from skena_bench.scenes.types import Scene

DATASET_NAME = "sor-procedural"
DATASET_VERSION = "2"
EMBEDDED_ROOT = Path(__file__).resolve().parent.parent / "data" / f"{DATASET_NAME}-v{DATASET_VERSION}"
MANIFEST = "manifest.json"
EMBEDDED_MANIFEST_SHA256 = "0bb84ecafb6f240f78cc6a4145f5e8dd0293792493341eace8739aa89395e748"
"""sha256 of the embedded manifest: the one checksum the manifest cannot carry itself (rebuilds update it)."""


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class DatasetError(RuntimeError):
    """A dataset on disk is missing, corrupt or from a newer version."""


MISSING = "missing"
"""Stands in for the sha256 of a file that is not on disk."""


@dataclass(frozen=True)
class SplitCheck:
    """The files one split reads, as they are on disk, against the manifest's checksums."""

    split_hash: str
    """sha256 over the sorted ``"rel:sha256\\n"`` lines of the split's files as found on disk."""
    episodes: int
    """Episodes in the split, as the manifest counts them."""
    modified: tuple[str, ...]
    """Sorted relative paths of the split's files that are missing or differ from the manifest, plus
    ``manifest.json`` when the manifest does not match its own dataset hash (or is not the shipped one)."""


@dataclass(frozen=True, eq=False)
class SplitView:
    """One split: its episodes in their fixed order, and their sketches."""

    dataset: Dataset
    name: str

    @cached_property
    def episodes(self) -> list[Episode]:
        """The split's episodes, in order (train: the materialised list, if built)."""
        group = episode_group(self.name)
        entry = self.dataset.manifest["episode_files"].get(group)
        if entry is None:
            raise DatasetError(
                f"split {self.name!r} is not materialised in {self.dataset.root}; "
                "run `skena-bench dataset build --train-episodes N --out DIR` and pass that directory"
            )
        data = json.loads((self.dataset.root / entry).read_text())
        style = split_style(self.name)
        episodes = []
        for d in data:
            ep = Episode.from_dict(d)
            info = dict(ep.info)
            if style is not None:
                info.update(info.pop("sketches")[style.value], sketch_style=style.value)
            episodes.append(Episode(**{**ep.__dict__, "split": self.name, "info": info}))
        return episodes

    def __len__(self) -> int:
        return self.dataset.manifest["splits"][self.name]["episodes"]

    def sketch_image(self, episode: Episode) -> np.ndarray:
        """The shipped sketch of a val episode, uint8 (S, S, 3) RGB."""
        path = self.dataset.root / episode.info["sketch_file"]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"cannot read sketch {path}; run `skena-bench dataset verify`")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class Dataset:
    """A SoR-procedural dataset directory (the embedded default when ``root`` is None)."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else EMBEDDED_ROOT
        path = self.root / MANIFEST
        if not path.is_file():
            raise DatasetError(
                f"no dataset at {self.root} (missing {MANIFEST}); build one with `skena-bench dataset build`"
            )
        raw = path.read_bytes()
        self.manifest: dict[str, Any] = json.loads(raw)
        self._manifest_sha256 = hashlib.sha256(raw).hexdigest()
        version = str(self.manifest.get("version"))
        if version != DATASET_VERSION:
            raise DatasetError(
                f"{path} is dataset version {version}; this skena-bench reads version {DATASET_VERSION}. "
                "Upgrade skena-bench or rebuild the dataset."
            )
        self._scenes: dict[str, Scene] = {}

    @property
    def version(self) -> str:
        """The versioned dataset name, e.g. ``sor-procedural-v2``."""
        return f"{self.manifest['name']}-v{self.manifest['version']}"

    @property
    def hash(self) -> str:
        """sha256 over every file checksum and scene hash: identifies the dataset's content."""
        return self.manifest["dataset_hash"]

    def split(self, name: str) -> SplitView:
        """One split by name."""
        check_split(name)
        if name not in self.manifest["splits"]:
            raise DatasetError(f"split {name!r} is not in the dataset at {self.root}")
        return SplitView(self, name)

    def split_names(self) -> list[str]:
        """Splits present, in the canonical order."""
        return [s for s in SPLITS if s in self.manifest["splits"]]

    def scene(self, scene_id: str) -> Scene:
        """A scene of the dataset, regenerated from its seed and checked against the shipped hash.

        Regenerated scenes are kept in an on-disk cache (``$SKENA_BENCH_CACHE``, default
        ``~/.cache/skena-bench``) so worker processes load them instead of generating each again;
        a cached file is used only when its content hash matches the manifest. Scenes are canonical
        (``skena_bench.scenes.types``), so a cached and a regenerated scene give the same grid, byte for byte.
        """
        if scene_id not in self._scenes:
            entry = self.manifest["scenes"].get(scene_id)
            if entry is None:
                raise DatasetError(f"scene {scene_id!r} is not part of {self.version}")
            scene = _cached_scene(entry["content_hash"]) or generate_apartment(entry["seed"])
            if scene.content_hash() != entry["content_hash"]:
                raise DatasetError(
                    f"scene {scene_id} regenerated with hash {scene.content_hash()[:12]}..., the dataset "
                    f"expects {entry['content_hash'][:12]}...: this skena-bench's scene generator differs from "
                    "the one that built the dataset"
                )
            _cache_scene(scene)
            self._scenes[scene_id] = scene
        return self._scenes[scene_id]

    def check_split(self, name: str) -> SplitCheck:
        """The hash of the files split ``name`` reads, as they are on disk, and which of them were modified.

        A val split reads its episode list and its sketch PNGs; ``train`` only its materialised episode
        list, if any. Modified or missing files never raise (the caller decides whether to refuse them
        or to mark its results not comparable); a split the dataset lacks raises ``DatasetError``.
        """
        try:
            episodes = len(self.split(name))
        except ValueError as err:
            raise DatasetError(str(err)) from None
        files = self.manifest["files"]
        episode_file = self.manifest["episode_files"].get(episode_group(name))
        rels = [episode_file] if episode_file is not None else []
        if split_style(name) is not None:
            rels += [rel for rel in files if rel.startswith(f"sketches/{name}/")]
        h = hashlib.sha256()
        modified = []
        for rel in sorted(rels):
            path = self.root / rel
            actual = sha256_file(path) if path.is_file() else MISSING
            h.update(f"{rel}:{actual}\n".encode())
            if actual != files.get(rel):
                modified.append(rel)
        if self._manifest_problem() is not None:
            modified.append(MANIFEST)
        return SplitCheck(split_hash=h.hexdigest(), episodes=episodes, modified=tuple(sorted(modified)))

    def _manifest_problem(self) -> str | None:
        """Why the loaded manifest cannot be trusted, or None when it can."""
        if self.root.resolve() == EMBEDDED_ROOT and self._manifest_sha256 != EMBEDDED_MANIFEST_SHA256:
            return f"checksum mismatch for {self.root / MANIFEST}: not the manifest this release ships"
        if dataset_hash(self.manifest) != self.hash:
            return f"{self.root / MANIFEST}: dataset_hash does not match its file list"
        return None

    def verify(self) -> list[str]:
        """Check the manifest, every file's sha256 and the dataset hash; the list of files checked.

        Raises ``DatasetError`` naming the manifest or the first file that is missing or differs.
        """
        problem = self._manifest_problem()
        if problem is not None:
            raise DatasetError(problem)
        checked = []
        for rel, expected in sorted(self.manifest["files"].items()):
            path = self.root / rel
            if not path.is_file():
                raise DatasetError(f"missing file {path}")
            actual = sha256_file(path)
            if actual != expected:
                raise DatasetError(f"checksum mismatch for {path}: sha256 {actual}, manifest says {expected}")
            checked.append(rel)
        return checked


def scene_cache_dir() -> Path:
    """Where regenerated scenes are cached."""
    return Path(os.environ.get("SKENA_BENCH_CACHE", Path.home() / ".cache" / "skena-bench")) / "scenes"


def _cached_scene(content_hash: str) -> Scene | None:
    path = scene_cache_dir() / f"{content_hash}.json.gz"
    try:
        scene = Scene.load(path)
    except (OSError, ValueError, KeyError, EOFError):
        return None
    return scene if scene.content_hash() == content_hash else None


def _cache_scene(scene: Scene) -> None:
    directory = scene_cache_dir()
    path = directory / f"{scene.content_hash()}.json.gz"
    if path.exists():
        return
    tmp = directory / f".{scene.content_hash()}.{os.getpid()}.tmp.gz"  # per process, then an atomic rename
    try:
        directory.mkdir(parents=True, exist_ok=True)
        scene.save(tmp)
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home only costs regeneration time


def dataset_hash(manifest: dict[str, Any]) -> str:
    """sha256 of the sorted file checksums and scene hashes."""
    h = hashlib.sha256()
    for rel, digest in sorted(manifest["files"].items()):
        h.update(f"{rel}:{digest}\n".encode())
    for scene_id, entry in sorted(manifest["scenes"].items()):
        h.update(f"{scene_id}:{entry['content_hash']}\n".encode())
    return h.hexdigest()
