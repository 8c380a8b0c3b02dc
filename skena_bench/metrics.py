"""SkeNa metrics (SPEC section 3): each formula in one place, then aggregates with 95 % CIs."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skena_bench.config import TaskConfig

_TASK = TaskConfig()
PERCENT_METRICS = ("success", "spl", "soft_spl", "soft_spl_paper")
"""Metrics reported in percent, as in the paper."""


def _check_distance(d0: float) -> None:
    if not d0 > 0:
        raise ValueError(f"geodesic start-goal distance must be positive, got {d0}")


def success(called_stop: bool, distance_to_goal: float, threshold: float) -> float:
    """1.0 when STOP was called within ``threshold`` metres (geodesic) of the goal, else 0.0."""
    return float(bool(called_stop) and distance_to_goal <= threshold)


def spl(success_value: float, geodesic_distance: float, path_length: float) -> float:
    """Success weighted by path length: ``S * d0 / max(d0, L)``."""
    _check_distance(geodesic_distance)
    return success_value * geodesic_distance / max(geodesic_distance, path_length)


def soft_spl(geodesic_distance: float, final_distance: float, path_length: float) -> float:
    """``max(0, 1 - dT / d0) * d0 / max(d0, L)``: progress toward the goal, weighted by efficiency (Habitat's)."""
    _check_distance(geodesic_distance)
    progress = max(0.0, 1.0 - final_distance / geodesic_distance)
    return progress * geodesic_distance / max(geodesic_distance, path_length)


def soft_spl_paper(success_value: float, geodesic_distance: float, final_distance: float, path_length: float) -> float:
    """SoftSPL as the SkeNa paper's tables score it: a successful episode's progress counts as 1.

    Equal to SPL on a success and to Habitat's ``soft_spl`` on a failure. The paper's human rows
    (SoftSPL = SPL at SR 100 with DTG > 0) cannot come from Habitat's formula; this one fits them.
    """
    if success_value:
        return spl(success_value, geodesic_distance, path_length)
    return soft_spl(geodesic_distance, final_distance, path_length)


@dataclass
class EpisodeMeasure:
    """Accumulates one episode's walk; ``result`` gives the per-episode record of SPEC section 3."""

    geodesic_distance: float
    success_distance: float = _TASK.success_distance
    thresholds: tuple[float, ...] = _TASK.success_thresholds
    steps: int = 0
    path_length: float = 0.0
    collisions: int = 0
    called_stop: bool = False
    distance_to_goal: float = field(default=math.nan)

    def __post_init__(self) -> None:
        _check_distance(self.geodesic_distance)
        if math.isnan(self.distance_to_goal):
            self.distance_to_goal = self.geodesic_distance

    def update(self, moved: float, collided: bool, distance_to_goal: float, stopped: bool = False) -> None:
        """Record one step: metres actually moved, whether it collided, the new geodesic distance."""
        self.steps += 1
        self.path_length += moved
        self.collisions += int(collided)
        self.distance_to_goal = distance_to_goal
        self.called_stop = self.called_stop or stopped

    def result(self, aborted: bool = False) -> dict[str, Any]:
        """success, spl, soft_spl, dtg and the rest of the episode's record.

        ``aborted``: the episode ended in an agent error, a timeout or a dead worker; it is a failure
        at every threshold, whatever the distance it reached.
        """
        stopped = self.called_stop and not aborted
        s = success(stopped, self.distance_to_goal, self.success_distance)
        return {
            "success": s,
            "spl": spl(s, self.geodesic_distance, self.path_length),
            "soft_spl": soft_spl(self.geodesic_distance, self.distance_to_goal, self.path_length),
            "soft_spl_paper": soft_spl_paper(s, self.geodesic_distance, self.distance_to_goal, self.path_length),
            "dtg": self.distance_to_goal,
            "geodesic_distance": self.geodesic_distance,
            "path_length": self.path_length,
            "steps": self.steps,
            "collisions": self.collisions,
            "called_stop": self.called_stop,
            "success_at": {f"{t:g}": success(stopped, self.distance_to_goal, t) for t in self.thresholds},
        }


def mean_ci(values: Sequence[float], confidence: float = 0.95) -> dict[str, float | None]:
    """Mean and the half-width of a Student-t confidence interval (None below two values)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("cannot aggregate zero episodes")
    mean = float(x.mean())
    if x.size < 2:
        return {"mean": mean, "ci95": None}
    from scipy import stats  # imported here: it is slow to import and only aggregation needs it

    sem = float(x.std(ddof=1) / math.sqrt(x.size))
    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * sem)
    return {"mean": mean, "ci95": half}


def aggregate(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Aggregates over per-episode records: mean and 95 % CI of each metric, and the count.

    success, spl, soft_spl and soft_spl_paper come out in percent, dtg and path_length in metres.
    """
    if not records:
        raise ValueError("cannot aggregate zero episodes")
    out: dict[str, Any] = {"episodes": len(records)}
    for key in (*PERCENT_METRICS, "dtg", "path_length", "steps", "collisions"):
        scale = 100.0 if key in PERCENT_METRICS else 1.0
        stat = mean_ci([float(r[key]) * scale for r in records])
        out[key] = stat
    thresholds = records[0]["success_at"].keys()
    out["success_at"] = {t: mean_ci([100.0 * float(r["success_at"][t]) for r in records]) for t in thresholds}
    return out


def format_table(agg: Mapping[str, Any]) -> str:
    """The paper's four numbers (SR, SPL, SoftSPL in %, DTG in m) with their CIs, as text."""

    def cell(stat: Mapping[str, Any], unit: str) -> str:
        ci = stat["ci95"]
        return f"{stat['mean']:.2f}{unit}" + (f" ± {ci:.2f}" if ci is not None else "")

    rows = [
        ("SR", cell(agg["success"], " %")),
        ("SPL", cell(agg["spl"], " %")),
        ("SoftSPL", cell(agg["soft_spl"], " %")),
        ("SoftSPL-paper", cell(agg["soft_spl_paper"], " %")),
        ("DTG", cell(agg["dtg"], " m")),
        ("episodes", str(agg["episodes"])),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
