"""The SkeNa gymnasium environment (SPEC sections 1-2), registered as ``skena/SkeNa-v1``."""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from skena_bench.config import OdometryNoise, TaskConfig
from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT, Episode, SketchStyle, as_action
from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, EpisodeConstraints, sample_episode
from skena_bench.dataset.splits import VAL_SPLITS, check_split
from skena_bench.dataset.store import Dataset
from skena_bench.errors import InvalidArgument, did_you_mean
from skena_bench.metrics import EpisodeMeasure
from skena_bench.nav.expert import greedy_action
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField
from skena_bench.scenes.grid import NavGrid
from skena_bench.scenes.procedural import cached_apartment
from skena_bench.scenes.types import Scene
from skena_bench.sim.renderer import RENDERERS, Renderer, make_renderer, renderer_class
from skena_bench.sim.world import World
from skena_bench.sketch.pipeline import SketchConfig, SketchQualityError, draw_sketch
from skena_bench.sketch.topdown import View, draw_episode_markers, draw_layout
from skena_bench.sketch.user import load_user_sketch

POSE_LIMIT = 1000.0


@dataclass(frozen=True)
class RewardConfig:
    """The training reward: a sum of the terms below (not part of the task: metrics never read it).

    ``RewardConfig()`` is dense progress shaping; ``RewardConfig.paper()`` (or ``reward="paper"``) is
    SkeNavigator's shaping. Terms that need the expert's action make the env compute it every step.
    """

    progress: float = 1.0
    """Reward per metre of geodesic distance gained toward the goal (negative when it grows)."""
    closer: float = 0.0
    """Reward for a step after which the geodesic distance to the goal is smaller (the paper's r_d)."""
    imitation: float = 0.0
    """Reward for an action equal to the expert's action at that state (the paper's r_i; see expert_action)."""
    success: float = 10.0
    """Bonus for a successful STOP (the paper's r_s)."""
    slack: float = -0.01
    """Reward added every step."""
    collision: float = 0.0
    """Reward added on a blocked move (use a negative value to penalise)."""

    @classmethod
    def paper(cls) -> RewardConfig:
        """SkeNavigator's reward (SPEC section 6): r_d = 2.0 when the distance shrinks, r_i = 0.05, r_s = 10."""
        return cls(progress=0.0, closer=2.0, imitation=0.05, success=10.0, slack=0.0, collision=0.0)

    @property
    def needs_expert(self) -> bool:
        """Whether a term reads the expert's action."""
        return self.imitation != 0.0

    def step_reward(self, gained: float, collided: bool, imitated: bool, succeeded: bool) -> float:
        """The reward of one step: ``gained`` metres of geodesic distance, and what else happened."""
        return (
            self.progress * gained
            + (self.closer if gained > 1e-9 else 0.0)
            + (self.imitation if imitated else 0.0)
            + (self.success if succeeded else 0.0)
            + self.slack
            + (self.collision if collided else 0.0)
        )


REWARDS = {"default": RewardConfig(), "paper": RewardConfig.paper()}
"""Named reward presets, for ``SkeNaEnv(reward="paper")``."""
TRAIN_REPLACEMENT_STRIDE = 7919
"""A train episode whose sketch fails the checks is replaced by episode ``(i + k * stride) % N``, k = 1, 2, ..."""


SKETCH_SHUFFLE_SEED = 0
"""Seed of the fixed sketch-shuffle permutation (``sketch_derangement``); part of the control's definition."""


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


WORLDS_KEPT = 8
"""Scenes whose PyBullet world and renderer an env keeps, least recently used out first (a world of a
procedural scene holds about 30 MB, most of it the PyBullet client, which the next world reuses)."""


def _close_pair(world: World, renderer: Renderer) -> None:
    renderer.close()
    world.close()


def _resolution(value: Any) -> tuple[int, int]:
    """(width, height) from ``resolution``: one int for a square image or a (width, height) pair of ints."""
    pair = (value, value) if not isinstance(value, (tuple, list)) else tuple(value)
    if len(pair) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in pair):
        raise InvalidArgument(
            f"resolution={value!r}; give an integer number of pixels (e.g. 128) or a (width, height) pair of integers"
        )
    return int(pair[0]), int(pair[1])


def _episode_index(value: Any) -> int:
    """``options["episode_index"]`` as an int; refuses bools, strings and floats."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
        raise InvalidArgument(f"episode_index={value!r}; give an integer index into the split")
    return int(value)


def wrap_angle(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class SkeNaEnv(gym.Env):
    """Sketch-map navigation in a static PyBullet world.

    Observations are a ``Dict`` of ``depth``, optional ``rgb``, the ``sketch`` image
    with its marker coordinates and start heading, and odometry ``pose``. Actions
    are ``0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT``. STOP ends the episode
    (``terminated``); reaching ``max_steps`` truncates it. The final ``info`` holds
    the episode's metrics (``success``, ``spl``, ``soft_spl``, ``dtg``, ...).

    With a val ``split`` (``val_seen_low`` ...) each ``reset`` plays the split's next
    episode in its fixed order with its shipped sketch (``options={"episode_index": i}``
    jumps); ``split="train"`` draws a train episode at random (from ``np_random``) and
    sketches it on the fly. With no ``split`` every ``reset`` samples a fresh episode
    in one of the procedural ``scene_seeds`` (the 60 seen scenes by default). Pass
    ``options={"episode": Episode, "scene": Scene}`` to play any given episode.
    ``sketch_style`` picks the style of sketches drawn on the fly: ``"low"``,
    ``"high"`` or ``"random"`` (either, from ``np_random``).

    ``sketch_shuffle=True`` (val splits only) is the sketch-shuffle control of SPEC section 7: episode ``i``
    is played in its own scene, from its own start to its own goal, and measured against them, but the
    observation's ``sketch``, ``sketch_start``, ``sketch_goal`` and ``sketch_heading`` are those of episode
    ``sketch_permutation[i]`` of the same split (a fixed derangement, cross-scene where possible: see
    ``sketch_derangement``). ``sketch_episode`` and ``info["sketch_episode_id"]`` name the episode whose
    sketch is shown.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(
        self,
        split: str | None = None,
        renderer: str = "tiny",
        resolution: int | tuple[int, int] = 128,
        rgb: bool = False,
        sketch_size: int = 256,
        odometry_noise: OdometryNoise | None = None,
        task: TaskConfig | None = None,
        scene_seeds: Sequence[int] | None = None,
        constraints: EpisodeConstraints | None = None,
        reward: RewardConfig | str | None = None,
        render_mode: str | None = None,
        data: str | None = None,
        sketch_style: str = "random",
        user_sketches: str | None = None,
        expert_labels: bool = False,
        sketch_shuffle: bool = False,
    ):
        self.split = check_split(split) if split is not None else None
        if sketch_shuffle and self.split not in VAL_SPLITS:
            raise InvalidArgument(
                f"sketch_shuffle=True with split={split!r}: the sketch-shuffle control plays each episode of a val "
                f"split with another episode's shipped sketch; give one of {', '.join(VAL_SPLITS)}"
            )
        self.dataset = Dataset(data) if split is not None else None
        self._split_view = self.dataset.split(split) if self.dataset is not None and split is not None else None
        self.sketch_shuffle = bool(sketch_shuffle)
        self.sketch_permutation: np.ndarray | None = (
            sketch_derangement([e.scene_id for e in self._split_view.episodes]) if self.sketch_shuffle else None
        )
        """With ``sketch_shuffle``: episode ``i`` of the split shows the sketch of episode ``sketch_permutation[i]``."""
        if sketch_style not in ("low", "high", "random"):
            raise InvalidArgument(f"sketch_style={sketch_style!r}; choose 'low', 'high' or 'random'")
        self.sketch_style = sketch_style
        if user_sketches is not None and not Path(user_sketches).is_dir():
            raise FileNotFoundError(
                f"user_sketches={str(user_sketches)!r} is not a directory; import drawings into it first with "
                "`skena-bench sketch import --store DIR ...`, or leave user_sketches out"
            )
        self.user_sketches = user_sketches
        self._cursor = 0
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidArgument(f"render_mode={render_mode!r}; supported: {self.metadata['render_modes']}")
        base = task or TaskConfig()
        width, height = _resolution(resolution)
        self.task = dataclasses.replace(
            base.with_resolution(width, height),
            rgb=rgb or base.rgb,
            sketch_size=sketch_size,
            odometry_noise=odometry_noise or base.odometry_noise,
        )
        self._renderer_class = renderer_class(renderer)
        if self.task.rgb and not self._renderer_class.supports_rgb:
            with_rgb = " or ".join(repr(name) for name in RENDERERS if renderer_class(name).supports_rgb)
            raise InvalidArgument(f"renderer={renderer!r} renders depth only; with rgb=True use renderer={with_rgb}")
        self.renderer_name = renderer
        self.render_mode = render_mode
        self.scene_seeds = tuple(int(s) for s in (scene_seeds if scene_seeds is not None else SEEN_SCENE_SEEDS))
        if not self.scene_seeds:
            raise InvalidArgument("scene_seeds is empty; give at least one procedural scene seed")
        self.constraints = constraints or EpisodeConstraints()
        if isinstance(reward, str):
            if reward not in REWARDS:
                raise InvalidArgument(f"reward={reward!r}{did_you_mean(reward, REWARDS)} Presets: {', '.join(REWARDS)}")
            reward = REWARDS[reward]
        self.reward_config = reward or RewardConfig()
        self.expert_labels = expert_labels
        self._expert_action: int | None = None
        self.train_sketch_replacements = 0
        """Train episodes replaced because their sketch failed the quality checks (counted, never raised)."""
        self._geodesics = GeodesicCache()
        self._world: World | None = None
        self._renderer: Renderer | None = None
        self._kept: OrderedDict[str, tuple[World, Renderer]] = OrderedDict()
        self._episode: Episode | None = None
        self._measure: EpisodeMeasure | None = None
        self._done = True
        # The episode state, all set by reset.
        self._grid: NavGrid | None = None
        self._field: GeodesicField | None = None
        self._goal_in_start_frame: np.ndarray | None = None
        self._x: float | None = None
        self._y: float | None = None
        self._turns: int | None = None
        self._odom: np.ndarray | None = None
        self._trajectory: list[tuple[float, float]] | None = None
        self._distance: float | None = None
        self._sketch_obs: dict[str, np.ndarray] | None = None
        self._sketch_episode: Episode | None = None

        cam = self.task.camera
        obs = {
            "depth": spaces.Box(cam.min_depth, cam.max_depth, (cam.image_height, cam.width, 1), np.float32),
            "sketch": spaces.Box(0, 255, (self.task.sketch_size, self.task.sketch_size, 3), np.uint8),
            "sketch_start": spaces.Box(0.0, 1.0, (2,), np.float32),
            "sketch_goal": spaces.Box(0.0, 1.0, (2,), np.float32),
            "sketch_heading": spaces.Box(-math.pi, math.pi, (1,), np.float32),
            "pose": spaces.Box(
                np.array([-POSE_LIMIT, -POSE_LIMIT, -math.pi], np.float32),
                np.array([POSE_LIMIT, POSE_LIMIT, math.pi], np.float32),
                dtype=np.float32,
            ),
        }
        if self.task.rgb:
            obs["rgb"] = spaces.Box(0, 255, (cam.image_height, cam.width, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(4)

    # -- episode set-up --------------------------------------------------
    @property
    def episode(self) -> Episode | None:
        """The current episode."""
        return self._episode

    @property
    def scene(self) -> Scene | None:
        """The current scene."""
        return self._world.scene if self._world is not None else None

    @property
    def world(self) -> World | None:
        """The current PyBullet world."""
        return self._world

    @property
    def renderer(self) -> Renderer | None:
        """The renderer drawing the current scene (``renderer_name`` names it); None before the first ``reset``,
        which builds it with the scene's world."""
        return self._renderer

    @property
    def geodesic(self) -> GeodesicField:
        """The distance field toward the current goal; set by ``reset``."""
        if self._field is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._field

    @property
    def sketch_observation(self) -> dict[str, np.ndarray]:
        """The current episode's sketch and its markers, as the agent sees them (fresh copies)."""
        if self._episode is None:
            raise RuntimeError("no episode yet: call reset() first")
        return {k: v.copy() for k, v in self._sketch_obs.items()}

    @property
    def sketch_episode(self) -> Episode | None:
        """The episode whose sketch the agent is shown: the current one, or its shuffled partner with
        ``sketch_shuffle`` (see ``sketch_permutation``); None before the first ``reset``."""
        return self._sketch_episode

    @property
    def measure(self) -> EpisodeMeasure:
        """The current episode's metrics so far (read it, do not change it); set by ``reset``."""
        if self._measure is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._measure

    def _kept_pair(self, scene: Scene) -> tuple[World, Renderer]:
        """``scene``'s world and renderer, built unless they are kept from before.

        The ``WORLDS_KEPT`` most recently used scenes keep theirs (a train split moves between 60
        scenes; building a PyBullet world costs 15-45 ms). A scene the renderer cannot draw is
        refused before anything is built.
        """
        key = scene.content_hash()
        if key not in self._kept:
            self._renderer_class.check_scene(scene)
            evicted = None
            if len(self._kept) >= WORLDS_KEPT:  # the least recently used pair gives up its PyBullet client
                evicted, old_renderer = self._kept.popitem(last=False)[1]
                old_renderer.close()
            world = World(
                scene,
                self.task,
                visuals=self._renderer_class.needs_world_visuals,
                prepare=self._renderer_class.prepare_client,
                reuse=evicted,
            )
            if evicted is not None:
                evicted.close()
            try:
                renderer = make_renderer(self.renderer_name, world, self.task.camera)
            except BaseException:
                world.close()
                raise
            self._kept[key] = (world, renderer)
        self._kept.move_to_end(key)
        return self._kept[key]

    def _world_of(self, scene: Scene) -> World:
        """The kept world of ``scene`` (train episodes drawn on demand are checked in it)."""
        return self._kept_pair(scene)[0]

    def _load_scene(self, scene: Scene) -> None:
        """Make ``scene``'s world and renderer the current ones."""
        self._world, self._renderer = self._kept_pair(scene)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        sketch = None
        if "episode" in options and self.sketch_shuffle:
            raise InvalidArgument(
                "options={'episode': ...} with sketch_shuffle=True: a given episode has no shuffled partner; "
                "play the split's episodes by index (options={'episode_index': i}) or make the env without "
                "sketch_shuffle"
            )
        sketch_episode = None
        if "episode" in options:
            episode: Episode = options["episode"]
            scene = options.get("scene") or (
                cached_apartment(episode.scene_seed) if episode.scene_seed is not None else None
            )
            if scene is None:
                raise InvalidArgument(
                    f"episode {episode.episode_id} has no scene_seed; pass options={{'scene': Scene}}"
                )
        elif self._split_view is not None and self.split != "train":
            episodes = self._split_view.episodes
            if "episode_index" in options:
                self._cursor = _episode_index(options["episode_index"])
                if not 0 <= self._cursor < len(episodes):
                    raise InvalidArgument(
                        f"episode_index {self._cursor} outside 0..{len(episodes) - 1} of {self.split}"
                    )
            index = self._cursor % len(episodes)
            episode = episodes[index]
            self._cursor += 1
            scene = self.dataset.scene(episode.scene_id)
            if self.sketch_permutation is not None:  # the control: another episode's sketch, this episode's task
                sketch_episode = episodes[int(self.sketch_permutation[index])]
            sketch = self._shipped_sketch(sketch_episode or episode)
        elif self._split_view is not None:
            index = options.get("episode_index")
            episode, scene, sketch = self._train_episode(None if index is None else _episode_index(index))
        else:
            episode, scene, sketch = self._fresh_episode()
        self._load_scene(scene)  # first, so a scene the renderer cannot draw fails before any other work
        if sketch is None:
            sketch = self._sketch_from_pipeline(scene, episode)
        self._episode = episode
        self._sketch_episode = sketch_episode or episode
        t = self.task
        self._grid = scene.navigability(t.agent_radius, t.grid_cell, t.agent_height)
        self._field = self._geodesics.field(self._grid, episode.goal_position)
        self._x, self._y = episode.start_position
        self._turns = 0
        self._odom = np.zeros(3, dtype=np.float64)
        self._trajectory = [(self._x, self._y)]
        self._distance = self._field.distance(self._x, self._y)
        self._measure = EpisodeMeasure(
            geodesic_distance=episode.geodesic_distance,
            success_distance=t.success_distance,
            thresholds=t.success_thresholds,
            distance_to_goal=self._distance,
        )
        self._sketch_obs = sketch
        self._goal_in_start_frame = np.asarray(self.to_start_frame(*episode.goal_position), dtype=np.float32)
        self._done = False
        self._expert_action = self._expert_now() if self._wants_expert else None
        return self._observation(), self._info(collided=False)

    @property
    def _wants_expert(self) -> bool:
        return self.expert_labels or self.reward_config.needs_expert

    def _expert_now(self) -> int:
        """The greedy geodesic follower's action at the current state (``nav.expert.greedy_action``)."""
        assert self._world is not None and self._field is not None
        world = self._world
        return greedy_action(
            self._field,
            self._x,
            self._y,
            self.yaw,
            self.task,
            lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1),
        )

    def to_start_frame(self, x: float, y: float) -> tuple[float, float]:
        """World (x, y) in the start frame of the current episode: x forward, y left of the start pose (the
        frame of ``pose`` and of ``info["goal"]``)."""
        assert self._episode is not None
        sx, sy = self._episode.start_position
        c, s = math.cos(self._episode.start_heading), math.sin(self._episode.start_heading)
        dx, dy = x - sx, y - sy
        return c * dx + s * dy, -s * dx + c * dy

    def _fresh_episode(self) -> tuple[Episode, Scene, dict[str, np.ndarray]]:
        """A new episode in a random procedural scene that the sketch pipeline can draw."""
        for _ in range(20):
            scene_seed = self.scene_seeds[int(self.np_random.integers(len(self.scene_seeds)))]
            scene = cached_apartment(scene_seed)
            grid = scene.navigability(self.task.agent_radius, self.task.grid_cell, self.task.agent_height)
            episode = sample_episode(
                scene,
                grid,
                self.np_random,
                episode_id=f"{scene.name}:fresh-{int(self.np_random.integers(2**32)):08x}",
                constraints=self.constraints,
                cache=self._geodesics,
            )
            try:
                return episode, scene, self._sketch_from_pipeline(scene, episode)
            except (SketchQualityError, ValueError):
                continue
        raise RuntimeError("20 fresh episodes in a row could not be sketched; check the scene seeds")

    def _train_episode(self, index: int | None) -> tuple[Episode, Scene, dict[str, np.ndarray]]:
        """Train episode ``index`` (drawn from ``np_random`` when None), its scene and its sketch.

        An episode whose sketch fails the quality checks is replaced by the next of
        ``(i + k * TRAIN_REPLACEMENT_STRIDE) % N``, counted in ``train_sketch_replacements``: the
        same index and style always give the same episode and sketch, and a reset never raises.
        """
        assert self.dataset is not None and self._split_view is not None
        total = len(self._split_view)
        first = int(self.np_random.integers(total)) if index is None else index
        style = self._pick_style()
        config = self.dataset.manifest.config
        sketch_config = dataclasses.replace(config.sketch, size=self.task.sketch_size)
        for k in range(total):
            index = (first + k * TRAIN_REPLACEMENT_STRIDE) % total
            episode = self.dataset.train_episode(index, self._world_of, self._geodesics)
            scene = self.dataset.scene(episode.scene_id)
            try:
                sketch = draw_sketch(scene, episode, style, config.seed, sketch_config)
            except (SketchQualityError, ValueError):
                self.train_sketch_replacements += 1
                continue
            return episode, scene, self._sketch_dict(sketch.image, sketch.start, sketch.goal, sketch.heading)
        raise RuntimeError("no train episode of this dataset can be sketched")  # pragma: no cover - a broken build

    def _pick_style(self) -> SketchStyle:
        """The style of a sketch drawn on the fly: the env's, or either at random (from ``np_random``)."""
        if self.sketch_style == "random":
            return SketchStyle.LOW if self.np_random.random() < 0.5 else SketchStyle.HIGH
        return SketchStyle(self.sketch_style)

    def _shipped_sketch(self, episode: Episode) -> dict[str, np.ndarray]:
        """The split's sketch of the episode, or the user's own drawing when one was imported."""
        assert self._split_view is not None and self.split is not None
        user = load_user_sketch(self.user_sketches, self.split, episode.episode_id) if self.user_sketches else None
        if user is not None:
            image, info = user
        else:
            image, info = self._split_view.sketch_image(episode), episode.info
        if image.shape[0] != self.task.sketch_size:
            image = cv2.resize(image, (self.task.sketch_size,) * 2, interpolation=cv2.INTER_AREA)
        return self._sketch_dict(image, info["sketch_start"], info["sketch_goal"], info["sketch_heading"])

    def _sketch_from_pipeline(self, scene: Scene, episode: Episode) -> dict[str, np.ndarray]:
        sketch = draw_sketch(scene, episode, self._pick_style(), config=SketchConfig(size=self.task.sketch_size))
        return self._sketch_dict(sketch.image, sketch.start, sketch.goal, sketch.heading)

    @staticmethod
    def _sketch_dict(image: np.ndarray, start, goal, heading: float) -> dict[str, np.ndarray]:
        return {
            "sketch": image,
            "sketch_start": np.clip(np.asarray(start, dtype=np.float32), 0.0, 1.0),
            "sketch_goal": np.clip(np.asarray(goal, dtype=np.float32), 0.0, 1.0),
            "sketch_heading": np.array([wrap_angle(float(heading))], dtype=np.float32),
        }

    # -- dynamics --------------------------------------------------------
    @property
    def yaw(self) -> float:
        """True heading, radians, world frame."""
        assert self._episode is not None
        n = self.task.turns_per_revolution
        return self._episode.start_heading + 2 * math.pi * (self._turns % n) / n

    @property
    def position(self) -> tuple[float, float]:
        """True agent centre, world metres."""
        return self._x, self._y

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = as_action(action)
        if a is None:
            raise InvalidArgument(
                f"invalid action {action!r}; SkeNa actions are 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT"
            )
        t = self.task
        moved, collided = 0.0, False
        noise = t.odometry_noise
        if a == MOVE_FORWARD:
            yaw = self.yaw
            nx = self._x + t.forward_step * math.cos(yaw)
            ny = self._y + t.forward_step * math.sin(yaw)
            assert self._world is not None
            if self._world.path_collides(self._x, self._y, nx, ny):
                collided = True
            else:
                self._x, self._y = nx, ny
                moved = t.forward_step
                self._trajectory.append((nx, ny))
                self._integrate_odometry(moved, 0.0, noise)
        elif a in (TURN_LEFT, TURN_RIGHT):
            sign = 1 if a == TURN_LEFT else -1
            self._turns += sign
            self._integrate_odometry(0.0, sign * math.radians(t.turn_degrees), noise)
        previous = self._distance
        self._distance = self._field.distance(self._x, self._y)
        self._measure.update(moved, collided, self._distance, stopped=a == STOP)
        terminated = a == STOP
        truncated = not terminated and self._measure.steps >= t.max_steps
        imitated = self._expert_action is not None and a == self._expert_action
        if self._wants_expert and not (terminated or truncated):
            self._expert_action = self._expert_now()  # the label of the state the agent now observes
        info = self._info(collided)
        if terminated or truncated:
            self._done = True
            result = self._measure.result()
            info.update(result)
        succeeded = bool(info.get("success", 0.0))
        reward = self.reward_config.step_reward(previous - self._distance, collided, imitated, succeeded)
        return self._observation(), float(reward), terminated, truncated, info

    def _integrate_odometry(self, forward: float, turn: float, noise: OdometryNoise) -> None:
        """Dead-reckoned pose in the start frame, with the noise model's errors (only used when it is set)."""
        if not noise.enabled:
            return  # the observation then reports the exact pose
        if forward:
            forward += float(self.np_random.normal(0.0, noise.forward_sigma))
            turn += float(self.np_random.normal(0.0, noise.turn_sigma))
        elif turn:
            turn += float(self.np_random.normal(0.0, noise.turn_sigma))
        x, y, yaw = self._odom
        self._odom = np.array([x + forward * math.cos(yaw), y + forward * math.sin(yaw), wrap_angle(yaw + turn)])

    def true_relative_pose(self) -> tuple[float, float, float]:
        """Noise-free pose relative to the start: (x forward, y left, yaw)."""
        assert self._episode is not None
        x, y = self.to_start_frame(self._x, self._y)
        return x, y, wrap_angle(self.yaw - self._episode.start_heading)

    # -- observations ----------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        assert self._renderer is not None
        frame = self._renderer.render(self._x, self._y, self.yaw, rgb=self.task.rgb)
        x, y, yaw = self._odom if self.task.odometry_noise.enabled else self.true_relative_pose()
        pose = np.array(
            [min(max(x, -POSE_LIMIT), POSE_LIMIT), min(max(y, -POSE_LIMIT), POSE_LIMIT), yaw], dtype=np.float32
        )
        # Fresh arrays every call: callers keep observations, so none may alias another.
        obs = {"depth": frame.depth, **self.sketch_observation, "pose": pose}
        if self.task.rgb:
            obs["rgb"] = frame.rgb
        return obs

    def _info(self, collided: bool) -> dict[str, Any]:
        """What a trainer may learn from (never given to an agent by the runner): ids, collision, labels."""
        assert self._episode is not None
        info = {
            "episode_id": self._episode.episode_id,
            "scene_id": self._episode.scene_id,
            "collided": collided,
            "distance_to_goal": self._distance,
            "position": self.position,
            "heading": wrap_angle(self.yaw),
            "goal": self._goal_in_start_frame.copy(),
            "agent_pose": np.asarray(self.true_relative_pose(), dtype=np.float32),
        }
        if self._expert_action is not None:
            info["expert_action"] = self._expert_action
        if self.sketch_shuffle:
            assert self._sketch_episode is not None
            info["sketch_episode_id"] = self._sketch_episode.episode_id
        return info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the true layout top-down with the path walked so far."""
        if self.render_mode != "rgb_array" or self._world is None or self._episode is None:
            return None
        return self.topdown()

    def topdown(self, size: int = 512) -> np.ndarray:
        """The true layout (furniture included) top-down, with the path walked so far and the markers."""
        assert self._world is not None and self._episode is not None
        scene = self._world.scene
        view = View.fit(scene.bounds(), size)
        img = draw_layout(scene, view, furniture=True)
        cols, rows = view.px(*np.asarray(self._trajectory).T)
        pts = np.stack([cols, rows], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, (230, 120, 20), 2, lineType=cv2.LINE_AA)
        draw_episode_markers(img, view, self._episode)
        return img

    def close(self) -> None:
        """Free every kept world and renderer (a later reset builds them again)."""
        while self._kept:
            _close_pair(*self._kept.popitem()[1])
        self._world = self._renderer = None
