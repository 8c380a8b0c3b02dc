"""What the learned baselines' trainers share: exact-resume state, atomic checkpoints, the CSV log, the entry point.

Every trainer here checkpoints the generators it draws from (``rng_state``), writes checkpoints so that a kill
mid-write leaves the previous one whole (``save_atomic``), logs one CSV row per update (``Log``, rewritten from the
checkpoint's rows on resume, so the log always matches the weights) and is run as ``python -m ...train`` with one
``--option`` per field of its ``Args`` dataclass (``cli_main``).
"""

from __future__ import annotations

import argparse
import csv
import os
import random
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skena_bench.errors import UserError
from skena_bench.options import add_dataclass_options


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """torch's, numpy's (``rng``) and Python's generator states, for a checkpoint."""
    return {"torch": torch.get_rng_state(), "numpy": rng.bit_generator.state, "python": random.getstate()}


def set_rng_state(state: dict[str, Any], rng: np.random.Generator) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    rng.bit_generator.state = state["numpy"]
    random.setstate(state["python"])


def save_atomic(obj: Any, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename over ``path``: a kill leaves the old file or the new one."""
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def ship_half(saved: dict[str, Any], meta: dict[str, Any], out: Path, run: Path, curve: Path,
              plot_curve: Callable[[list[dict[str, str]], Path], Any]) -> Path:  # fmt: skip
    """Write a trained model as shipped: its float16 weights (half the size; agents compute in float32) with
    ``meta``, and its training curve redrawn from ``run/log.csv`` by the trainer's own ``plot_curve``, so every
    shipped curve is drawn by the same code. Returns ``out``."""
    import csv

    out.parent.mkdir(parents=True, exist_ok=True)
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in saved["model"].items()}
    torch.save({"config": saved["config"], "model": half, "meta": meta}, out)
    if (run / "log.csv").is_file():
        with (run / "log.csv").open() as f:
            plot_curve(list(csv.DictReader(f)), curve)
    return out


class Log:
    """``log.csv``: one row per update with the columns ``FIELDS`` (a trainer's subclass names its own)."""

    FIELDS: list[str] = []

    def __init__(self, path: Path, rows: list[dict[str, Any]]):
        """A fresh file at ``path`` holding ``rows`` (a resumed run's rows from its checkpoint)."""
        self.path = path
        self.rows = rows
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.FIELDS)
            writer.writeheader()
            writer.writerows(rows)

    def add(self, **row: Any) -> None:
        row = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.FIELDS).writerow(row)


def cli_main(
    description: str, args_class: type, train: Callable[[Any], Any], argv: list[str] | None = None, **overrides: Any
) -> int:
    """Parse ``argv`` into ``args_class`` (``overrides`` as for ``add_dataclass_options``), train; 2 on a UserError."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_dataclass_options(parser, args_class, **overrides)
    try:
        train(args_class(**vars(parser.parse_args(argv))))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def play_train_episodes(agent: Any, episodes: int, first: int = 50000, renderer: str = "fast") -> dict[str, float]:
    """Mean SR, SPL, steps, DTG and STOP rate of ``agent`` on train episodes ``first .. first + episodes - 1``.

    For choosing a decision rule (a STOP threshold) on train episodes, never on val ones. Index 50000 on lies past
    every demonstration collection's episodes; each episode is reset with its index as the seed.
    """
    from skena_bench.agents import EpisodeStart
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(split="train", renderer=renderer, resolution=agent.resolution, sketch_size=agent.sketch_size,
                   rgb=bool(getattr(agent, "rgb", False)))  # fmt: skip
    results = []
    for index in range(first, first + episodes):
        obs, _ = env.reset(seed=index, options={"episode_index": index})
        assert env.episode is not None
        agent.reset(EpisodeStart(episode_id=env.episode.episode_id, seed=index, task=env.task))
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(agent.act(obs))
            done = terminated or truncated
        results.append(env.measure.result())
    env.close()
    return {key: float(np.mean([r[name] for r in results]))
            for key, name in (("SR", "success"), ("SPL", "spl"), ("steps", "steps"), ("DTG", "dtg"),
                              ("stopped", "called_stop"))}  # fmt: skip
