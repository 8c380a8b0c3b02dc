"""The one description of an env's settings: ``EnvSpec``, a frozen dataclass validated once, when it is made.

``SkeNaEnv(**settings)`` and ``gymnasium.make("skena/SkeNa-v1", **settings)`` make one from their keywords (or take
``env_spec=``); every config that plays episodes derives from it (``EvalConfig``, ``DemoConfig``, a trainer's
``Args``), so it gets the settings, their checks, their command-line options (``options.add_dataclass_options``)
and their part of a run's identity (``identity``) without retyping any of them. ``config.env_spec()`` is the
plain ``EnvSpec`` of such a config, the one thing an env is made from.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from skena_bench.config import TASK_VERSION, TASK_VERSIONS, OdometryNoise, TaskConfig
from skena_bench.dataset.sampling import EpisodeConstraints
from skena_bench.dataset.splits import VAL_SPLITS, Split
from skena_bench.errors import InvalidArgument, did_you_mean
from skena_bench.sim.renderer import RENDERERS, renderer_class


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
SKETCH_STYLES = ("low", "high", "random")
"""Styles of the sketches an env draws on the fly: one of the two, or either at random."""


def setting(default: Any = dataclasses.MISSING, *, identity: bool = False, option: bool = True) -> Any:
    """A dataclass field: part of a run's ``identity`` (what a resumed run must share), and a command-line
    option unless ``option=False`` (a field whose type no option can spell)."""
    return dataclasses.field(default=default, metadata={"identity": identity, "option": option})


def identity(config: Any) -> dict[str, Any]:
    """The fields of the dataclass ``config`` marked ``setting(identity=True)``, by name (enums as their values)."""
    values = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.metadata.get("identity")}
    return {k: v.value if isinstance(v, enum.Enum) else v for k, v in values.items()}


class SettingError(InvalidArgument):
    """A setting no env can use. Its message names the settings as keywords (``resolution=16``);
    ``option_message`` says the same in command-line words (``--resolution 16``)."""

    def __init__(self, message: str, option_message: str):
        super().__init__(message)
        self.option_message = option_message


@dataclass(frozen=True, kw_only=True)
class EnvSpec:
    """Everything an env is made from (besides its ``render_mode``); checked when made."""

    split: Split | None = setting(None, identity=True)
    """A val split (its episodes in order, with their shipped sketches), train (drawn at random, sketched on the
    fly), or None (fresh episodes in procedural scenes)."""
    data: str | None = setting(None, identity=True)
    """Dataset directory (default: the embedded one)."""
    renderer: str = setting("tiny", identity=True)
    """Depth renderer: tiny (PyBullet CPU, the reference), fast (column ray caster, depth only), egl (PyBullet GPU)."""
    resolution: int | tuple[int, int] | None = setting(None, identity=True)
    """Camera resolution in pixels, square (an env also takes a (width, height) pair). Unset: the task's, 128 (an
    evaluation: the agent's resolution attribute, else 128)."""
    sketch_size: int | None = setting(None, identity=True)
    """Sketch image size in pixels. Unset: the task's, 256 (an evaluation: the agent's sketch_size attribute, else
    256)."""
    rgb: bool | None = setting(None, identity=True)
    """Also render the RGB camera; needs a renderer that draws RGB. Unset: off (an evaluation: the agent's rgb
    attribute, else off)."""
    sketch_style: Literal["low", "high", "random"] = setting("random")
    """Style of sketches drawn on the fly (train and fresh episodes): low, high or random (either, per episode)."""
    sketch_shuffle: bool = setting(False, identity=True)
    """The sketch-shuffle control (SPEC section 7): each episode of a val split is played in its own scene, start
    and goal, but shown the sketch of another episode of the same split (a fixed derangement, see
    ``sources.sketch_derangement``)."""
    user_sketches: str | None = setting(None, identity=True)
    """A directory of user sketches (``skena-bench draw`` or ``sketch import``): a val split's episodes that have
    one are shown it instead of the shipped sketch."""
    reward: str | RewardConfig | None = setting("default")
    """The training reward: a preset of ``REWARDS`` (default, paper) or a ``RewardConfig``."""
    expert_labels: bool = setting(False)
    """Put the shortest-path expert's action for the current state in every step's info (``expert_action``)."""
    odometry_noise: OdometryNoise | None = setting(None, option=False)
    """Noise on the reported odometry (None: the task's, none)."""
    task_version: Literal["1", "2"] | None = setting(None, identity=True)
    """Task version: 2, the paper's (the sketch shows the start and goal markers only), or 1 (it also shows the
    start heading, and the observation holds sketch_heading). Unset: the dataset's (a val or train split), else 2."""
    task: TaskConfig | None = setting(None, option=False)
    """The task (None: ``TaskConfig()``); the settings above override its sensors and version."""
    scene_seeds: tuple[int, ...] | None = setting(None, option=False)
    """Procedural scenes of fresh episodes (None: the 60 seen scenes)."""
    constraints: EpisodeConstraints | None = setting(None, option=False)
    """What makes a fresh episode valid (None: ``EpisodeConstraints()``)."""

    def check_in_option_words(self, error: type[Exception], no_split: str | None = None) -> None:
        """``EnvSpec``'s checks for a config derived from it, raised as ``error`` in command-line words
        (``--resolution 16``); ``no_split``: the message when the config needs a split and has none."""
        try:
            EnvSpec.__post_init__(self)
        except SettingError as exc:
            raise error(exc.option_message) from None
        if no_split is not None and self.split is None:
            raise error(no_split)

    def __post_init__(self) -> None:
        if self.split is not None:
            object.__setattr__(self, "split", Split(self.split))
        if isinstance(self.resolution, list):
            object.__setattr__(self, "resolution", tuple(self.resolution))
        if self.scene_seeds is not None:
            object.__setattr__(self, "scene_seeds", tuple(int(s) for s in self.scene_seeds))
        if self.task_version is not None:
            object.__setattr__(self, "task_version", str(self.task_version))
            if self.task_version not in TASK_VERSIONS:
                raise SettingError(
                    f"task_version={self.task_version!r}; choose " + " or ".join(repr(v) for v in TASK_VERSIONS),
                    f"--task-version {self.task_version}: choose " + " or ".join(TASK_VERSIONS),
                )
        self._check_episodes()
        self._check_sensors()

    def _check_episodes(self) -> None:
        split, vals = (self.split.value if self.split else None), ", ".join(VAL_SPLITS)
        is_val = self.split is not None and self.split.is_val
        if self.sketch_shuffle and not is_val:
            raise SettingError(
                f"sketch_shuffle=True with split={split!r}: the sketch-shuffle control plays each episode of a val "
                f"split with another episode's shipped sketch; give one of {vals}",
                f"--sketch-shuffle with --split {split}: the control swaps the shipped sketches of a val split; "
                f"choose one of {vals}",
            )
        if self.user_sketches is not None:
            if not is_val:
                raise SettingError(
                    f"user_sketches with split={split!r}: user sketches replace the shipped sketches of a val "
                    f"split; give one of {vals}",
                    f"--user-sketches with --split {split}: user sketches replace the shipped sketches of a val "
                    f"split; choose one of {vals}",
                )
            if self.sketch_shuffle:
                raise SettingError(
                    "user_sketches with sketch_shuffle=True: the control shuffles the shipped sketches; "
                    "make the two apart",
                    "--user-sketches with --sketch-shuffle: the control shuffles the shipped sketches; run the two "
                    "apart",
                )
            if not Path(self.user_sketches).is_dir():
                store = str(self.user_sketches)
                how = "`skena-bench draw --store DIR` or `skena-bench sketch import --store DIR`"
                raise SettingError(
                    f"user_sketches={store!r} is not a directory; store drawings in it first with {how}, or leave "
                    "user_sketches out",
                    f"--user-sketches {store}: no such directory; store drawings in it with {how}",
                )
        if self.sketch_style not in SKETCH_STYLES:
            raise SettingError(
                f"sketch_style={self.sketch_style!r}; choose 'low', 'high' or 'random'",
                f"--sketch-style {self.sketch_style!r}; choose {', '.join(SKETCH_STYLES)}",
            )
        if isinstance(self.reward, str) and self.reward not in REWARDS:
            raise InvalidArgument(
                f"reward={self.reward!r}{did_you_mean(self.reward, REWARDS)} Presets: {', '.join(REWARDS)}"
            )
        if self.scene_seeds is not None and not self.scene_seeds:
            raise InvalidArgument("scene_seeds is empty; give at least one procedural scene seed")

    def _check_sensors(self) -> None:
        if self.resolution is not None and not _pixels(self.resolution, pair=True):
            raise SettingError(
                f"resolution={self.resolution!r}; give an integer number of pixels (e.g. 128) or a (width, height) "
                "pair of integers",
                f"--resolution {self.resolution!r}: give a whole number of pixels, e.g. 128",
            )
        if self.sketch_size is not None and not _pixels(self.sketch_size):
            raise SettingError(
                f"sketch_size={self.sketch_size!r}; give an integer number of pixels (e.g. 256)",
                f"--sketch-size {self.sketch_size!r}: give a whole number of pixels, e.g. 256",
            )
        cls = renderer_class(self._renderer_to_check())
        if self.rgb and not cls.supports_rgb:
            with_rgb = [name for name in RENDERERS if renderer_class(name).supports_rgb]
            raise SettingError(
                f"renderer={self.renderer!r} renders depth only; with rgb=True use renderer="
                + " or ".join(repr(name) for name in with_rgb),
                f"--rgb with --renderer {self.renderer}: that renderer draws depth only; choose a renderer that "
                f"draws RGB ({' or '.join(with_rgb)}), or leave --rgb out",
            )
        try:
            self.task_config()
        except ValueError as exc:
            raise SettingError(
                str(exc), f"--resolution {self.resolution} / --sketch-size {self.sketch_size}: {exc}"
            ) from None

    def _renderer_to_check(self) -> str:
        """The renderer whose abilities the checks hold the settings to (a config that chooses it later says
        which stands in)."""
        return self.renderer

    def resolved_task_version(self) -> str:
        """``task_version``, or when unset the dataset's own (a split's), else ``task``'s, else ``TASK_VERSION``."""
        if self.task_version is not None:
            return self.task_version
        if self.split is not None:  # before ``task``: its version field cannot say "unset"
            return dataset_task_version(self.data)
        if self.task is not None:
            return self.task.version
        return TASK_VERSION

    def task_config(self) -> TaskConfig:
        """The task the env runs: ``task`` (default ``TaskConfig()``) with this spec's version, camera, sketch and
        odometry."""
        base = self.task or TaskConfig()
        base = dataclasses.replace(base, version=self.resolved_task_version())
        if self.resolution is not None:
            width, height = self.resolution if isinstance(self.resolution, tuple) else (self.resolution,) * 2
            base = base.with_resolution(int(width), int(height))
        return dataclasses.replace(
            base,
            rgb=bool(self.rgb) or base.rgb,
            sketch_size=int(self.sketch_size or base.sketch_size),
            odometry_noise=self.odometry_noise or base.odometry_noise,
        )

    @property
    def reward_config(self) -> RewardConfig:
        """The reward as a ``RewardConfig`` (a preset looked up by name)."""
        return REWARDS[self.reward] if isinstance(self.reward, str) else self.reward or RewardConfig()

    def env_spec(self, **changes: Any) -> EnvSpec:
        """The plain ``EnvSpec`` of this one (of a config derived from it), with ``changes``."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(EnvSpec)}
        return EnvSpec(**{**values, **changes})


@functools.lru_cache(maxsize=16)
def _manifest_task_version(path: str, mtime_ns: int) -> str:
    import json

    try:
        return str(json.loads(Path(path).read_bytes())["task_version"])
    except (OSError, ValueError, KeyError, TypeError):
        return TASK_VERSION  # an unreadable manifest is the dataset's own error to report, with its words


def dataset_task_version(data: str | Path | None) -> str:
    """The task version a dataset was made for (its manifest's ``task_version``: sor-procedural-v2's sketches show
    the heading, so it is task v1's); ``TASK_VERSION`` where no manifest can be read."""
    from skena_bench.dataset.store import MANIFEST, dataset_root

    path = dataset_root(data) / MANIFEST
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        return TASK_VERSION
    return _manifest_task_version(str(path), mtime)


def _pixels(value: Any, pair: bool = False) -> bool:
    """Whether ``value`` is a whole number of pixels (at least 1), or with ``pair`` also a pair of them."""
    if pair and isinstance(value, tuple):
        return len(value) == 2 and all(_pixels(v) for v in value)
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1
