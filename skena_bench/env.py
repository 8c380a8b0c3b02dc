"""The SkeNa gymnasium environment (SPEC sections 1-2), registered as ``skena/SkeNa-v2`` (task v2, the paper's:
markers only) and ``skena/SkeNa-v1`` (task v1: the start heading given).

An env is made from an ``EnvSpec`` (``skena_bench.env_spec``: every setting, checked once) and plays the episodes its
source hands it (``skena_bench.sources``: a val split, the train split, fresh episodes, given episodes, user
sketches, the sketch shuffle); here are only the dynamics, the sensors, the rewards and the labels.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from skena_bench.config import OdometryNoise, TaskConfig
from skena_bench.core import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT, Episode, as_action
from skena_bench.dataset.store import Dataset
from skena_bench.env_spec import REWARDS, EnvSpec, RewardConfig
from skena_bench.errors import InvalidArgument
from skena_bench.metrics import EpisodeMeasure
from skena_bench.nav.expert import greedy_action
from skena_bench.nav.geodesic import GeodesicCache, GeodesicField
from skena_bench.scenes.types import Scene
from skena_bench.sim.renderer import Renderer
from skena_bench.sim.world import World
from skena_bench.sketch.topdown import View, draw_episode_markers, draw_layout
from skena_bench.sources import (
    EpisodeSource,
    SketchShuffle,
    SourceContext,
    episode_source,
    reset_source,
    sketch_derangement,
    wrap_angle,
)
from skena_bench.worlds import WorldCache

__all__ = ["POSE_LIMIT", "REWARDS", "EnvSpec", "RewardConfig", "SkeNaEnv", "sketch_derangement", "wrap_angle"]

POSE_LIMIT = 1000.0


def observation_space(task: TaskConfig) -> spaces.Dict:
    """The observation space of an env running ``task`` (SPEC section 2)."""
    cam = task.camera
    obs = {
        "depth": spaces.Box(cam.min_depth, cam.max_depth, (cam.image_height, cam.width, 1), np.float32),
        "sketch": spaces.Box(0, 255, (task.sketch_size, task.sketch_size, 3), np.uint8),
        "sketch_start": spaces.Box(0.0, 1.0, (2,), np.float32),
        "sketch_goal": spaces.Box(0.0, 1.0, (2,), np.float32),
        "pose": spaces.Box(
            np.array([-POSE_LIMIT, -POSE_LIMIT, -math.pi], np.float32),
            np.array([POSE_LIMIT, POSE_LIMIT, math.pi], np.float32),
            dtype=np.float32,
        ),
    }
    if task.heading_given:  # task v1 only
        obs["sketch_heading"] = spaces.Box(-math.pi, math.pi, (1,), np.float32)
    if task.rgb:
        obs["rgb"] = spaces.Box(0, 255, (cam.image_height, cam.width, 3), np.uint8)
    return spaces.Dict(obs)


class SkeNaEnv(gym.Env):
    """Sketch-map navigation in a static PyBullet world.

    Observations are a ``Dict`` of ``depth``, optional ``rgb``, the ``sketch`` image
    with its marker coordinates and start heading, and odometry ``pose``. Actions
    are ``0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT``. STOP ends the episode
    (``terminated``); reaching ``max_steps`` truncates it. The final ``info`` holds
    the episode's metrics (``success``, ``spl``, ``soft_spl``, ``dtg``, ...).

    Made from ``EnvSpec(**settings)`` (or ``env_spec=``; see ``EnvSpec`` for every setting). With a val ``split``
    (``val_seen_low`` ...) each ``reset`` plays the split's next episode in its fixed order with its shipped
    sketch (``options={"episode_index": i}`` jumps); ``split="train"`` draws a train episode at random (from
    ``np_random``) and sketches it on the fly. With no ``split`` every ``reset`` samples a fresh episode in one of
    the procedural ``scene_seeds`` (the 60 seen scenes by default). ``options={"episode": Episode, "scene":
    Scene}`` plays any given episode, and ``source=`` any ``EpisodeSource`` (e.g. ``GivenEpisodes``).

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
        *,
        env_spec: EnvSpec | None = None,
        source: EpisodeSource | None = None,
        render_mode: str | None = None,
        **settings: Any,
    ):
        if env_spec is not None and set(settings) == {"task_version"} and split is None:
            # gymnasium.make("skena/SkeNa-vN", env_spec=...): the id's version, unless the spec names its own
            version = settings.pop("task_version")
            if env_spec.task_version is None:
                env_spec = dataclasses.replace(env_spec, task_version=version)
        if env_spec is not None and (split is not None or settings):
            raise TypeError("give env_spec or the settings of an EnvSpec, not both")
        spec = env_spec or EnvSpec(split=split, **settings)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidArgument(f"render_mode={render_mode!r}; supported: {self.metadata['render_modes']}")
        self.env_spec, self.render_mode = spec, render_mode
        self.split, self.renderer_name, self.user_sketches = spec.split, spec.renderer, spec.user_sketches
        self.sketch_shuffle, self.expert_labels = spec.sketch_shuffle, spec.expert_labels
        self.task = spec.task_config()
        self.reward_config: RewardConfig = spec.reward_config
        self.dataset = Dataset(spec.data) if spec.split is not None else None
        if self.dataset is not None and not self.task.heading_given and self.dataset.manifest.task_version == "1":
            raise InvalidArgument(
                f"{self.dataset.version}'s sketches show the start heading: it is a task v1 dataset, and task "
                f"v{self.task.version} shows the markers only; play it with task_version='1' (--task-version 1), or "
                "a dataset made for task v2"
            )
        self.source = source or episode_source(spec, self.dataset)
        self.sketch_permutation: np.ndarray | None = (
            self.source.permutation if isinstance(self.source, SketchShuffle) else None
        )
        """With ``sketch_shuffle``: episode ``i`` of the split shows the sketch of episode ``sketch_permutation[i]``."""
        self.train_sketch_replacements = 0
        """Train episodes replaced because their sketch failed the quality checks (counted, never raised)."""
        self.worlds = WorldCache(spec.renderer, self.task)
        self._geodesics = GeodesicCache()
        self._context = SourceContext(self.task, spec.sketch_style, self.worlds.world, self._geodesics)
        self._wants_expert = self.expert_labels or self.reward_config.needs_expert
        self.observation_space = observation_space(self.task)
        self.action_space = spaces.Discrete(4)
        # The episode and its state, all set by reset.
        self.episode: Episode | None = None
        """The current episode."""
        self.sketch_episode: Episode | None = None
        """The episode whose sketch the agent is shown: the current one, or its partner under ``sketch_shuffle``."""
        self.scene: Scene | None = None
        """The current scene."""
        self.world: World | None = None
        """The current PyBullet world."""
        self.renderer: Renderer | None = None
        """The renderer drawing the current scene (``renderer_name`` names it); built with the world by ``reset``."""
        self.position: tuple[float, float] = (0.0, 0.0)
        """True agent centre, world metres."""
        self._measure: EpisodeMeasure | None = None
        self._field: GeodesicField | None = None
        self._sketch_obs: dict[str, np.ndarray] = {}
        self._expert_action: int | None = None
        self._done = True

    # -- episode set-up --------------------------------------------------
    @property
    def geodesic(self) -> GeodesicField:
        """The distance field toward the current goal; set by ``reset``."""
        if self._field is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._field

    @property
    def sketch_observation(self) -> dict[str, np.ndarray]:
        """The current episode's sketch and its markers, as the agent sees them (fresh copies)."""
        if self.episode is None:
            raise RuntimeError("no episode yet: call reset() first")
        return {k: v.copy() for k, v in self._sketch_obs.items()}

    @property
    def measure(self) -> EpisodeMeasure:
        """The current episode's metrics so far (read it, do not change it); set by ``reset``."""
        if self._measure is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._measure

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        handout = reset_source(self.source, options).next_episode(self.np_random, options, self._context)
        self.train_sketch_replacements += handout.replaced
        self.world, self.renderer = self.worlds.pair(handout.scene)
        episode, self.scene = handout.episode, self.world.scene
        sketch = handout.sketch
        if not self.task.heading_given:  # task v2: the agent is not told the heading
            sketch = {k: v for k, v in sketch.items() if k != "sketch_heading"}
        self.episode, self.sketch_episode, self._sketch_obs = episode, handout.sketch_episode, sketch
        t = self.task
        grid = self.scene.navigability(t.agent_radius, t.grid_cell, t.agent_height)
        self._field = self._geodesics.field(grid, episode.goal_position)
        x, y = episode.start_position
        self.position = (x, y)
        self._turns = 0
        self._odom = np.zeros(3, dtype=np.float64)
        self._trajectory = [self.position]
        self._distance = self._field.distance(*self.position)
        self._measure = EpisodeMeasure(
            geodesic_distance=episode.geodesic_distance,
            success_distance=t.success_distance,
            thresholds=t.success_thresholds,
            distance_to_goal=self._distance,
        )
        self._goal_in_start_frame = np.asarray(self.to_start_frame(*episode.goal_position), dtype=np.float32)
        self._done = False
        self._expert_action = self._expert_now() if self._wants_expert else None
        return self._observation(), self._info(collided=False)

    def _expert_now(self) -> int:
        """The greedy geodesic follower's action at the current state (``nav.expert.greedy_action``)."""
        world = self.world
        assert world is not None
        return greedy_action(
            self.geodesic,
            *self.position,
            self.yaw,
            self.task,
            lambda x0, y0, x1, y1: not world.path_collides(x0, y0, x1, y1),
        )

    def to_start_frame(self, x: float, y: float) -> tuple[float, float]:
        """World (x, y) in the start frame of the current episode: x forward, y left of the start pose (the
        frame of ``pose`` and of ``info["goal"]``)."""
        assert self.episode is not None
        sx, sy = self.episode.start_position
        c, s = math.cos(self.episode.start_heading), math.sin(self.episode.start_heading)
        dx, dy = x - sx, y - sy
        return c * dx + s * dy, -s * dx + c * dy

    # -- dynamics --------------------------------------------------------
    @property
    def yaw(self) -> float:
        """True heading, radians, world frame."""
        assert self.episode is not None
        n = self.task.turns_per_revolution
        return self.episode.start_heading + 2 * math.pi * (self._turns % n) / n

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
            (x, y), yaw = self.position, self.yaw
            nx, ny = x + t.forward_step * math.cos(yaw), y + t.forward_step * math.sin(yaw)
            assert self.world is not None
            if self.world.path_collides(x, y, nx, ny):
                collided = True
            else:
                self.position = (nx, ny)
                moved = t.forward_step
                self._trajectory.append(self.position)
                self._integrate_odometry(moved, 0.0, noise)
        elif a in (TURN_LEFT, TURN_RIGHT):
            sign = 1 if a == TURN_LEFT else -1
            self._turns += sign
            self._integrate_odometry(0.0, sign * math.radians(t.turn_degrees), noise)
        previous = self._distance
        self._distance = self.geodesic.distance(*self.position)
        self.measure.update(moved, collided, self._distance, stopped=a == STOP)
        terminated = a == STOP
        truncated = not terminated and self.measure.steps >= t.max_steps
        imitated = self._expert_action is not None and a == self._expert_action
        if self._wants_expert and not (terminated or truncated):
            self._expert_action = self._expert_now()  # the label of the state the agent now observes
        info = self._info(collided)
        if terminated or truncated:
            self._done = True
            info.update(self.measure.result())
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
        assert self.episode is not None
        x, y = self.to_start_frame(*self.position)
        return x, y, wrap_angle(self.yaw - self.episode.start_heading)

    # -- observations ----------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        assert self.renderer is not None
        frame = self.renderer.render(*self.position, self.yaw, rgb=self.task.rgb)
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
        assert self.episode is not None and self.sketch_episode is not None
        info = {
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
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
            info["sketch_episode_id"] = self.sketch_episode.episode_id
        return info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the true layout top-down with the path walked so far."""
        if self.render_mode != "rgb_array" or self.world is None or self.episode is None:
            return None
        return self.topdown()

    def topdown(self, size: int = 512) -> np.ndarray:
        """The true layout (furniture included) top-down, with the path walked so far and the markers."""
        assert self.world is not None and self.episode is not None
        scene = self.world.scene
        view = View.fit(scene.bounds(), size)
        img = draw_layout(scene, view, furniture=True)
        cols, rows = view.px(*np.asarray(self._trajectory).T)
        pts = np.stack([cols, rows], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, (230, 120, 20), 2, lineType=cv2.LINE_AA)
        draw_episode_markers(img, view, self.episode)
        return img

    def close(self) -> None:
        """Free every kept world and renderer (a later reset builds them again)."""
        self.worlds.close()
        self.world = self.renderer = self.scene = None
