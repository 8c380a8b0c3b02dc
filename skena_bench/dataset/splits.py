"""The SoR-procedural splits: names, styles, scenes."""

from __future__ import annotations

from skena_bench.core import SketchStyle
from skena_bench.errors import InvalidArgument, did_you_mean

VAL_SPLITS = ("val_seen_low", "val_seen_high", "val_unseen_low", "val_unseen_high")
SPLITS = ("train", *VAL_SPLITS)


def check_split(name: str) -> str:
    """``name`` if it is a split, else an InvalidArgument (a ValueError) listing the splits."""
    if name not in SPLITS:
        raise InvalidArgument(f"unknown split {name!r}.{did_you_mean(name, SPLITS)} Splits: {', '.join(SPLITS)}")
    return name


def split_style(name: str) -> SketchStyle | None:
    """The sketch style of a val split (None for train, which mixes both)."""
    check_split(name)
    return None if name == "train" else SketchStyle(name.rsplit("_", 1)[1])


def episode_group(name: str) -> str:
    """The episode list a split reads: both styles of a val split share their episodes."""
    check_split(name)
    return name if name == "train" else name.rsplit("_", 1)[0]
