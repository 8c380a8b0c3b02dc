"""What defines an evaluation run: the agent, the split, the episodes, where and how they are played."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skena_bench.cluster import check_address
from skena_bench.config import TaskConfig
from skena_bench.dataset.splits import VAL_SPLITS, check_split
from skena_bench.errors import RunError
from skena_bench.eval.backends import check_backend
from skena_bench.sim.renderer import RENDERERS, renderer_class


@dataclass(frozen=True)
class EvalConfig:
    """Everything that defines an evaluation run."""

    agent: str
    """Registered name, ``package.module:Class`` or ``path/to/file.py:Class``."""
    split: str
    """A val split (or ``train``, if materialised)."""
    episodes: int | None = None
    """Evaluate the split's first N episodes in its fixed order (None: all)."""
    workers: int = 1
    """Worker processes (agents always run in a worker, also with 1)."""
    seed: int = 0
    """Episode ``i`` gives the agent seed ``seed + i`` (non-negative)."""
    out: str | None = None
    """Results file (default ``results/<agent>_<split>.json``)."""
    resume: bool = False
    """Continue a killed run from its sidecar log."""
    overwrite: bool = False
    """Replace an existing results file."""
    renderer: str = "tiny"
    """Depth renderer: tiny (PyBullet CPU, the reference), fast (column ray caster, depth only), egl (PyBullet GPU)."""
    resolution: int | None = None
    """Depth camera resolution in pixels (None: the agent's ``resolution`` attribute, else 128)."""
    sketch_size: int | None = None
    """Sketch image size in pixels (None: the agent's ``sketch_size`` attribute, else 256)."""
    rgb: bool | None = None
    """Also render the RGB camera (None: the agent's ``rgb`` attribute, else off); needs a renderer that draws RGB."""
    checkpoint: str | None = None
    """Passed to the agent's constructor as ``checkpoint=``."""
    fail_fast: bool = False
    """Stop at the first agent error instead of recording it and going on."""
    record: str | None = None
    """Directory for per-episode pictures (path over the layout beside the sketch)."""
    record_gif: bool = False
    """With ``record``: also an animated GIF of the depth frames per episode."""
    data: str | None = None
    """Dataset directory (default: the embedded one)."""
    step_timeout: float | None = 30.0
    """Seconds one agent.reset or agent.act call may take before the episode is a Timeout error (0: no limit)."""
    episode_timeout: float | None = 600.0
    """Seconds one whole episode may take before it is a Timeout error (0: no limit)."""
    init_timeout: float | None = 120.0
    """Seconds the agent's import, construction and warm-up (one reset and act on a blank observation) may take,
    in each process that builds it, before the run stops with an error (0: no limit)."""
    allow_modified_data: bool = False
    """Run on data that does not match its manifest; the results are then marked not comparable."""
    sketch_shuffle: bool = False
    """The sketch-shuffle control (SPEC section 7): each episode is played in its own scene, start and goal, but
    shown the sketch of another episode of the same split (a fixed derangement, see ``env.sketch_derangement``).
    The results file records it, and the leaderboard lists such runs apart as controls, never ranked."""
    user_sketches: str | None = None
    """Play only the episodes of a val split that have a user sketch stored in this directory (by ``skena-bench
    draw`` or ``sketch import``), each shown that sketch. The results file records the sketches' sha256, and the
    leaderboard lists such runs apart as "user sketches", never ranked."""
    backend: str = "local"
    """Where the episodes are played: local (worker processes on this machine) or ray (one Ray task per worker's
    quota, on this machine or a cluster; needs pip install skena-bench[ray]). The results are the same."""
    address: str | None = None
    """With --backend ray: the cluster to run on, auto (the one ray start started on this machine, or RAY_ADDRESS)
    or HOST:PORT of its head (unset: a Ray local to this run, with --workers CPUs)."""

    def results_path(self) -> Path:
        """Where the results file goes (a sketch-shuffle control's default name ends in ``_sketch-shuffle``)."""
        if self.out:
            return Path(self.out)
        safe = Path(self.agent.rpartition(":")[2] or self.agent).stem.replace("/", "_")
        control = "_sketch-shuffle" if self.sketch_shuffle else "_user-sketches" if self.user_sketches else ""
        return Path("results") / f"{safe}_{self.split}{control}.json"

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the one it continues (with the agent's code and the data)."""
        return {
            "agent": self.agent,
            "split": self.split,
            "episodes": self.episodes,
            "seed": self.seed,
            "renderer": self.renderer,
            "resolution": self.resolution,
            "sketch_size": self.sketch_size,
            "rgb": bool(self.rgb),
            "checkpoint": self.checkpoint,
            "data": self.data,
            "sketch_shuffle": self.sketch_shuffle,
            "user_sketches": self.user_sketches,
            "step_timeout": self.step_timeout,
            "episode_timeout": self.episode_timeout,
            "init_timeout": self.init_timeout,
            "allow_modified_data": self.allow_modified_data,
        }

    def check(self) -> None:
        """RunError for a setting no run could use, before anything is read or written."""
        check_split(self.split)
        if self.sketch_shuffle and self.split not in VAL_SPLITS:
            raise RunError(
                f"--sketch-shuffle with --split {self.split}: the control swaps the shipped sketches of a val split; "
                f"choose one of {', '.join(VAL_SPLITS)}"
            )
        if self.user_sketches is not None:
            if self.split not in VAL_SPLITS:
                raise RunError(f"--user-sketches with --split {self.split}: user sketches replace the shipped "
                               f"sketches of a val split; choose one of {', '.join(VAL_SPLITS)}")  # fmt: skip
            if self.sketch_shuffle:
                raise RunError("--user-sketches with --sketch-shuffle: the control shuffles the shipped sketches; "
                               "run the two apart")  # fmt: skip
            if not Path(self.user_sketches).is_dir():
                raise RunError(f"--user-sketches {self.user_sketches}: no such directory; store drawings in it with "
                               "`skena-bench draw --store DIR` or `skena-bench sketch import --store DIR`")  # fmt: skip
        if not _is_int(self.workers) or self.workers < 1:
            raise RunError(f"--workers {self.workers!r}: give a whole number of at least 1")
        if not _is_int(self.seed) or self.seed < 0:
            raise RunError(f"--seed {self.seed!r}: give a whole number of at least 0 (episode i uses seed + i)")
        if self.episodes is not None and (not _is_int(self.episodes) or self.episodes < 1):
            raise RunError(f"--episodes {self.episodes!r}: give a whole number of at least 1")
        for name in ("resolution", "sketch_size"):
            value = getattr(self, name)
            if value is not None and (not _is_int(value) or value < 1):
                raise RunError(f"--{name.replace('_', '-')} {value!r}: give a whole number of pixels, e.g. 128")
        if self.renderer not in RENDERERS:
            raise RunError(f"unknown renderer {self.renderer!r}; choose one of {', '.join(RENDERERS)}")
        check_backend(self.backend)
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
        if self.rgb and not renderer_class(self.renderer).supports_rgb:
            raise RunError(f"--rgb with --renderer {self.renderer}: that renderer draws depth only; "
                           "choose a renderer that draws RGB (tiny), or leave --rgb out")  # fmt: skip
        try:
            self.task()
        except ValueError as exc:
            raise RunError(f"--resolution {self.resolution} / --sketch-size {self.sketch_size}: {exc}") from None

    def task(self) -> TaskConfig:
        """The task config the env runs with: the default task at this run's sizes."""
        task = dataclasses.replace(TaskConfig(), sketch_size=self.sketch_size or 256, rgb=bool(self.rgb))
        return task.with_resolution(self.resolution or 128)

    def for_agent(self, wants: dict[str, Any]) -> EvalConfig:
        """This config with the sizes the agent was trained with filled in (``wants``: its ``resolution``,
        ``sketch_size`` and ``rgb`` attributes, as its process reported them), so the env renders what the agent
        expects; RunError when a size given explicitly contradicts the agent's."""
        sizes = {}
        for name, default in (("resolution", 128), ("sketch_size", 256)):
            wanted, given = wants.get(name), getattr(self, name)
            if wanted is not None and (not _is_int(wanted) or wanted < 1):
                raise RunError(f"the agent's {name} attribute is {wanted!r}; it must be a whole number of pixels")
            if wanted is not None and given is not None and wanted != given:
                raise RunError(
                    f"the agent was made for {name} {wanted}, and --{name.replace('_', '-')} {given} was given; "
                    "leave the option out to use the agent's"
                )
            sizes[name] = int(given or wanted or default)
        wants_rgb = bool(wants.get("rgb", False))
        if self.rgb is False and wants_rgb:
            raise RunError("the agent reads the RGB camera; leave out the option that turned it off")
        resolved = dataclasses.replace(self, **sizes, rgb=bool(self.rgb) or wants_rgb)
        resolved.check()
        return resolved


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
