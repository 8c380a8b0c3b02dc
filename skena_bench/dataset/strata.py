"""Val episodes stratified by geodesic distance: d0 bins, per-bin quotas, and which scene draws which episode.

SoR-procedural v2 drew its val episodes scene by scene in turn with no regard to their start-goal distance d0, so a
group of small scenes gave short episodes: its 11 unseen scenes averaged d0 8.6 m against 10.2 m for the 60 seen
ones, and every agent scored higher on unseen. From v3 each val group is drawn to the same quota per d0 bin
(``D0Strata.quotas``), so val_seen and val_unseen have the same d0 histogram bin by bin, whatever their scenes.

Every val episode's bin and scene are fixed up front (``val_slots``) by a rule of the config and the scenes alone,
so a build stays deterministic and independent of how many workers draw it: each episode is still a pure function
of (config, group, index), its slot given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from skena_bench.dataset.sampling import EpisodeConstraints
from skena_bench.errors import InvalidArgument

TRAIN_D0_EDGES: tuple[float, ...] = (5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 18, 20, 22, 25, 30)
"""Default d0 bin edges, metres: 1 m bins up to 16 m, where most episodes lie (within a bin the two groups' d0 may
still differ, so the bins are narrow where the mass is), then wider ones as episodes grow rare (so a bin of the tail
still has episodes in a 400-episode split and scenes that reach it in a group of 30)."""
TRAIN_D0_COUNTS: tuple[float, ...] = (329, 354, 340, 327, 367, 275, 225, 179, 154, 97, 91, 115, 66, 40, 26, 15)
"""Train episodes 0-2999 of SoR-procedural (the 60 seen scenes, seed 0) per bin of ``TRAIN_D0_EDGES``: the train
split's own d0 distribution, the target both val groups are drawn to (mean 10.2 m)."""


class StratumUnfilled(InvalidArgument):
    """A d0 bin's quota cannot be met in a val group: no scene of the group reaches the bin, or none of those that
    do gave an episode in it. The message names the group and the bin, and says what to change."""


@dataclass(frozen=True)
class D0Strata:
    """Fixed d0 bins and the share of each val split's episodes in each: the same quotas for val_seen and
    val_unseen, so the two have the same d0 distribution bin by bin."""

    edges: tuple[float, ...] = TRAIN_D0_EDGES
    """Bin edges, metres, increasing, within the episode constraints' range: bin k holds the episodes with
    ``edges[k] <= d0 < edges[k + 1]`` (the last bin also ``d0 == edges[-1]``)."""
    weights: tuple[float, ...] = TRAIN_D0_COUNTS
    """Relative share of each bin (normalised: counts will do), one per bin: by default the train split's d0
    histogram on its first 3000 episodes."""

    def __post_init__(self) -> None:
        if len(self.edges) < 2 or len(self.weights) != len(self.edges) - 1:
            raise InvalidArgument(f"d0_strata: {len(self.edges)} edges and {len(self.weights)} weights; give at least "
                                  "2 edges and one weight per bin (one fewer than the edges)")  # fmt: skip
        if any(not math.isfinite(a) or a >= b for a, b in zip(self.edges, self.edges[1:])):
            raise InvalidArgument(f"d0_strata: edges {list(self.edges)} are not increasing; give the bins' edges in "
                                  "metres from the shortest to the longest d0")  # fmt: skip
        if any(not math.isfinite(w) or w < 0 for w in self.weights) or sum(self.weights) <= 0:
            raise InvalidArgument(f"d0_strata: weights {list(self.weights)}; give each bin a share of 0 or more, "
                                  "and some bin more than 0")  # fmt: skip

    @property
    def bins(self) -> int:
        """The number of bins."""
        return len(self.weights)

    def label(self, k: int) -> str:
        """Bin ``k`` for a person: ``'25-30 m'``."""
        return f"{self.edges[k]:g}-{self.edges[k + 1]:g} m"

    def quotas(self, total: int) -> tuple[int, ...]:
        """Episodes per bin for a split of ``total``: proportional to the weights, rounded by largest remainder
        (ties to the shorter bin), so they sum to ``total``. The same for both val groups, as they are equally long."""
        exact = np.asarray(self.weights, dtype=float) * total / float(sum(self.weights))
        quotas = np.floor(exact).astype(int)
        by_remainder = sorted(range(self.bins), key=lambda k: (-(exact[k] - quotas[k]), k))
        for k in by_remainder[: total - int(quotas.sum())]:
            quotas[k] += 1
        return tuple(int(q) for q in quotas)

    def bin_of(self, d0: float) -> int | None:
        """The bin ``d0`` falls in, or None when it lies outside the edges."""
        if not self.edges[0] <= d0 <= self.edges[-1]:
            return None
        return min(int(np.searchsorted(self.edges, d0, side="right")) - 1, self.bins - 1)

    def within(self, k: int, constraints: EpisodeConstraints) -> EpisodeConstraints:
        """``constraints`` narrowed to bin ``k``'s d0 range: what the sampler draws an episode of that bin by.

        An inner bin's upper edge is kept out by a micrometre, so the d0 an episode stores (rounded to 6 decimals)
        still falls in the bin."""
        top = self.edges[k + 1] if k == self.bins - 1 else self.edges[k + 1] - 1e-6
        return EpisodeConstraints(
            min_geodesic=max(float(self.edges[k]), constraints.min_geodesic),
            max_geodesic=min(float(top), constraints.max_geodesic),
            min_rooms=constraints.min_rooms,
            min_ratio=constraints.min_ratio,
            min_clearance=constraints.min_clearance,
        )

    def histogram(self, d0: Sequence[float]) -> list[int]:
        """Episodes per bin of the distances ``d0`` (those outside the edges not counted)."""
        counts = [0] * self.bins
        for d in d0:
            k = self.bin_of(float(d))
            if k is not None:
                counts[k] += 1
        return counts


@dataclass(frozen=True)
class ValSlot:
    """Where one val episode of a stratified group is drawn: its d0 bin and the scenes to draw it in, in order."""

    stratum: int
    """The episode's d0 bin (an index of ``D0Strata``'s bins)."""
    scenes: tuple[int, ...]
    """Scene numbers to draw in: the episode's own scene first, then the group's other scenes that reach the bin,
    in the group's order from there (a scene holding no episode of the bin passes the episode on to the next)."""


def val_slots(
    strata: D0Strata,
    total: int,
    scenes: Sequence[int],
    reach: Mapping[int, float],
    group: str,
    names: Mapping[int, str] | None = None,
) -> tuple[ValSlot, ...]:
    """The slot of each of a val group's ``total`` episodes, in episode order: every bin's quota exactly, each
    bin's episodes spread over the group's ``scenes`` that reach it, every scene's total as even as that allows.

    ``reach`` is each scene's longest geodesic distance between two start/goal cells, as ``scene_feasibility``
    finds it; a scene reaches a bin when that is at least the bin's lower edge. The scenes are dealt out bin by bin,
    the bins reached by fewest scenes first, each episode to the scene of its bin with fewest episodes so far (the
    earlier in ``scenes`` on a tie). The episodes are then ordered so that the bins interleave evenly (bin k's j-th
    episode at ``(j + 0.5) / quota_k`` of the list), so any first part of the list has about the quotas' shares.
    ``StratumUnfilled`` when a bin with a quota is reached by no scene of the group; ``names`` names the scenes in
    that message (default: their numbers).
    """
    quotas = strata.quotas(total)
    reaching = [tuple(s for s in scenes if reach[s] >= strata.edges[k]) for k in range(strata.bins)]
    for k, (quota, found) in enumerate(zip(quotas, reaching)):
        if quota and not found:
            far = max(scenes, key=lambda s: reach[s])
            name = (names or {}).get(far, f"scene {far}")
            raise StratumUnfilled(
                f"{group}: d0 bin {strata.label(k)} needs {quota} episode(s) and none of the group's {len(scenes)} "
                f"scene(s) reaches {strata.edges[k]:g} m (the farthest, {name}, reaches {reach[far]:.2f} m). Give the "
                "group scenes with more floor, or lower that bin's weight in DatasetConfig.d0_strata (or merge it "
                "into the bin below)"
            )
    load = dict.fromkeys(scenes, 0)
    dealt: dict[int, list[int]] = {}
    for k in sorted(range(strata.bins), key=lambda k: (len(reaching[k]), k)):
        dealt[k] = []
        for _ in range(quotas[k]):
            scene = min(reaching[k], key=lambda s: load[s])  # min keeps the first of equals: the earlier scene
            load[scene] += 1
            dealt[k].append(scene)
    order = sorted(((j + 0.5) / quotas[k], k, j) for k in range(strata.bins) for j in range(quotas[k]))
    slots = []
    for _, k, j in order:
        at = reaching[k].index(dealt[k][j])
        slots.append(ValSlot(stratum=k, scenes=reaching[k][at:] + reaching[k][:at]))
    return tuple(slots)
