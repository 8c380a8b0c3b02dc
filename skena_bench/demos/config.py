"""What defines a collection of expert demonstrations (light: the command line builds its options from it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from skena_bench.dataset.splits import Split
from skena_bench.env_spec import EnvSpec
from skena_bench.errors import InvalidArgument

NOT_COLLECTED = ("sketch_shuffle", "user_sketches", "reward", "expert_labels")
"""Env settings a collection does not take: the shards record the shipped or drawn sketch and the expert's own
actions, and no reward."""


@dataclass(frozen=True, kw_only=True)
class DemoConfig(EnvSpec):
    """Everything that defines a collection of expert demonstrations: the env's settings (inherited from
    ``EnvSpec``, with a collection's defaults: the train split, the fast renderer at 64 pixels) and the collection's."""

    out: str
    """Directory of the collection (index.json and one shard-NNNNN folder per shard)."""
    split: Split = Split.TRAIN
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
    rgb: bool = False
    """Also store the RGB camera; needs a renderer that draws RGB, i.e. tiny or egl, not fast."""
    sketch_size: int = 256
    """Side of the stored sketch image, pixels."""
    resume: bool = False
    """Continue a killed collection in ``out``: check its finished shards, collect the rest."""
    overwrite: bool = False
    """Replace a collection already in ``out``."""

    def __post_init__(self) -> None:
        self.check_in_option_words(InvalidArgument, no_split="a collection needs --split; give train or a val split")
        for name in NOT_COLLECTED:
            if getattr(self, name) != getattr(EnvSpec(), name):
                raise InvalidArgument(f"{name}={getattr(self, name)!r}: a collection of demonstrations does not "
                                      "take it; leave it out")  # fmt: skip

    def check(self) -> None:
        """InvalidArgument for a collection setting no collection could use, before anything is read or written
        (the env's settings were checked when the config was made)."""
        for name in ("shard_episodes", "workers"):
            if getattr(self, name) < 1:
                raise InvalidArgument(f"--{name.replace('_', '-')} {getattr(self, name)}; give a positive number")
        if self.seed < 0:
            raise InvalidArgument(f"--seed {self.seed}; give a non-negative seed")
        if self.resume and self.overwrite:
            raise InvalidArgument("--resume and --overwrite exclude each other; pick one")

    def settings(self, episodes: int, dataset_hash: str) -> dict[str, Any]:
        """What the shards depend on (``episodes`` resolved): a resumed collection must share it.

        ``rgb`` is there only when True, so a depth-only collection is byte-identical to one made before
        the option existed: a collection whose settings lack the key has no RGB.
        """
        settings = {
            "split": self.split.value,
            "episodes": episodes,
            "shard_episodes": self.shard_episodes,
            "seed": self.seed,
            "resolution": self.resolution,
            "renderer": self.renderer,
            "sketch_size": self.sketch_size,
            "sketch_style": self.sketch_style,
            "depth_encoding": "uint16 millimetres",
            "task_version": self.resolved_task_version(),
            "dataset_hash": dataset_hash,
        }
        if self.rgb:
            settings["rgb"] = True
        return settings
