"""Intervals that respect scenes: a two-stage bootstrap of the mean over episodes, and of paired differences.

The episodes of a split are not independent: the 400 unseen ones come from 11 scenes, and an agent that fails in one
scene fails in many of its episodes. An interval that treats episodes as independent (``metrics.mean_ci``) is then
far too narrow. Here each bootstrap draw resamples the scenes with replacement, then the episodes within each drawn
scene with replacement, and takes the mean over every episode drawn; the interval is the percentiles of those means
(SPEC section 5). A paired difference of two runs is the same bootstrap of the per-episode differences over the
episodes both runs hold (paired by ``episode_id``), so what the two runs share (the same hard episodes, the same
hard scenes) cancels. The generator is seeded: the same input gives the same interval, on any machine.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from skena_bench.errors import InvalidArgument

DRAWS = 2000
"""Bootstrap draws of an interval: enough that its 2.5 and 97.5 percentiles move by a small fraction of its width
between seeds, and 400 episodes x 2000 draws take a few tens of milliseconds."""
SEED = 0
"""Seed of the bootstrap's generator, so that a leaderboard built twice is the same to the last digit."""
CONFIDENCE = 0.95
"""Coverage of every interval: the 2.5 and 97.5 percentiles of the bootstrap means."""


@dataclass(frozen=True)
class Interval:
    """A mean over episodes and its scene-bootstrap percentile interval."""

    mean: float
    """Mean over the episodes (for a paired difference: mean of a - b over the episodes both runs hold)."""
    low: float
    """Lower end of the interval (the ``(1 - CONFIDENCE) / 2`` percentile of the bootstrap means)."""
    high: float
    """Upper end of the interval (the ``(1 + CONFIDENCE) / 2`` percentile of the bootstrap means)."""
    episodes: int
    """Episodes the mean is over."""
    scenes: int
    """Distinct scenes those episodes come from."""

    @property
    def excludes_zero(self) -> bool:
        """Whether zero lies outside the interval: for a paired difference, a difference the scenes cannot explain."""
        return self.low > 0.0 or self.high < 0.0


def _check_options(draws: int, confidence: float) -> None:
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or draws < 1:
        raise InvalidArgument(f"draws must be a positive number of bootstrap draws, got {draws!r}")
    if not 0.0 < confidence < 1.0:
        raise InvalidArgument(f"confidence must lie strictly between 0 and 1, got {confidence!r}")


def scene_bootstraps(
    columns: Mapping[str, Sequence[float] | np.ndarray],
    scene_ids: Sequence[str],
    draws: int = DRAWS,
    seed: int = SEED,
    confidence: float = CONFIDENCE,
) -> dict[str, Interval]:
    """The scene-bootstrap interval of the mean of each column (one value per episode, ``scene_ids[i]`` the scene of
    episode i), every column resampled with the same draws, so that intervals of one run's metrics agree (no
    column: no interval).

    InvalidArgument when there is no episode, a column's length is not the number of scene ids, or a value is not
    finite.
    """
    _check_options(draws, confidence)
    n = len(scene_ids)
    if n == 0:
        raise InvalidArgument("cannot bootstrap zero episodes: give at least one value and its scene")
    names = list(columns)
    if not names:
        return {}
    values = np.empty((len(names), n), dtype=np.float64)  # a column per row: its mean is the 1-D mean, to the bit
    for j, name in enumerate(names):
        column = np.asarray(columns[name], dtype=np.float64)
        if column.shape != (n,):
            raise InvalidArgument(f"{name}: {column.size} values for {n} scene ids; give one value per episode")
        if not np.isfinite(column).all():
            raise InvalidArgument(f"{name}: values must be finite numbers (found NaN or infinity)")
        values[j] = column
    scenes, scene_of = np.unique(np.asarray(scene_ids, dtype=str), return_inverse=True)
    order = np.argsort(scene_of, kind="stable")  # the episodes of each scene side by side
    sizes = np.bincount(scene_of, minlength=len(scenes))
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    means = _bootstrap_means(values[:, order], starts, sizes, draws, np.random.default_rng(seed))
    tail = 50.0 * (1.0 - confidence)
    low, high = np.percentile(means, [tail, 100.0 - tail], axis=1)
    return {name: Interval(mean=float(values[j].mean()), low=float(low[j]), high=float(high[j]), episodes=n,
                           scenes=len(scenes)) for j, name in enumerate(names)}  # fmt: skip


def _bootstrap_means(
    values: np.ndarray, starts: np.ndarray, sizes: np.ndarray, draws: int, rng: np.random.Generator
) -> np.ndarray:
    """(columns, draws) means of the two-stage resample of ``values`` (a row per column, its episodes grouped by
    scene: scene k holds ``starts[k]`` to ``starts[k] + sizes[k]``), all draws at once.

    A draw picks as many scenes as there are, with replacement; each picked scene contributes as many of its episodes
    as it holds, drawn with replacement; the draw's mean is over every episode it drew (scenes weigh by their size,
    as in the mean over episodes). The draws are flattened into one array of about draws x episodes indices.
    """
    picked = rng.integers(len(sizes), size=(draws, len(sizes))).ravel()
    counts = sizes[picked]
    within = rng.integers(0, np.repeat(counts, counts))  # an episode of its scene, per slot of every drawn scene
    episodes = np.repeat(starts[picked], counts) + within
    draw_of = np.repeat(np.arange(draws).repeat(len(sizes)), counts)
    drawn = counts.reshape(draws, len(sizes)).sum(axis=1)
    sums = np.stack([np.bincount(draw_of, weights=column[episodes], minlength=draws) for column in values])
    return sums / drawn


def scene_bootstrap(
    values: Sequence[float] | np.ndarray,
    scene_ids: Sequence[str],
    draws: int = DRAWS,
    seed: int = SEED,
    confidence: float = CONFIDENCE,
) -> Interval:
    """The mean of ``values`` (one per episode, ``scene_ids[i]`` the scene of episode i) and its scene-bootstrap
    interval: scenes resampled with replacement, then episodes within each drawn scene.

    InvalidArgument when there is no episode, the lengths differ, or a value is not finite.
    """
    return scene_bootstraps({"values": values}, scene_ids, draws, seed, confidence)["values"]


def paired_difference(
    a: Sequence[Mapping[str, Any]],
    b: Sequence[Mapping[str, Any]],
    key: str,
    scale: float = 1.0,
    draws: int = DRAWS,
    seed: int = SEED,
    confidence: float = CONFIDENCE,
) -> Interval:
    """Mean of ``scale * (a - b)`` of the field ``key`` over the episodes both record lists hold (paired by
    ``episode_id``, each with its ``scene_id``), with the scene-bootstrap interval of that mean.

    Its ``excludes_zero`` says whether the difference is significant at ``confidence``. InvalidArgument when the
    runs share no episode, hold an episode twice, or place a shared episode in different scenes.
    """
    theirs = _by_episode(b, "b")
    pairs = [(ra, theirs[eid]) for eid, ra in _by_episode(a, "a").items() if eid in theirs]
    if not pairs:
        raise InvalidArgument("the two runs share no episode_id: a paired difference needs the same episodes")
    for ra, rb in pairs:
        if ra["scene_id"] != rb["scene_id"]:
            raise InvalidArgument(f"episode {ra['episode_id']!r} is in scene {ra['scene_id']!r} in one run and "
                                  f"{rb['scene_id']!r} in the other: these are not the same episodes")  # fmt: skip
    diff = [scale * (float(ra[key]) - float(rb[key])) for ra, rb in pairs]
    return scene_bootstrap(diff, [ra["scene_id"] for ra, _ in pairs], draws, seed, confidence)


def _by_episode(records: Sequence[Mapping[str, Any]], which: str) -> dict[str, Mapping[str, Any]]:
    found: dict[str, Mapping[str, Any]] = {}
    for record in records:
        if record["episode_id"] in found:
            raise InvalidArgument(f"run {which} holds episode {record['episode_id']!r} twice")
        found[record["episode_id"]] = record
    return found
