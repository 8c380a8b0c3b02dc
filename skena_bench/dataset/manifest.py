"""The manifest of a built dataset, as typed, frozen dataclasses: read, checked and written here only.

``Manifest.from_bytes`` is the one place a ``manifest.json`` is parsed: every key must be present
with the declared type, or a ``DatasetError`` names the key. ``Manifest.to_bytes`` is the one place
it is written; a manifest read and written again is byte-identical to the file. A value None is
never written, and a key left out reads as None where its type allows None: so a field added in
a later version that is None in an earlier one's config (v3's ``DatasetConfig.d0_strata``) leaves
the earlier manifests as they were, byte for byte.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from skena_bench.dataset.generate import DatasetConfig
from skena_bench.dataset.splits import SPLITS
from skena_bench.errors import UserError
from skena_bench.sketch.pipeline import SKETCH_KEYS_SINCE_V1

DATASET_NAME = "sor-procedural"
DATASET_VERSION = "3"
"""The dataset version a build makes by default (``DatasetConfig()``): v3, val episodes drawn to d0 quotas."""
READABLE_VERSIONS: tuple[str, ...] = ("2", "3")
"""The dataset versions this skena-bench reads and verifies: v2 (built by ``DatasetConfig.v2()``) and v3. A
manifest's version is its config's layout (``DatasetConfig.dataset_version``)."""
MANIFEST = "manifest.json"


class DatasetError(UserError, RuntimeError):
    """A dataset on disk is missing, corrupt or from a newer version."""


@dataclass(frozen=True)
class SplitEntry:
    """One split as the manifest lists it."""

    episodes: int
    """Episodes in the split (train: its size, whether materialised or generated on demand)."""
    style: Literal["low", "high", "mixed"]
    """Sketch style of a val split; ``mixed`` for train, drawn in either style."""
    scenes: int
    """Scenes the split's episodes are drawn from."""
    materialised: bool | None = None
    """Train only: whether its episodes are stored (None, and absent from the file, for val splits)."""


@dataclass(frozen=True)
class SceneEntry:
    """One scene of the dataset: how to regenerate (or where to read) it and the hash it must then have."""

    seed: int
    """Seed of the procedural scene generator; for an imported scene, its number in the build (sorted by name)."""
    group: Literal["seen", "unseen"]
    """``seen``: train and val_seen; ``unseen``: val_unseen only."""
    content_hash: str
    """``Scene.content_hash()`` of the regenerated (or stored) scene."""
    rooms: int
    """Rooms in the scene."""
    floor_area: float
    """Floor area, m^2 (2 decimals)."""
    file: str | None = None
    """An imported scene's file in the dataset (``scenes/<name>.json.gz``, checksummed in ``files``); None (and
    absent from the file) for a procedural scene, which is regenerated from its seed."""

    @property
    def source(self) -> str:
        """The kind of source the scene is restored from (a key of ``scene_sources.SCENE_SOURCES``)."""
        return "procedural" if self.file is None else "imported"


@dataclass(frozen=True)
class SkippedScene:
    """A scene the build was given and left out: it cannot yield an episode under the build's constraints."""

    seed: int
    """Its number in the build, as ``SceneEntry.seed`` (the build's config no longer lists it)."""
    group: Literal["seen", "unseen"]
    """The group it was given for."""
    reason: str
    """Why it yields no episode: what the scene has against what an episode needs."""


@dataclass(frozen=True)
class Manifest:
    """Everything a dataset directory declares about itself (``manifest.json``)."""

    name: str
    """Dataset name, e.g. ``sor-procedural``."""
    version: str
    """Dataset version, one of ``READABLE_VERSIONS`` (a reader refuses any other): the layout of its config."""
    task_version: str
    """The task version (``skena_bench.config.TASK_VERSION``) the episodes were made for."""
    scene_generator_version: int
    """Version of the procedural scene generator that made the scenes."""
    sketch_pipeline_version: int
    """Version of the sketch pipeline that drew the sketches."""
    config: DatasetConfig
    """The full build config: train episodes are regenerated on demand from it."""
    splits: dict[str, SplitEntry]
    """Each split present, by name."""
    episode_files: dict[str, str]
    """Stored episode list of each group (``val_seen``, ``val_unseen``, a materialised ``train``), relative path."""
    scenes: dict[str, SceneEntry]
    """Each scene, by ``Scene.name``."""
    quality: dict[str, int]
    """Counts of the automated quality checks: episodes dropped, sketches regenerated."""
    files: dict[str, str]
    """sha256 of every data file, by relative path."""
    dataset_hash: str
    """``dataset_hash(files, scenes)``: identifies the dataset's content."""
    skipped: dict[str, SkippedScene] | None = None
    """The scenes the build left out, by ``Scene.name``, and why; None (and absent from the file) when it kept every
    scene it was given, as every manifest written before this field did."""

    @classmethod
    def from_bytes(cls, raw: bytes, source: str | Path = MANIFEST) -> Manifest:
        """The manifest in ``raw``; DatasetError naming ``source`` and the key when a key is missing or mistyped."""
        try:
            data = json.loads(raw)
        except ValueError as err:
            raise DatasetError(f"{source} is not valid JSON ({err}); restore it or rebuild the dataset") from None
        if not isinstance(data, dict):
            raise DatasetError(f"{source} holds a {type(data).__name__}, not a manifest object")
        version = str(data.get("version"))
        if version not in READABLE_VERSIONS:  # checked first: another version may have other keys
            raise DatasetError(
                f"{source} is dataset version {version}; this skena-bench reads versions "
                f"{' and '.join(READABLE_VERSIONS)}. Upgrade skena-bench or rebuild the dataset."
            )
        if data.get("sketch_pipeline_version") == 1 and isinstance(data.get("config"), dict):
            data["config"] = {**data["config"], "sketch": _sketch_record_of_v1(data["config"].get("sketch"))}
        try:
            manifest = _decode(cls, data, "")
        except _KeyProblem as err:
            raise DatasetError(f"{source}: {err}; restore the manifest or rebuild the dataset") from None
        if manifest.config.dataset_version != version:  # the version is the config's layout
            problem = ("is missing (a version 3 config draws its val episodes to d0 strata)" if version == "3" else
                       f"is there, and a version {version} config has no d0 strata")  # fmt: skip
            raise DatasetError(f"{source}: key 'config.d0_strata' {problem}; restore the manifest or rebuild the "
                               "dataset")  # fmt: skip
        unknown = sorted(set(manifest.splits) - set(SPLITS))
        if unknown:
            raise DatasetError(f"{source}: key 'splits.{unknown[0]}' is not a split; splits: {', '.join(SPLITS)}")
        return manifest

    def to_bytes(self) -> bytes:
        """The manifest file's bytes: sorted keys, one-space indent, a final newline. A pipeline-1 manifest is
        written without the sketch keys pipeline 2 added (``SKETCH_KEYS_SINCE_V1``), as it was read."""
        data = _encode(self)
        if self.sketch_pipeline_version == 1:
            sketch = data["config"]["sketch"]
            for part, keys in SKETCH_KEYS_SINCE_V1.items():
                for key in keys:
                    sketch.get(part, {}).pop(key, None)
        return (json.dumps(data, indent=1, sort_keys=True) + "\n").encode()


def _sketch_record_of_v1(sketch: Any) -> Any:
    """A pipeline-1 manifest's ``config.sketch`` with the keys pipeline 2 added (present keys win)."""
    if not isinstance(sketch, dict):
        return sketch
    return {**sketch, **{k: {**extra, **sketch.get(k, {})} for k, extra in SKETCH_KEYS_SINCE_V1.items()}}


def dataset_hash(files: Mapping[str, str], scenes: Mapping[str, SceneEntry]) -> str:
    """sha256 of the sorted file checksums and scene hashes."""
    h = hashlib.sha256()
    for rel, digest in sorted(files.items()):
        h.update(f"{rel}:{digest}\n".encode())
    for scene_id, entry in sorted(scenes.items()):
        h.update(f"{scene_id}:{entry.content_hash}\n".encode())
    return h.hexdigest()


class _KeyProblem(ValueError):
    """A key of the manifest is missing, unknown or of the wrong type (the message names it)."""


@cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _decode(tp: Any, value: Any, key: str) -> Any:
    """``value`` (parsed JSON) as type ``tp``: dataclasses, dicts, tuples, literals, optionals, scalars."""
    origin, args = get_origin(tp), get_args(tp)
    if dataclasses.is_dataclass(tp):
        return _decode_dataclass(tp, value, key)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _decode(inner, value, key)
    if origin is Literal:
        if value not in args:
            raise _KeyProblem(f"key {key!r} is {value!r}, expected one of {', '.join(map(repr, args))}")
        return value
    if origin is dict:
        _expect(isinstance(value, dict), key, value, "an object")
        return {k: _decode(args[1], v, f"{key}.{k}") for k, v in value.items()}
    if origin is tuple:
        _expect(isinstance(value, list), key, value, "a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        _expect(len(value) == len(args), key, value, f"a list of {len(args)}")
        return tuple(_decode(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:  # JSON has one number type: an int is a float (kept as written, so it writes back the same)
        _expect(isinstance(value, (int, float)) and not isinstance(value, bool), key, value, "a number")
    elif tp is int:
        _expect(isinstance(value, int) and not isinstance(value, bool), key, value, "an integer")
    elif tp in (str, bool):
        _expect(isinstance(value, tp), key, value, "a string" if tp is str else "true or false")
    else:
        raise TypeError(f"manifest field {key!r} has a type the manifest reader does not know: {tp!r}")
    return value


def _decode_dataclass(cls: type, value: Any, key: str) -> Any:
    _expect(isinstance(value, dict), key or "the manifest", value, "an object")
    prefix = f"{key}." if key else ""
    unknown = sorted(set(value) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise _KeyProblem(f"key {prefix + unknown[0]!r} is not a field of {cls.__name__}")
    hints = _hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in value:
            kwargs[f.name] = _decode(hints[f.name], value[f.name], prefix + f.name)
        elif _admits_none(hints[f.name]):  # None is never written: a key left out is None
            kwargs[f.name] = None
        else:
            raise _KeyProblem(f"key {prefix + f.name!r} is missing")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as err:
        raise _KeyProblem(f"key {key or 'the manifest'!r} is not a valid {cls.__name__}: {err}") from None


def _admits_none(tp: Any) -> bool:
    """Whether the type ``tp`` allows None (``X | None``)."""
    return get_origin(tp) in (Union, types.UnionType) and type(None) in get_args(tp)


def _expect(ok: bool, key: str, value: Any, what: str) -> None:
    if not ok:
        raise _KeyProblem(f"key {key!r} is {type(value).__name__} {json.dumps(value)[:40]}, expected {what}")


def _encode(value: Any) -> Any:
    """The JSON form of a manifest value: dataclasses as objects (a field that is None left out)."""
    if dataclasses.is_dataclass(value):
        return {
            f.name: _encode(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if getattr(value, f.name) is not None
        }
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_encode(v) for v in value]
    return value
