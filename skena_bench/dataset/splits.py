"""The SoR-procedural splits: names, styles, scenes, as one value object (``Split``) parsed once from a name."""

from __future__ import annotations

import enum

from skena_bench.core import SketchStyle
from skena_bench.errors import InvalidArgument, did_you_mean


class Split(enum.StrEnum):
    """A split of the dataset: ``Split("val_seen_low")``. A ``str`` equal to its name (JSON, paths and comparisons
    see the name), and the one place a name's parts are read: its episode ``group`` and sketch ``style``."""

    TRAIN = "train", "train", None
    VAL_SEEN_LOW = "val_seen_low", "val_seen", SketchStyle.LOW
    VAL_SEEN_HIGH = "val_seen_high", "val_seen", SketchStyle.HIGH
    VAL_UNSEEN_LOW = "val_unseen_low", "val_unseen", SketchStyle.LOW
    VAL_UNSEEN_HIGH = "val_unseen_high", "val_unseen", SketchStyle.HIGH

    group: str
    """The episode list the split reads: both styles of a val split share their episodes (``val_seen``)."""
    style: SketchStyle | None
    """The sketch style of a val split; None for train, which mixes both."""

    def __new__(cls, name: str, group: str, style: SketchStyle | None) -> Split:
        member = str.__new__(cls, name)
        member._value_ = name
        member.group, member.style = group, style
        return member

    @classmethod
    def _missing_(cls, value: object) -> Split:
        raise InvalidArgument(f"unknown split {value!r}.{did_you_mean(value, SPLITS)} Splits: {', '.join(SPLITS)}")

    @property
    def is_val(self) -> bool:
        """Whether the split is a val split: a fixed episode list with shipped sketches."""
        return self.style is not None

    @property
    def unseen(self) -> bool:
        """Whether the split's scenes are held out from training (val_unseen)."""
        return self.group == "val_unseen"


SPLITS: tuple[str, ...] = tuple(s.value for s in Split)
VAL_SPLITS: tuple[str, ...] = tuple(s.value for s in Split if s.is_val)
