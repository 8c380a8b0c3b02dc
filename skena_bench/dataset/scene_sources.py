"""Where a dataset's scenes come from: a ``SceneSource`` protocol and the ``SCENE_SOURCES`` table.

The builder (``dataset.build``) asks a source for scene number k (the manifest's ``seed``) and what the dataset
keeps of it; the store (``dataset.store``) asks the source its manifest entry names to restore that scene. Adding
a kind of scene is one class here and one line in ``SCENE_SOURCES``; nothing else switches on the kind.
"""

from __future__ import annotations

import functools
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Protocol

from skena_bench.core import sha256_file
from skena_bench.dataset.manifest import DATASET_NAME, DatasetError, SceneEntry
from skena_bench.errors import InvalidArgument
from skena_bench.scenes.procedural import cached_apartment, generate_apartment
from skena_bench.scenes.types import Scene

SCENES = "scenes"
"""Folder of a dataset built on imported scenes that holds their scene files."""
IMPORTED_DATASET_NAME = "sor-imported"
"""The name of a dataset built on imported scenes (``skena-bench dataset build --scene-dir``)."""


class SceneSource(Protocol):
    """Scene number k of a dataset, for the builder that makes it and the store that restores it."""

    kind: ClassVar[str]
    """The source's name in ``SCENE_SOURCES``, as a manifest's scene entry implies it (``SceneEntry.source``)."""
    dataset_name: ClassVar[str]
    """The name of a dataset built on this source's scenes."""
    boxes_only: ClassVar[bool]
    """Whether its scenes are made of vertical boxes only (what the fast renderer draws: ``eval --renderer auto``)."""

    def count(self) -> int | None:
        """How many scenes the source holds (None: as many as there are numbers)."""

    def scene(self, number: int) -> Scene:
        """Scene ``number`` as the builder makes it."""

    def stored_file(self, number: int) -> str | None:
        """The dataset's own copy of scene ``number`` (relative path), or None when it is regenerated."""

    def store_into(self, folder: Path, numbers: Iterable[int]) -> tuple[SceneSource, dict[str, str]]:
        """Copy what the dataset keeps of scenes ``numbers`` (those the build uses) into the dataset ``folder``: (a
        source reading those copies, for the build's workers, each scene under its number here; {relative path:
        sha256} of the copies)."""

    def restore(self, root: Path, scene_id: str, entry: SceneEntry) -> Scene:
        """The scene of a built dataset at ``root``, checked against ``entry.content_hash`` (``DatasetError``)."""


@dataclass(frozen=True)
class ProceduralScenes:
    """Procedural apartments: scene number k is ``generate_apartment(k)``; a built dataset regenerates them from
    their seeds, keeping each in an on-disk cache (``scene_cache_dir``) so worker processes load it instead."""

    kind: ClassVar[str] = "procedural"
    dataset_name: ClassVar[str] = DATASET_NAME
    boxes_only: ClassVar[bool] = True

    def count(self) -> int | None:
        return None

    def scene(self, number: int) -> Scene:
        return cached_apartment(number)

    def stored_file(self, number: int) -> str | None:
        return None

    def store_into(self, folder: Path, numbers: Iterable[int]) -> tuple[SceneSource, dict[str, str]]:
        return self, {}

    def restore(self, root: Path, scene_id: str, entry: SceneEntry) -> Scene:
        scene = _cached_scene(entry.content_hash) or generate_apartment(entry.seed)
        if scene.content_hash() != entry.content_hash:
            raise DatasetError(
                f"scene {scene_id} regenerated with hash {scene.content_hash()[:12]}..., the dataset "
                f"expects {entry.content_hash[:12]}...: this skena-bench's scene generator differs from "
                "the one that built the dataset"
            )
        _cache_scene(scene)
        return scene


@dataclass(frozen=True)
class ImportedScenes:
    """The scene files of a folder written by ``skena-bench scenes import``: scene number k is the k-th by name;
    a built dataset keeps a checksummed copy of each (``scenes/<name>.json.gz``)."""

    folder: str = ""
    """The folder of scene files (unused when restoring, which reads the dataset's copies)."""
    names: tuple[str, ...] | None = None
    """The scene files by number, as names in ``folder``; None: the folder's scene files sorted by name. A build's
    copy (``store_into``) names the files of the folder it was made from, so every scene keeps its number there
    when scenes the build skipped are not copied."""
    kind: ClassVar[str] = "imported"
    dataset_name: ClassVar[str] = IMPORTED_DATASET_NAME
    boxes_only: ClassVar[bool] = False

    def files(self) -> list[Path]:
        """The scene files in build order (sorted by name), scene number k the k-th."""
        if self.names is not None:
            return [Path(self.folder) / name for name in self.names]
        return imported_scene_files(self.folder)

    def count(self) -> int | None:
        return len(self.files())

    def scene(self, number: int) -> Scene:
        return _imported_scene(str(self.files()[number]))

    def stored_file(self, number: int) -> str | None:
        return f"{SCENES}/{self.files()[number].name}"

    def store_into(self, folder: Path, numbers: Iterable[int]) -> tuple[SceneSource, dict[str, str]]:
        (folder / SCENES).mkdir()
        paths = self.files()
        files = {}
        for number in sorted(set(numbers)):
            path = paths[number]
            shutil.copyfile(path, folder / SCENES / path.name)
            files[f"{SCENES}/{path.name}"] = sha256_file(folder / SCENES / path.name)
        return ImportedScenes(str(folder / SCENES), tuple(p.name for p in paths)), files

    def restore(self, root: Path, scene_id: str, entry: SceneEntry) -> Scene:
        path = root / str(entry.file)
        if not path.is_file():
            raise DatasetError(f"scene file {path} is missing; restore it or rebuild the dataset")
        scene = Scene.load(path)
        if scene.content_hash() != entry.content_hash:
            raise DatasetError(
                f"scene file {path} has hash {scene.content_hash()[:12]}..., the dataset "
                f"expects {entry.content_hash[:12]}...: restore it or rebuild the dataset"
            )
        return scene


SCENE_SOURCES: dict[str, type[SceneSource]] = {
    ProceduralScenes.kind: ProceduralScenes,
    ImportedScenes.kind: ImportedScenes,
}
"""Scene source kind -> class: ``procedural`` (seeds of the generator), ``imported`` (files of a folder)."""
PROCEDURAL = ProceduralScenes()
"""The procedural scenes (the source of the shipped dataset and of fresh episodes)."""


def imported_scene_files(scene_dir: str | Path) -> list[Path]:
    """The scene files of a folder written by ``skena-bench scenes import``, in build order (sorted by name): scene
    number k of an imported build (its "seed") is the k-th."""
    files = sorted(Path(scene_dir).glob("*.json.gz"))
    if not files:
        raise InvalidArgument(f"--scene-dir {scene_dir} holds no scene files (*.json.gz); make them with "
                              "`skena-bench scenes import MESH... --out DIR`")  # fmt: skip
    return files


@functools.lru_cache(maxsize=8)
def _imported_scene(path: str) -> Scene:
    return Scene.load(path)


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
