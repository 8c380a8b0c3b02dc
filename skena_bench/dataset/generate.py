"""Drawing the episodes of a SoR-procedural build: which scene, which random stream, which checks.

Every episode is a pure function of (dataset config, split group, index): the builder draws the
val episodes (and their sketches) through ``episode_draws``, and a built dataset regenerates its
train episodes on demand through the same function, so the two never drift apart. A stratified
val episode (v3: ``DatasetConfig.d0_strata``) is one of (config, group, index, its ``ValSlot``),
the slot fixed up front from the config and the scenes (``strata.val_slots``).
"""

from __future__ import annotations

import dataclasses
import numbers
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from skena_bench.config import TaskConfig
from skena_bench.core import Episode
from skena_bench.dataset.sampling import (
    SEEN_SCENE_SEEDS,
    UNSEEN_SCENE_SEEDS,
    V2_UNSEEN_SCENE_SEEDS,
    EpisodeConstraints,
    NoEpisodeFound,
    rule_problem,
    sample_episode,
)
from skena_bench.dataset.strata import D0Strata, StratumUnfilled, ValSlot
from skena_bench.errors import InvalidArgument
from skena_bench.nav.expert import ShortestPathExpert
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField
from skena_bench.scenes.procedural import cached_apartment
from skena_bench.scenes.types import Scene
from skena_bench.sim.world import World
from skena_bench.sketch.markers import MarkerStyle
from skena_bench.sketch.pipeline import SketchConfig, pipeline_1_config

GROUP_CODES = {"val_seen": 1, "val_unseen": 2, "train": 3}
"""Each episode list draws from its own random stream."""

Layout = Literal["v2", "v3"]
"""How a build splits its scenes and draws its val episodes: one per dataset version (``DatasetConfig.layout``)."""
UNSEEN_SHARE: dict[str, float] = {"v2": 11 / 71, "v3": 1 / 3}
"""The share of a build's scenes held out as unseen, per layout. v2: 60:11, the paper's Matterport3D split. v3: 2:1
(60:30), as 11 scenes were too few: 400 unseen episodes on 11 scenes (36 each) let a few layouts set the unseen score
and its d0 distribution; with 30 (13 each) one scene weighs on the unseen score twice as much as on the seen one
(60 scenes, 7 each), not five times, and the unseen group holds enough large scenes for every d0 bin's quota."""


@dataclass(frozen=True)
class DatasetConfig:
    """What a SoR-procedural build contains."""

    seed: int = 0
    """Root seed of every episode draw."""
    seen_scenes: tuple[int, ...] = SEEN_SCENE_SEEDS
    """Scene seeds for train and val_seen."""
    unseen_scenes: tuple[int, ...] = UNSEEN_SCENE_SEEDS
    """Scene seeds for val_unseen only."""
    val_episodes: int = 400
    """Episodes per val split (each drawn in both styles)."""
    train_episodes: int = 54_000
    """Size of the train split (generated on demand unless materialised)."""
    constraints: EpisodeConstraints = field(default_factory=EpisodeConstraints)
    """What makes a start-goal pair a valid episode (distances, rooms crossed, ratio)."""
    sketch: SketchConfig = field(default_factory=lambda: SketchConfig(markers=MarkerStyle(heading_arrow=False)))
    """Every knob of the sketch pipeline the val sketches are drawn with."""
    max_redraws: int = 20
    """Episodes redrawn per index when sampling, solving or sketching fails, before the build stops."""
    d0_strata: D0Strata | None = field(default_factory=D0Strata)
    """The d0 bins and quotas both val groups are drawn to (v3); None: each val episode drawn in the next scene in
    turn, whatever its d0, as v2 was (absent from a v2 manifest)."""

    def __post_init__(self) -> None:
        if set(self.seen_scenes) & set(self.unseen_scenes):
            raise InvalidArgument("a scene cannot be both seen and unseen")
        if not self.seen_scenes or not self.unseen_scenes:
            raise InvalidArgument("a dataset needs at least one seen and one unseen scene")
        if not _whole(self.seed, 0):
            raise InvalidArgument(f"--seed {self.seed}: a seed is a whole number 0 or more (numpy's seed sequences "
                                  "take no negative numbers); give e.g. --seed 0")  # fmt: skip
        if not _whole(self.val_episodes, 1):
            raise InvalidArgument(f"--val-episodes {self.val_episodes}: each val split needs at least 1 episode; "
                                  "give 1 or more (the default is 400)")  # fmt: skip
        if not _whole(self.train_episodes, 0):
            raise InvalidArgument(f"train_episodes {self.train_episodes}: give 0 or more")
        if not _whole(self.max_redraws, 1):
            raise InvalidArgument(f"max_redraws {self.max_redraws}: give 1 or more")
        negative = [s for s in (*self.seen_scenes, *self.unseen_scenes) if not _whole(s, 0)]
        if negative:
            raise InvalidArgument(f"scene number {negative[0]}: scene numbers (seeds) are whole numbers 0 or more")
        strata, c = self.d0_strata, self.constraints
        if strata is not None and not c.min_geodesic <= strata.edges[0] < strata.edges[-1] <= c.max_geodesic:
            raise InvalidArgument(f"d0_strata's bins span {strata.edges[0]:g}-{strata.edges[-1]:g} m, outside the "
                                  f"episodes' {c.min_geodesic:g}-{c.max_geodesic:g} m: give bins within the "
                                  "constraints' geodesic range (or d0_strata=None)")  # fmt: skip

    @property
    def layout(self) -> Layout:
        """``v3`` when the val episodes are drawn to d0 quotas (``d0_strata``), else ``v2``."""
        return "v2" if self.d0_strata is None else "v3"

    @property
    def task_version(self) -> str:
        """The task version its val sketches are drawn for: 1 when they show the start heading's arrow (v2's
        layout), else 2 (the paper's task: the markers only)."""
        return "1" if self.sketch.markers.heading_arrow else "2"

    @property
    def dataset_version(self) -> str:
        """The dataset version a build of this config is (its manifest's ``version``): ``3``, or ``2`` for v2's
        layout, so a v2 build is v2 as it always was."""
        return self.layout[1:]

    @classmethod
    def v2(cls, **kwargs: Any) -> DatasetConfig:
        """SoR-procedural v2's build config (the embedded v2 dataset's, with ``kwargs`` changed): 60 seen and 11
        unseen scenes (the paper's split), val episodes drawn scene by scene in turn with no d0 quotas."""
        return cls(**{"unseen_scenes": V2_UNSEEN_SCENE_SEEDS, **_layout_fields("v2"), **kwargs})

    @classmethod
    def with_scene_count(cls, total: int, layout: Layout = "v3", **kwargs: Any) -> DatasetConfig:
        """The default seeds cut down (or extended) to ``total`` scenes, a third of them unseen (``UNSEEN_SHARE``:
        60:30 for 90, where too few unseen scenes let a handful of layouts set the unseen score), or 60:11 for
        ``layout="v2"`` (v2's and the paper's split)."""
        if not _whole(total, 2):
            raise InvalidArgument(f"--scenes {total}: a dataset needs at least 2 scenes (one seen, one unseen); "
                                  "give --scenes 2 or more (the default is 90: 60 seen, 30 unseen)")  # fmt: skip
        unseen = _unseen_count(total, layout)
        return cls(
            seen_scenes=tuple(range(total - unseen)),
            unseen_scenes=tuple(UNSEEN_SCENE_SEEDS[0] + k for k in range(unseen)),
            **_layout_fields(layout),
            **kwargs,
        )

    @classmethod
    def imported(cls, count: int, layout: Layout = "v3", **kwargs: Any) -> DatasetConfig:
        """For ``count`` imported scenes (numbered 0..count-1 by name): the last third unseen (``UNSEEN_SHARE``:
        enough unseen scenes that a few do not set the unseen score), or the last 11 in 71 for ``layout="v2"``."""
        if count < 2:
            raise InvalidArgument(f"a dataset needs at least 2 scenes (one seen, one unseen); the folder holds "
                                  f"{count}: import more (a multi-storey model gives one per storey)")  # fmt: skip
        unseen = _unseen_count(count, layout)
        return cls(seen_scenes=tuple(range(count - unseen)), unseen_scenes=tuple(range(count - unseen, count)),
                   **_layout_fields(layout), **kwargs)  # fmt: skip

    def scene_seeds(self, group: str) -> tuple[int, ...]:
        """The scene seeds an episode list draws from (val_unseen: the unseen ones; train, val_seen: the seen)."""
        return self.unseen_scenes if group == "val_unseen" else self.seen_scenes

    def scene_seed(self, group: str, index: int) -> int:
        """The seed of the scene episode ``index`` of ``group`` lies in (the scenes taken in turn)."""
        seeds = self.scene_seeds(group)
        return seeds[index % len(seeds)]


def _unseen_count(total: int, layout: Layout) -> int:
    """How many of ``total`` scenes a ``layout`` holds out as unseen: ``UNSEEN_SHARE`` of them, at least one."""
    if layout not in UNSEEN_SHARE:
        raise InvalidArgument(f"unknown dataset layout {layout!r}; choose {' or '.join(UNSEEN_SHARE)}")
    return max(1, round(total * UNSEEN_SHARE[layout]))


def _layout_fields(layout: Layout) -> dict[str, Any]:
    """The config fields a ``layout`` sets beyond its scene split: v2 draws its val episodes with no d0 quotas and
    its sketches as sketch pipeline 1 did (the start heading's arrow included: a task v1 dataset)."""
    return {"d0_strata": None, "sketch": pipeline_1_config()} if layout == "v2" else {}


def _whole(value: object, least: int) -> bool:
    """Whether ``value`` is a whole number (an int or a numpy integer, not a bool) of at least ``least``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= least


def expert_solves(
    scene: Scene, episode: Episode, task: TaskConfig, world: World | None = None, cache: GeodesicCache | None = None
) -> bool:
    """Whether the shortest-path expert's plan reaches the goal from the start within the step limit.

    The plan's moves are checked in the PyBullet world (``world``, or a new one), exactly as the env
    will check them; ``cache`` reuses the goal's geodesic field when the sampler already computed it.
    """
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    goal = episode.goal_position
    field_ = cache.field(grid, goal) if cache is not None else GeodesicField(grid, goal)
    own = world is None
    world = world or World(scene, task, visuals=False)
    try:
        can_move = lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1)  # noqa: E731
        plan = ShortestPathExpert(grid, task, can_move=can_move).plan(
            field_, *episode.start_position, episode.start_heading
        )
    finally:
        if own:
            world.close()
    return 0 < len(plan) < task.max_steps


def episode_draws(
    config: DatasetConfig,
    group: str,
    index: int,
    counts: Counter | None = None,
    scene_of: Callable[[int], Scene] = cached_apartment,
    world_of: Callable[[Scene], World] | None = None,
    cache: GeodesicCache | None = None,
    slot: ValSlot | None = None,
) -> Iterator[tuple[Scene, Episode]]:
    """Expert-solvable draws of episode ``index`` of ``group``, one per attempt, in a fixed order, each with the
    scene it lies in.

    The first draw is the episode unless the caller rejects it (the builder does when its sketch
    fails the quality checks) and asks for the next. Raises ``NoEpisodeFound`` (a RuntimeError)
    after ``config.max_redraws`` attempts, or when the sampler finds none. ``counts`` tallies the draws
    the expert could not solve; ``scene_of`` turns a scene seed into its scene (a dataset passes its
    own, checksum-checked scenes). ``world_of`` (a collision world of a scene) and ``cache`` (geodesic
    fields) let a caller that draws many episodes reuse them; the draws are the same either way.

    ``slot`` (a stratified val episode, ``strata.val_slots``): the draws keep to the slot's d0 bin, in its first
    scene. A scene that holds no episode of the bin passes the episode on to the slot's next scene (counted as
    ``moved_to_another_scene``), unless it holds no episode at all, which is ``NoEpisodeFound`` as without a slot;
    ``StratumUnfilled`` when no scene of the slot gave one.
    """
    counts = counts if counts is not None else Counter()
    if slot is None:
        if config.d0_strata is not None and group != "train":
            raise ValueError(f"{group} episode {index} of a config with d0 strata is drawn in its slot (val_slots)")
        scene = scene_of(config.scene_seed(group, index))
        yield from _draws_in(config, group, index, scene, config.constraints, counts, world_of, cache)
        return
    strata = config.d0_strata
    if strata is None:
        raise ValueError("a val slot belongs to a config with d0 strata (DatasetConfig.d0_strata)")
    within = strata.within(slot.stratum, config.constraints)
    for number in slot.scenes:
        scene = scene_of(number)
        try:
            yield from _draws_in(config, group, index, scene, within, counts, world_of, cache)
        except _DrawsFailed:
            raise
        except NoEpisodeFound:  # nothing in the bin here: is there anything at all?
            _any_episode(config, group, index, scene)
            counts["moved_to_another_scene"] += 1
    raise StratumUnfilled(
        f"{group} episode {index} (d0 bin {strata.label(slot.stratum)}): none of the {len(slot.scenes)} scene(s) of "
        f"the group that reach {strata.edges[slot.stratum]:g} m gave an episode in that bin. Give the group scenes "
        "with more floor, or lower that bin's weight in DatasetConfig.d0_strata (or merge it into the bin below)"
    )


class _DrawsFailed(NoEpisodeFound):
    """Every draw of an episode in a scene was rejected (the expert could not solve it, or its sketch failed)."""


def _draws_in(
    config: DatasetConfig,
    group: str,
    index: int,
    scene: Scene,
    constraints: EpisodeConstraints,
    counts: Counter,
    world_of: Callable[[Scene], World] | None,
    cache: GeodesicCache | None,
) -> Iterator[tuple[Scene, Episode]]:
    """``episode_draws`` in one scene under ``constraints``: ``_DrawsFailed`` when every attempt is rejected."""
    task = TaskConfig()
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    for attempt in range(config.max_redraws):
        rng = np.random.default_rng([config.seed, GROUP_CODES[group], index, attempt])
        episode = sample_episode(scene, grid, rng, f"{group}-{index:05d}", constraints, cache=cache)
        episode = dataclasses.replace(episode, split=group)
        if not expert_solves(scene, episode, task, world_of(scene) if world_of else None, cache):
            counts["dropped_not_expert_solvable"] += 1
            continue
        yield scene, episode
    raise _DrawsFailed(
        scene.name,
        f"all {config.max_redraws} draws of {group} episode {index} failed (the shortest-path expert could not "
        "solve them, or their sketches failed the quality checks)",
    )


def _any_episode(config: DatasetConfig, group: str, index: int, scene: Scene) -> None:
    """Raise the sampler's ``NoEpisodeFound`` when ``scene`` holds no episode under the config's own constraints
    (a scene the build cannot use, whatever the bin); return when it holds one."""
    task = TaskConfig()
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    rng = np.random.default_rng([config.seed, GROUP_CODES[group], index, config.max_redraws])  # past every attempt
    sample_episode(scene, grid, rng, f"{group}-{index:05d}", config.constraints)


def generate_episode(
    config: DatasetConfig,
    group: str,
    index: int,
    scene_of: Callable[[int], Scene] = cached_apartment,
    world_of: Callable[[Scene], World] | None = None,
    cache: GeodesicCache | None = None,
) -> Episode:
    """Episode ``index`` of an episode list that needs no sketch (train): the first expert-solvable draw."""
    return next(episode_draws(config, group, index, scene_of=scene_of, world_of=world_of, cache=cache))[1]


def scene_episode_problems(
    scene: Scene, episodes: Sequence[Episode], constraints: EpisodeConstraints, task: TaskConfig
) -> list[str | None]:
    """For each episode in ``scene``, why it breaks the dataset's episode rules, or None when it keeps them.

    The rules: the geometric ones of ``sampling.rule_problem`` on the task's navigability grid, and
    the shortest-path expert reaching the goal in the PyBullet world (one world for all the episodes).
    """
    grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
    world = World(scene, task, visuals=False)
    try:
        out = []
        for episode in episodes:
            problem = rule_problem(grid, episode, constraints)
            if problem is None and not expert_solves(scene, episode, task, world):
                problem = "the shortest-path expert does not reach the goal"
            out.append(problem)
        return out
    finally:
        world.close()
