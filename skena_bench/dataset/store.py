"""A built dataset on disk: manifest, episodes, sketches, checksums; the embedded default."""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from skena_bench.config import TaskConfig
from skena_bench.core import Episode, sha256_file
from skena_bench.dataset.generate import generate_episode, scene_episode_problems
from skena_bench.dataset.manifest import (
    DATASET_NAME,
    MANIFEST,
    DatasetError,
    Manifest,
    dataset_hash,
)
from skena_bench.dataset.scene_sources import SCENE_SOURCES
from skena_bench.dataset.splits import SPLITS, Split
from skena_bench.nav.geodesic import GeodesicCache
from skena_bench.scenes.types import Scene
from skena_bench.sim.world import World

WORLDS_KEPT = 8
"""Collision worlds a Dataset keeps for generating train episodes on demand (most recently used scenes)."""

EMBEDDED_VERSION = "3"
"""The version of the default dataset shipped inside the package: sor-procedural-v3 (task v2, the paper's)."""
EMBEDDED_DIR = Path(__file__).resolve().parent.parent / "data"
EMBEDDED_MANIFESTS_SHA256 = {
    "3": "89ee1bfaf9bd4778ca3923341db28f9104fe8365100fe695b01f5963da75ac22",
    "2": "0bb84ecafb6f240f78cc6a4145f5e8dd0293792493341eace8739aa89395e748",
}
"""sha256 of each embedded dataset's manifest, by version: the one checksum a manifest cannot carry itself
(rebuilds update it). v3 is the default; v2 stays for task v1's table (``--data sor-procedural-v2``)."""


def embedded_root(version: str = EMBEDDED_VERSION) -> Path:
    """The directory of the embedded dataset of ``version`` (``"3"`` or ``"2"``)."""
    if version not in EMBEDDED_MANIFESTS_SHA256:
        raise DatasetError(f"no embedded dataset version {version!r}; this release ships "
                           f"{', '.join(embedded_names())}")  # fmt: skip
    return EMBEDDED_DIR / f"{DATASET_NAME}-v{version}"


def embedded_names() -> tuple[str, ...]:
    """The names that reach the embedded datasets as ``--data`` (``sor-procedural-v3``, ``sor-procedural-v2``)."""
    return tuple(f"{DATASET_NAME}-v{v}" for v in EMBEDDED_MANIFESTS_SHA256)


EMBEDDED_ROOT = embedded_root()


def dataset_root(data: str | Path | None) -> Path:
    """Where ``--data`` points: None is the embedded default; the name of an embedded dataset
    (``sor-procedural-v2``) is that one, unless a directory of that name is here; anything else is a path."""
    if data is None:
        return EMBEDDED_ROOT
    path = Path(data)
    name = str(data)
    if name in embedded_names() and not (path / MANIFEST).is_file():
        return embedded_root(name.rsplit("-v", 1)[1])
    return path


def _embedded_sha256(root: Path) -> str | None:
    """The shipped manifest checksum when ``root`` is an embedded dataset's directory, else None."""
    resolved = root.resolve()
    for version, digest in EMBEDDED_MANIFESTS_SHA256.items():
        if resolved == embedded_root(version):
            return digest
    return None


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
        split = Split(self.name)
        entry = self.dataset.manifest.episode_files.get(split.group)
        if entry is None:
            raise DatasetError(
                f"split {self.name!r} is not materialised in {self.dataset.root}; "
                "run `skena-bench dataset build --train-episodes N --out DIR` and pass that directory"
            )
        path = self.dataset.root / entry
        style = split.style
        episodes = []
        try:
            for d in json.loads(path.read_text()):
                ep = Episode.from_dict(d)
                info = dict(ep.info)
                if style is not None:
                    info.update(info.pop("sketches")[style.value], sketch_style=style.value)
                episodes.append(Episode(**{**ep.__dict__, "split": self.name, "info": info}))
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:  # cut, edited or missing
            raise DatasetError(
                f"cannot read the episodes of {self.name} from {path} ({type(exc).__name__}: {exc}); restore the "
                "dataset (`skena-bench dataset verify` names every file that differs from its manifest)"
            ) from None
        return episodes

    def __len__(self) -> int:
        return self.dataset.manifest.splits[self.name].episodes

    def index_of(self, key: str) -> int:
        """The index of an episode given by its index in the split (``"3"``) or its id; a clear error otherwise."""
        episodes = self.episodes
        if key.isdigit() and int(key) < len(episodes):
            return int(key)
        for i, e in enumerate(episodes):
            if e.episode_id == key:
                return i
        raise DatasetError(f"no episode {key!r} in {self.name}; give an index 0..{len(episodes) - 1} or an id like "
                           f"{episodes[0].episode_id!r}")  # fmt: skip

    def sketch_image(self, episode: Episode) -> np.ndarray:
        """The shipped sketch of a val episode, uint8 (S, S, 3) RGB."""
        path = self.dataset.root / episode.info["sketch_file"]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"cannot read sketch {path}; run `skena-bench dataset verify`")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class Dataset:
    """A SoR-procedural dataset directory: the embedded default when ``root`` is None, an embedded one by name
    (``"sor-procedural-v2"``), or a path."""

    def __init__(self, root: str | Path | None = None):
        self.root = dataset_root(root)
        path = self.root / MANIFEST
        if not path.is_file():
            raise DatasetError(
                f"no dataset at {self.root} (missing {MANIFEST}); build one with `skena-bench dataset build`"
            )
        raw = path.read_bytes()
        self.manifest = Manifest.from_bytes(raw, path)
        self._manifest_sha256 = hashlib.sha256(raw).hexdigest()
        self._scenes: dict[str, Scene] = {}
        self._views: dict[str, SplitView] = {}
        self._worlds: OrderedDict[str, World] = OrderedDict()
        self._fields = GeodesicCache()

    @property
    def version(self) -> str:
        """The versioned dataset name, e.g. ``sor-procedural-v3``."""
        return f"{self.manifest.name}-v{self.manifest.version}"

    @property
    def hash(self) -> str:
        """sha256 over every file checksum and scene hash: identifies the dataset's content."""
        return self.manifest.dataset_hash

    def split(self, name: str) -> SplitView:
        """One split by name."""
        name = Split(name).value
        if name not in self.manifest.splits:
            raise DatasetError(f"split {name!r} is not in the dataset at {self.root}")
        if name not in self._views:
            self._views[name] = SplitView(self, name)
        return self._views[name]

    def split_names(self) -> list[str]:
        """Splits present, in the canonical order."""
        return [s for s in SPLITS if s in self.manifest.splits]

    def train_episode(
        self, index: int, world_of: Callable[[Scene], World] | None = None, cache: GeodesicCache | None = None
    ) -> Episode:
        """Train episode ``index``: the stored one when train is materialised, else generated on demand.

        On-demand episodes come from the manifest's full build config in the dataset's own scenes, so
        they are the episodes a build with ``--train-episodes`` would have stored (up to the 6-decimal
        rounding of stored numbers). ``world_of`` gives the collision world of a scene to check draws in
        (an env passes its own kept worlds) and ``cache`` the geodesic fields to reuse (an env passes its
        own, so the goal's field is marched once); by default the dataset keeps its own. Raises ValueError
        for an index outside the split.
        """
        total = len(self.split("train"))
        if not 0 <= index < total:
            raise ValueError(f"train episode index {index} is outside 0..{total - 1}")
        if self.manifest.splits["train"].materialised:
            return self.split("train").episodes[index]
        return generate_episode(
            self.manifest.config,
            "train",
            index,
            scene_of=self._scene_of_seed,
            world_of=world_of or self._collision_world,
            cache=cache or self._fields,
        )

    def _collision_world(self, scene: Scene) -> World:
        """A collision-only world of ``scene`` for checking drawn episodes, kept for the next draws there.

        The ``WORLDS_KEPT`` most recently used are kept: building one costs a PyBullet client (~15 ms).
        """
        key = scene.content_hash()
        if key in self._worlds:
            self._worlds.move_to_end(key)
            return self._worlds[key]
        world = self._worlds[key] = World(scene, TaskConfig(), visuals=False)
        if len(self._worlds) > WORLDS_KEPT:
            self._worlds.popitem(last=False)[1].close()
        return world

    def scene(self, scene_id: str) -> Scene:
        """A scene of the dataset, restored by the source its manifest entry names (``SCENE_SOURCES``: regenerated
        from its seed, or read from the dataset's copy) and checked against the shipped hash.

        Regenerated scenes are kept in an on-disk cache (``$SKENA_BENCH_CACHE``, default
        ``~/.cache/skena-bench``) so worker processes load them instead of generating each again;
        a cached file is used only when its content hash matches the manifest. Scenes are canonical
        (``skena_bench.scenes.types``), so a cached and a regenerated scene give the same grid, byte for byte.
        """
        if scene_id not in self._scenes:
            entry = self.manifest.scenes.get(scene_id)
            if entry is None:
                raise DatasetError(f"scene {scene_id!r} is not part of {self.version}")
            self._scenes[scene_id] = SCENE_SOURCES[entry.source]().restore(self.root, scene_id, entry)
        return self._scenes[scene_id]

    def _scene_of_seed(self, seed: int) -> Scene:
        for scene_id, entry in self.manifest.scenes.items():
            if entry.seed == seed:
                return self.scene(scene_id)
        raise DatasetError(f"no scene of seed {seed} in {self.version}; its manifest's config and scenes disagree")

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
        files = self.manifest.files
        split = Split(name)
        episode_file = self.manifest.episode_files.get(split.group)
        rels = [episode_file] if episode_file is not None else []
        if split.is_val:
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
        shipped = _embedded_sha256(self.root)
        if shipped is not None and self._manifest_sha256 != shipped:
            return f"checksum mismatch for {self.root / MANIFEST}: not the manifest this release ships"
        if dataset_hash(self.manifest.files, self.manifest.scenes) != self.hash:
            return f"{self.root / MANIFEST}: dataset_hash does not match its file list"
        return None

    def verify(self, deep: bool = False, progress: bool = False) -> list[str]:
        """Check the manifest, every file's sha256 and the dataset hash; the list of files checked.

        With ``deep``, also every stored episode against the episode rules (``episode_problems``).
        Raises ``DatasetError`` naming the manifest, the first file that is missing or differs, or
        every episode that breaks a rule. ``progress`` shows a bar over the episodes.
        """
        problem = self._manifest_problem()
        if problem is not None:
            raise DatasetError(problem)
        checked = []
        for rel, expected in sorted(self.manifest.files.items()):
            path = self.root / rel
            if not path.is_file():
                raise DatasetError(f"missing file {path}")
            actual = sha256_file(path)
            if actual != expected:
                raise DatasetError(f"checksum mismatch for {path}: sha256 {actual}, manifest says {expected}")
            checked.append(rel)
        if deep:
            episodes = self.stored_episodes()
            problems = self.episode_problems(episodes, progress=progress)
            if problems:
                listed = "; ".join(problems[:10]) + (f"; and {len(problems) - 10} more" if len(problems) > 10 else "")
                raise DatasetError(
                    f"{len(problems)} of {len(episodes)} stored episodes of {self.root} break the episode rules: "
                    f"{listed}"
                )
        return checked

    def stored_episodes(self) -> list[Episode]:
        """Every stored episode once: each val episode list (shared by its two styles) and a materialised train."""
        episodes: list[Episode] = []
        groups = set()
        for name in self.split_names():
            group = Split(name).group
            if group in self.manifest.episode_files and group not in groups:
                groups.add(group)
                episodes += self.split(name).episodes
        return episodes

    def episode_problems(self, episodes: list[Episode], progress: bool = False) -> list[str]:
        """``"<episode id>: <what is wrong>"`` for each episode that breaks a rule of this dataset, in order.

        The rules: the episode's scene is in the dataset, unseen exactly when the episode is val_unseen;
        start and goal on roomy navigable floor; the stored d0 is the geodesic on the scene's grid and
        lies within the manifest's constraints (distance, geodesic/Euclidean ratio, rooms crossed); the
        shortest-path expert reaches the goal in the PyBullet world.
        """
        task, constraints = TaskConfig(), self.manifest.config.constraints
        by_scene: dict[str, list[int]] = {}
        for i, episode in enumerate(episodes):
            by_scene.setdefault(episode.scene_id, []).append(i)
        problems: dict[int, str] = {}
        bar = tqdm(total=len(episodes), desc="episodes", unit="ep", disable=not progress)
        for scene_id, indices in by_scene.items():
            entry = self.manifest.scenes.get(scene_id)
            if entry is None:
                problems.update((i, f"scene {scene_id!r} is not part of {self.version}") for i in indices)
                bar.update(len(indices))
                continue
            unseen = [episodes[i].split is not None and Split(episodes[i].split).unseen for i in indices]
            found = scene_episode_problems(self.scene(scene_id), [episodes[i] for i in indices], constraints, task)
            for i, is_unseen, problem in zip(indices, unseen, found):
                if is_unseen != (entry.group == "unseen"):
                    problem = f"a {'val_unseen' if is_unseen else 'seen-split'} episode in {entry.group} scene"
                if problem is not None:
                    problems[i] = problem
            bar.update(len(indices))
        bar.close()
        return [f"{episodes[i].episode_id}: {problems[i]}" for i in sorted(problems)]
