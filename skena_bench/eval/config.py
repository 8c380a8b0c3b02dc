"""What defines an evaluation run: the env's settings (``EnvSpec``), the agent, the episodes, where and how they
are played."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skena_bench.cluster import check_address
from skena_bench.dataset.scene_sources import SCENE_SOURCES
from skena_bench.dataset.splits import Split
from skena_bench.env_spec import EnvSpec, identity, setting
from skena_bench.errors import InvalidArgument, RunError
from skena_bench.sim.renderer import renderer_class

AUTO = "auto"
"""``--renderer auto``: the run picks the renderer (``auto_renderer``)."""


@dataclass(frozen=True, kw_only=True)
class EvalConfig(EnvSpec):
    """Everything that defines an evaluation run: the env's settings (inherited from ``EnvSpec``, checked when the
    config is made) and the run's own (``check``). ``identity`` is what a resumed run must share with the one it
    continues: the fields marked ``setting(identity=True)``."""

    renderer: str = setting("auto", identity=True)
    """Depth renderer: auto (the fastest validated for the split's scenes: fast where they are made of boxes,
    embree for meshes, tiny without embreex or where the agent reads RGB), or one by name: tiny (PyBullet CPU, the
    reference), fast (column ray caster, depth only), egl (PyBullet GPU), embree (Embree CPU, RGB-D). The file
    records the one used."""
    agent: str = setting(identity=True)
    """Registered name, ``package.module:Class`` or ``path/to/file.py:Class``."""
    split: Split = setting(identity=True)
    """A val split (or ``train``, if materialised)."""
    episodes: int | None = setting(None, identity=True)
    """Evaluate the split's first N episodes in its fixed order (None: all)."""
    workers: int | None = None
    """Worker processes (agents always run in a worker, also with 1). Unset: the machine's cores."""
    batch: int | None = None
    """Episodes each worker plays at once, in lockstep: the agent is asked for all their actions in one call (an
    agent without act_batch is played one instance per episode). Unset: the batch the agent declares, else 1. The
    records are the same for any batch."""
    seed: int = setting(0, identity=True)
    """Episode ``i`` gives the agent seed ``seed + i`` (non-negative)."""
    out: str | None = None
    """Results file (default ``results/<agent>_<split>.json``)."""
    resume: bool = False
    """Continue a killed run from its sidecar log."""
    overwrite: bool = False
    """Replace an existing results file."""
    checkpoint: str | None = setting(None, identity=True)
    """Passed to the agent's constructor as ``checkpoint=``."""
    fail_fast: bool = False
    """Stop at the first agent error instead of recording it and going on."""
    record: str | None = None
    """Directory for per-episode pictures (path over the layout beside the sketch)."""
    record_gif: bool = False
    """With ``record``: also an animated GIF of the depth frames per episode."""
    step_timeout: float | None = setting(30.0, identity=True)
    """Seconds one agent.reset or agent.act call may take before the episode is a Timeout error (0: no limit)."""
    episode_timeout: float | None = setting(600.0, identity=True)
    """Seconds one whole episode may take before it is a Timeout error (0: no limit)."""
    init_timeout: float | None = setting(120.0, identity=True)
    """Seconds the agent's import, construction and warm-up (one reset and act on a blank observation) may take,
    in each process that builds it, before the run stops with an error (0: no limit)."""
    allow_modified_data: bool = setting(False, identity=True)
    """Run on data that does not match its manifest; the results are then marked not comparable."""
    backend: str = "local"
    """Where the episodes are played: local (worker processes on this machine) or ray (one Ray task per worker's
    quota, on this machine or a cluster; needs pip install skena-bench[ray]). The results are the same."""
    address: str | None = None
    """With --backend ray: the cluster to run on, auto (the one ray start started on this machine, or RAY_ADDRESS)
    or HOST:PORT of its head (unset: a Ray local to this run, with --workers CPUs)."""

    def __post_init__(self) -> None:
        self.check_in_option_words(
            RunError, no_split="an evaluation needs --split; give a val split, e.g. val_unseen_high"
        )
        if isinstance(self.resolution, tuple):
            raise RunError(f"--resolution {self.resolution}: an evaluation records one square resolution; give a "
                           "whole number of pixels, e.g. 128")  # fmt: skip

    def _renderer_to_check(self) -> str:
        return "tiny" if self.renderer == AUTO else self.renderer  # tiny draws every scene, depth and RGB

    def results_path(self) -> Path:
        """Where the results file goes (a sketch-shuffle control's default name ends in ``_sketch-shuffle``)."""
        if self.out:
            return Path(self.out)
        safe = Path(self.agent.rpartition(":")[2] or self.agent).stem.replace("/", "_")
        control = "_sketch-shuffle" if self.sketch_shuffle else "_user-sketches" if self.user_sketches else ""
        return Path("results") / f"{safe}_{self.split}{control}.json"

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the one it continues (with the agent's code and the data)."""
        return identity(self)

    def check(self) -> None:
        """RunError for a run setting no run could use, before anything is read or written (the env's settings
        were checked when the config was made; the backend's name is checked when it is made)."""
        if self.workers is not None and (not _is_int(self.workers) or self.workers < 1):
            raise RunError(f"--workers {self.workers!r}: give a whole number of at least 1")
        if self.batch is not None and (not _is_int(self.batch) or self.batch < 1):
            raise RunError(f"--batch {self.batch!r}: give a whole number of at least 1 (episodes per worker at once)")
        if not _is_int(self.seed) or self.seed < 0:
            raise RunError(f"--seed {self.seed!r}: give a whole number of at least 0 (episode i uses seed + i)")
        if self.episodes is not None and (not _is_int(self.episodes) or self.episodes < 1):
            raise RunError(f"--episodes {self.episodes!r}: give a whole number of at least 1")
        check_address(self.address)
        if self.address is not None and self.backend != "ray":
            raise RunError(
                f"--address {self.address}: a Ray cluster's address is for --backend ray; add it or leave --address out"
            )
        for name in ("step_timeout", "episode_timeout", "init_timeout"):
            value = getattr(self, name)
            finite = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if value is not None and not (finite and value >= 0):
                raise RunError(f"--{name.replace('_', '-')} {value!r}: give a finite number of seconds (0: no limit)")
        if self.record is not None and Path(self.record).exists() and not Path(self.record).is_dir():
            raise RunError(f"--record {self.record} is a file; --record takes a directory for the pictures")

    def for_agent(self, wants: dict[str, Any]) -> EvalConfig:
        """This config with the sizes the agent was trained with filled in (``wants``: its ``resolution``,
        ``sketch_size`` and ``rgb`` attributes, as its process reported them), so the env renders what the agent
        expects, and the task version the agent plays (``task_versions``) when none was given and the dataset's is
        not among them; RunError when a size or a task version given explicitly contradicts the agent's."""
        task = self.task_config()
        sizes = {}
        for name, default in (("resolution", task.camera.width), ("sketch_size", task.sketch_size)):
            wanted, given = wants.get(name), getattr(self, name)
            if wanted is not None and (not _is_int(wanted) or wanted < 1):
                raise RunError(f"the agent's {name} attribute is {wanted!r}; it must be a whole number of pixels")
            if wanted is not None and given is not None and wanted != given:
                raise RunError(
                    f"the agent was made for {name} {wanted}, and --{name.replace('_', '-')} {given} was given; "
                    "leave the option out to use the agent's"
                )
            sizes[name] = int(given or wanted or default)
        plays = wants.get("task_versions")
        chosen = {}
        if plays is not None and task.version not in plays and self.task_version is None:
            chosen = {"task_version": str(plays[-1])}  # unset: the agent's own task (the runner says so)
        elif plays is not None and task.version not in plays:
            versions = " and ".join(f"v{v}" for v in plays)
            raise RunError(
                f"the agent plays task {versions} only, and this run is task v{task.version}"
                + (" (the sketch shows the markers only: no start heading)" if not task.heading_given else "")
                + f"; give --task-version {plays[0]} or an agent made for task v{task.version}"
            )
        wants_rgb = bool(wants.get("rgb", False))
        if self.rgb is False and wants_rgb:
            raise RunError("the agent reads the RGB camera; leave out the option that turned it off")
        batch = self.batch or wants.get("batch_size") or 1
        resolved = dataclasses.replace(self, **sizes, **chosen, rgb=bool(self.rgb) or wants_rgb, batch=batch)
        resolved.check()
        return resolved

    def for_data(self, dataset: Any) -> EvalConfig:
        """This config with the choices left to the run made: the renderer (``auto``: see ``auto_renderer``) and
        the workers (the machine's cores)."""
        renderer = auto_renderer(dataset, self.split, bool(self.rgb)) if self.renderer == AUTO else self.renderer
        return dataclasses.replace(self, renderer=renderer, workers=self.workers or available_cores())


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def auto_renderer(dataset: Any, split: Split, rgb: bool) -> str:
    """The renderer ``--renderer auto`` plays ``split`` of ``dataset`` with: tiny where the agent reads RGB (the
    renderer its RGB was made with), fast where every scene is made of boxes (it draws them as tiny does, see
    docs/speed.md), else embree (it draws any scene), or tiny when embreex is not installed."""
    if rgb:
        return "tiny"
    view = dataset.split(split)
    scene_ids = list(dict.fromkeys(e.scene_id for e in view.episodes))
    entries = dataset.manifest.scenes
    if all(SCENE_SOURCES[entries[s].source].boxes_only for s in scene_ids):
        return "fast"
    try:
        renderer_class("embree").check_scene(dataset.scene(scene_ids[0]))
    except InvalidArgument:  # embreex missing
        return "tiny"
    return "embree"


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
