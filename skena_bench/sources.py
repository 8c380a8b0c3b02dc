"""Where an env's episodes come from: an ``EpisodeSource`` protocol and the ``SOURCES`` table.

A source hands the env the episode to play next (``Handout``: the episode, its scene, the sketch the agent is
shown); the env only plays it. ``episode_source(spec, dataset)`` is the one place an ``EnvSpec`` picks its source:

- ``val``: a val split's episodes in their fixed order, each with its shipped sketch;
- ``user``: the same, with the user sketches of ``user_sketches`` shown where one was drawn;
- ``train``: train episodes drawn at random, sketched on the fly (a sketch that fails its checks: the next
  episode by ``TRAIN_REPLACEMENT_STRIDE``, so a reset never raises);
- ``fresh``: new episodes in procedural scenes, sketched on the fly;

and ``SketchShuffle`` wraps a val source for the sketch-shuffle control. ``GivenEpisodes`` plays a list of
episodes (``SkeNaEnv(source=GivenEpisodes(...))``, or one episode per reset with ``options={"episode": ...}``).
All randomness comes from the generator the env passes (its ``np_random``), in a fixed order.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.core import Episode, SketchStyle
from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, EpisodeConstraints, sample_episode
from skena_bench.dataset.scene_sources import PROCEDURAL
from skena_bench.dataset.store import Dataset, SplitView
from skena_bench.env_spec import EnvSpec
from skena_bench.errors import InvalidArgument
from skena_bench.nav.geodesic import GeodesicCache
from skena_bench.scenes.types import Scene
from skena_bench.sim.world import World
from skena_bench.sketch.markers import MarkerStyle, draw_markers
from skena_bench.sketch.pipeline import SketchConfig, SketchQualityError, draw_sketch
from skena_bench.sketch.user import load_user_sketch

TRAIN_REPLACEMENT_STRIDE = 7919
"""A train episode whose sketch fails the checks is replaced by episode ``(i + k * stride) % N``, k = 1, 2, ..."""
SKETCH_SHUFFLE_SEED = 0
"""Seed of the fixed sketch-shuffle permutation (``sketch_derangement``); part of the control's definition."""
FRESH_TRIES = 20
"""Fresh episodes drawn in a row before a reset gives up on sketching one."""


def wrap_angle(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def sketch_observation(image: np.ndarray, start: Any, goal: Any, heading: float) -> dict[str, np.ndarray]:
    """The observation's sketch keys: the image, its marker centres (clipped to [0, 1]) and its start heading."""
    return {
        "sketch": image,
        "sketch_start": np.clip(np.asarray(start, dtype=np.float32), 0.0, 1.0),
        "sketch_goal": np.clip(np.asarray(goal, dtype=np.float32), 0.0, 1.0),
        "sketch_heading": np.array([wrap_angle(float(heading))], dtype=np.float32),
    }


@dataclass(frozen=True)
class Handout:
    """One episode as a source hands it to the env."""

    episode: Episode
    """What is played and measured: the scene, start and goal."""
    scene: Scene
    """The episode's scene."""
    sketch: dict[str, np.ndarray]
    """What the agent is shown: ``sketch``, ``sketch_start``, ``sketch_goal``, ``sketch_heading``."""
    sketch_episode: Episode
    """The episode whose sketch is shown: ``episode`` itself, except under the sketch shuffle."""
    index: int | None = None
    """The episode's index in its split (None for fresh and given episodes)."""
    replaced: int = 0
    """Train episodes passed over for this one because their sketch failed the checks."""


@dataclass(frozen=True)
class SourceContext:
    """What the env lends its source for a draw: its task, its sketch style, its kept worlds and geodesic fields."""

    task: TaskConfig
    """The env's task (agent size, grid cell, sketch size)."""
    sketch_style: str
    """Style of sketches drawn on the fly: low, high or random (either, from the generator)."""
    world_of: Callable[[Scene], World]
    """The env's world of a scene, built (with its renderer) unless the env keeps it."""
    geodesics: GeodesicCache
    """The env's geodesic fields, so each goal's field is marched once."""

    def style(self, rng: np.random.Generator) -> SketchStyle:
        """The style of the next sketch drawn on the fly (one draw from ``rng`` when it is random)."""
        if self.sketch_style == "random":
            return SketchStyle.LOW if rng.random() < 0.5 else SketchStyle.HIGH
        return SketchStyle(self.sketch_style)

    def sketch_config(self, base: SketchConfig | None = None) -> SketchConfig:
        """``base`` (default ``SketchConfig()``) at the task's sketch size, the heading arrow drawn when the task
        gives the heading (v1) and not otherwise (v2)."""
        base = base or SketchConfig()
        markers = dataclasses.replace(base.markers, heading_arrow=self.task.heading_given)
        return dataclasses.replace(base, size=self.task.sketch_size, markers=markers)

    def drawn_sketch(self, scene: Scene, episode: Episode, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The sketch pipeline's drawing of ``episode`` at the task's sketch size, in a style from ``rng``."""
        sketch = draw_sketch(scene, episode, self.style(rng), config=self.sketch_config())
        return sketch_observation(sketch.image, sketch.start, sketch.goal, sketch.heading)


class EpisodeSource(Protocol):
    """Hands an env its next episode."""

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        """The episode a reset plays, given the reset's ``options`` (``episode_index`` where the source has an
        order); every random choice from ``rng``."""


def episode_index(value: Any) -> int:
    """``options["episode_index"]`` as an int; refuses bools, strings and floats."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
        raise InvalidArgument(f"episode_index={value!r}; give an integer index into the split")
    return int(value)


class ValSplit:
    """A val split's episodes in their fixed order (``options={"episode_index": i}`` jumps), with shipped sketches."""

    def __init__(self, dataset: Dataset, view: SplitView):
        self.dataset, self.view = dataset, view
        self.cursor = 0

    @classmethod
    def from_spec(cls, spec: EnvSpec, dataset: Dataset) -> ValSplit:
        return cls(dataset, dataset.split(str(spec.split)))

    @property
    def episodes(self) -> list[Episode]:
        """The split's episodes, in order."""
        return self.view.episodes

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        episodes = self.episodes
        if "episode_index" in options:
            index = episode_index(options["episode_index"])
            if not 0 <= index < len(episodes):
                raise InvalidArgument(f"episode_index {index} outside 0..{len(episodes) - 1} of {self.view.name}")
            self.cursor = index
        index = self.cursor % len(episodes)
        self.cursor += 1
        episode = episodes[index]
        scene = self.dataset.scene(episode.scene_id)
        return Handout(episode, scene, self.sketch_of(episode, context.task), episode, index=index)

    def image_of(self, episode: Episode) -> tuple[np.ndarray, Mapping[str, Any]]:
        """The sketch image shown for ``episode`` and the metadata holding its markers."""
        return self.view.sketch_image(episode), episode.info

    def sketch_of(self, episode: Episode, task: TaskConfig) -> dict[str, np.ndarray]:
        """The sketch observation shown for ``episode`` under ``task``, at its sketch size.

        A dataset made for task v2 stores its sketches with the two markers only; task v1 played on it is shown the
        start heading's arrow too, drawn over the stored image as the pipeline draws it (``draw_markers``).
        """
        image, info = self.image_of(episode)
        if task.heading_given and self.dataset.manifest.task_version != "1":
            image = image.copy()
            size = image.shape[0]
            start, goal = np.asarray(info["sketch_start"]) * size, np.asarray(info["sketch_goal"]) * size
            draw_markers(image, start, float(info["sketch_heading"]), goal, MarkerStyle(heading_arrow=True))
        if image.shape[0] != task.sketch_size:
            image = cv2.resize(image, (task.sketch_size,) * 2, interpolation=cv2.INTER_AREA)
        return sketch_observation(image, info["sketch_start"], info["sketch_goal"], info["sketch_heading"])


class UserSketches(ValSplit):
    """A val split as ``ValSplit``, each episode with a drawing in ``store`` shown that drawing instead."""

    def __init__(self, dataset: Dataset, view: SplitView, store: str):
        super().__init__(dataset, view)
        self.store = store

    @classmethod
    def from_spec(cls, spec: EnvSpec, dataset: Dataset) -> UserSketches:
        return cls(dataset, dataset.split(str(spec.split)), str(spec.user_sketches))

    def image_of(self, episode: Episode) -> tuple[np.ndarray, Mapping[str, Any]]:
        user = load_user_sketch(self.store, self.view.name, episode.episode_id)
        return user if user is not None else super().image_of(episode)


class TrainSplit:
    """Train episodes, drawn at random (or ``options={"episode_index": i}``), sketched on the fly.

    An episode whose sketch fails the quality checks is replaced by the next of
    ``(i + k * TRAIN_REPLACEMENT_STRIDE) % N``: the same index and style always give the same episode and sketch,
    and a reset never raises.
    """

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    @classmethod
    def from_spec(cls, spec: EnvSpec, dataset: Dataset) -> TrainSplit:
        return cls(dataset)

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        total = len(self.dataset.split("train"))
        given = options.get("episode_index")
        first = int(rng.integers(total)) if given is None else episode_index(given)
        style = context.style(rng)
        config = self.dataset.manifest.config
        sketch_config = context.sketch_config(config.sketch)
        for k in range(total):
            index = (first + k * TRAIN_REPLACEMENT_STRIDE) % total
            episode = self.dataset.train_episode(index, context.world_of, context.geodesics)
            scene = self.dataset.scene(episode.scene_id)
            try:
                sketch = draw_sketch(scene, episode, style, config.seed, sketch_config)
            except (SketchQualityError, ValueError):
                continue
            drawn = sketch_observation(sketch.image, sketch.start, sketch.goal, sketch.heading)
            return Handout(episode, scene, drawn, episode, index=index, replaced=k)
        raise RuntimeError("no train episode of this dataset can be sketched")  # pragma: no cover - a broken build


class FreshEpisodes:
    """New episodes in procedural scenes (a scene drawn from ``scene_seeds``), sketched on the fly."""

    def __init__(self, scene_seeds: Sequence[int] = SEEN_SCENE_SEEDS, constraints: EpisodeConstraints | None = None):
        self.scene_seeds = tuple(scene_seeds)
        self.constraints = constraints or EpisodeConstraints()

    @classmethod
    def from_spec(cls, spec: EnvSpec, dataset: Dataset | None) -> FreshEpisodes:
        return cls(spec.scene_seeds or SEEN_SCENE_SEEDS, spec.constraints)

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        t = context.task
        for _ in range(FRESH_TRIES):
            scene = PROCEDURAL.scene(self.scene_seeds[int(rng.integers(len(self.scene_seeds)))])
            grid = scene.navigability(t.agent_radius, t.grid_cell, t.agent_height)
            episode_id = f"{scene.name}:fresh-{int(rng.integers(2**32)):08x}"
            episode = sample_episode(scene, grid, rng, episode_id, self.constraints, cache=context.geodesics)
            try:
                return Handout(episode, scene, context.drawn_sketch(scene, episode, rng), episode)
            except (SketchQualityError, ValueError):
                continue
        raise RuntimeError(f"{FRESH_TRIES} fresh episodes in a row could not be sketched; check the scene seeds")


class GivenEpisodes:
    """The given episodes, in order and round again (``options={"episode_index": i}`` jumps), sketched on the fly.

    ``scenes[i]`` is episode i's scene; None (or no ``scenes``): the procedural scene of its ``scene_seed``.
    """

    def __init__(self, episodes: Sequence[Episode], scenes: Sequence[Scene | None] | None = None):
        if not episodes:
            raise InvalidArgument("GivenEpisodes needs at least one episode")
        self.episodes, self.scenes = list(episodes), list(scenes or [None] * len(episodes))
        self.cursor = 0

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> GivenEpisodes:
        """The one episode of a reset's ``options={"episode": Episode, "scene": Scene}``."""
        return cls([options["episode"]], [options.get("scene")])

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        if "episode_index" in options and "episode" not in options:  # a reset's own episode is not in the list
            index = episode_index(options["episode_index"])
            if not 0 <= index < len(self.episodes):
                raise InvalidArgument(
                    f"episode_index {index} outside 0..{len(self.episodes) - 1} of the given episodes"
                )
            self.cursor = index
        index = self.cursor % len(self.episodes)
        self.cursor += 1
        episode, scene = self.episodes[index], self.scenes[index]
        if scene is None:
            if episode.scene_seed is None:
                raise InvalidArgument(
                    f"episode {episode.episode_id} has no scene_seed; pass options={{'scene': Scene}}"
                )
            scene = PROCEDURAL.scene(episode.scene_seed)
        context.world_of(scene)  # first, so a scene the renderer cannot draw fails before any other work
        return Handout(episode, scene, context.drawn_sketch(scene, episode, rng), episode)


class SketchShuffle:
    """The sketch-shuffle control (SPEC section 7) over a val source: episode ``i`` is played in its own scene,
    from its own start to its own goal, but shown the sketch of episode ``permutation[i]`` of the same split (a
    fixed derangement, cross-scene where possible: ``sketch_derangement``)."""

    def __init__(self, inner: ValSplit):
        self.inner = inner
        self.permutation = sketch_derangement([e.scene_id for e in inner.episodes])
        """Episode ``i`` of the split shows the sketch of episode ``permutation[i]``."""

    def next_episode(self, rng: np.random.Generator, options: Mapping[str, Any], context: SourceContext) -> Handout:
        handout = self.inner.next_episode(rng, options, context)
        assert handout.index is not None
        partner = self.inner.episodes[int(self.permutation[handout.index])]
        sketch = self.inner.sketch_of(partner, context.task)
        return dataclasses.replace(handout, sketch=sketch, sketch_episode=partner)


SOURCES: dict[str, Any] = {"val": ValSplit, "user": UserSketches, "train": TrainSplit, "fresh": FreshEpisodes}
"""Source name -> class, each made from an ``EnvSpec`` and its dataset by ``from_spec`` (``GivenEpisodes`` is made
from its episodes)."""


def source_name(spec: EnvSpec) -> str:
    """The ``SOURCES`` name of the source an env made from ``spec`` plays."""
    if spec.split is None:
        return "fresh"
    if not spec.split.is_val:
        return "train"
    return "user" if spec.user_sketches is not None else "val"


def episode_source(spec: EnvSpec, dataset: Dataset | None) -> EpisodeSource:
    """The source of an env made from ``spec`` (``dataset``: the spec's, for a split), sketch-shuffled with
    ``spec.sketch_shuffle`` (which ``EnvSpec`` allows on val splits only)."""
    source = SOURCES[source_name(spec)].from_spec(spec, dataset)
    return SketchShuffle(source) if spec.sketch_shuffle else source


def reset_source(source: EpisodeSource, options: Mapping[str, Any]) -> EpisodeSource:
    """The source a reset plays from: the episode of ``options["episode"]`` when given, else ``source``."""
    if "episode" not in options:
        return source
    if isinstance(source, SketchShuffle):
        raise InvalidArgument(
            "options={'episode': ...} with sketch_shuffle=True: a given episode has no shuffled partner; "
            "play the split's episodes by index (options={'episode_index': i}) or make the env without "
            "sketch_shuffle"
        )
    return GivenEpisodes.from_options(options)


def sketch_derangement(scene_ids: Sequence[str], seed: int = SKETCH_SHUFFLE_SEED) -> np.ndarray:
    """The sketch-shuffle permutation of a split: episode ``i`` is shown the sketch of episode ``p[i]``.

    ``scene_ids[i]`` is the scene of the split's episode ``i``. ``p`` has no fixed point, and ``p[i]`` lies in
    another scene than ``i`` for every ``i`` whenever that is possible at all (no scene holds more than half
    the episodes: true of every shipped val split); otherwise as few episodes as the greedy repair below
    reaches keep a sketch of their own scene (never their own sketch). ``p`` depends only on the scene list
    and ``seed``: numpy's ``default_rng(seed).permutation(n)``, then, for each episode in order whose
    target is itself or in its own scene, a swap of targets with the first episode (in a second fixed random
    order) for which the swap strictly lowers the pair's cost (2 for a fixed point, 1 for the same scene,
    0 otherwise) and leaves neither a fixed point; repeated until no swap helps. Such a swap always exists for
    a fixed point, and for a same-scene target when no scene holds more than half the episodes, so the result
    is a derangement, cross-scene where possible.
    """
    scenes = list(scene_ids)
    n = len(scenes)
    if n < 2:
        raise InvalidArgument(
            f"a sketch shuffle needs at least 2 episodes to swap sketches between; this split has {n}"
        )
    rng = np.random.default_rng(seed)
    p = [int(t) for t in rng.permutation(n)]
    order = [int(j) for j in rng.permutation(n)]

    def cost(i: int, target: int) -> int:
        return 2 if target == i else int(scenes[target] == scenes[i])

    improved = True
    while improved:
        improved = False
        for i in range(n):
            if cost(i, p[i]) == 0:
                continue
            for j in order:
                if j == i:
                    continue
                new_i, new_j = cost(i, p[j]), cost(j, p[i])
                if new_i < 2 and new_j < 2 and new_i + new_j < cost(i, p[i]) + cost(j, p[j]):
                    p[i], p[j] = p[j], p[i]
                    improved = True
                    break
    return np.asarray(p, dtype=np.int64)
