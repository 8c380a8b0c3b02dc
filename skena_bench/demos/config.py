"""What defines a collection of expert demonstrations (light: the command line builds its options from it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from skena_bench.config import TASK_VERSION
from skena_bench.dataset.splits import check_split
from skena_bench.errors import InvalidArgument
from skena_bench.sim.renderer import RENDERERS, renderer_class

SKETCH_STYLES = ("low", "high", "random")


@dataclass(frozen=True)
class DemoConfig:
    """Everything that defines a collection of expert demonstrations."""

    out: str
    """Directory of the collection (index.json and one shard-NNNNN folder per shard)."""
    split: str = "train"
    """Split whose episodes are played (train: generated on demand)."""
    episodes: int | None = None
    """Collect the split's first N episodes (None: all)."""
    shard_episodes: int = 50
    """Episodes per shard (the unit of writing, checking and resuming)."""
    workers: int = 1
    """Worker processes (1: in this process); the shards do not depend on it."""
    seed: int = 0
    """Episode i is reset with seed ``seed + i`` (its sketch style and drawing)."""
    resolution: int = 64
    """Depth camera resolution (square)."""
    renderer: str = "fast"
    """Depth renderer: fast (column ray caster), tiny (PyBullet CPU, the reference), egl (PyBullet GPU)."""
    rgb: bool = False
    """Also store the RGB camera; needs a renderer that draws RGB, i.e. tiny or egl, not fast."""
    sketch_size: int = 256
    """Side of the stored sketch image, pixels."""
    sketch_style: str = "random"
    """Style of sketches drawn on the fly (train): low, high or random (either, from the episode's seed)."""
    data: str | None = None
    """Dataset directory (default: the embedded one)."""
    resume: bool = False
    """Continue a killed collection in ``out``: check its finished shards, collect the rest."""
    overwrite: bool = False
    """Replace a collection already in ``out``."""

    def check(self) -> None:
        """InvalidArgument for a setting no collection could use, before anything is read or written."""
        check_split(self.split)
        renderer_class(self.renderer)
        if self.rgb and not renderer_class(self.renderer).supports_rgb:
            with_rgb = " or ".join(name for name in RENDERERS if renderer_class(name).supports_rgb)
            raise InvalidArgument(
                f"--renderer {self.renderer} renders depth only; with --rgb use --renderer {with_rgb}"
            )
        for name in ("shard_episodes", "workers", "resolution", "sketch_size"):
            if getattr(self, name) < 1:
                raise InvalidArgument(f"--{name.replace('_', '-')} {getattr(self, name)}; give a positive number")
        if self.seed < 0:
            raise InvalidArgument(f"--seed {self.seed}; give a non-negative seed")
        if self.sketch_style not in SKETCH_STYLES:
            raise InvalidArgument(f"--sketch-style {self.sketch_style!r}; choose {', '.join(SKETCH_STYLES)}")
        if self.resume and self.overwrite:
            raise InvalidArgument("--resume and --overwrite exclude each other; pick one")

    def settings(self, episodes: int, dataset_hash: str) -> dict[str, Any]:
        """What the shards depend on (``episodes`` resolved): a resumed collection must share it.

        ``rgb`` is there only when True, so a depth-only collection is byte-identical to one made before
        the option existed: a collection whose settings lack the key has no RGB.
        """
        settings = {
            "split": self.split,
            "episodes": episodes,
            "shard_episodes": self.shard_episodes,
            "seed": self.seed,
            "resolution": self.resolution,
            "renderer": self.renderer,
            "sketch_size": self.sketch_size,
            "sketch_style": self.sketch_style,
            "depth_encoding": "uint16 millimetres",
            "task_version": TASK_VERSION,
            "dataset_hash": dataset_hash,
        }
        if self.rgb:
            settings["rgb"] = True
        return settings
