"""What the learned baselines' trainers share: the run's common arguments, its directory and log, its exact resume.

A trainer is one file read top to bottom (CleanRL's ``ppo_atari_lstm.py``): its ``Args`` (``RunArgs``, the env's
``EnvSpec`` where the trainer plays episodes, and the algorithm's own fields), then a loop with the run around it::

    run = Run(args, Progress(), LOG_FIELDS)  # refuses to overwrite a run or to resume one with other settings; seeds
    net = Net(config)                        # (its initialisation draws from torch's generator, on a resume too)
    run.resume(model=net)                    # on --resume: the saved weights, then every generator as it was
    optimizer = torch.optim.AdamW(net.parameters())
    run.track(optimizer=optimizer)           # in every checkpoint from now on; its saved state loaded on a resume
    while run.progress.update < args.updates:
        ...                                  # one update
        run.progress.update += 1
        run.log.add(update=run.progress.update, ...)
        run.tick()                           # a checkpoint when one is due; Halted at --halt-after-updates
    run.save()
    run.write_model(...)

A checkpoint (``checkpoint.pt``) holds the arguments, the progress counters, the log so far, the state of every
tracked part (weights, optimisers, schedules, the envs of a rollout: anything with ``state_dict`` and
``load_state_dict``) and torch's, numpy's and Python's generators, so ``--resume`` continues a killed run exactly: the
same final weights and the same ``log.csv`` (wall times aside) as a run never stopped. It is written so that a kill
mid-write leaves the previous one whole. ``cli_main`` runs a trainer as ``python -m ...train`` with one ``--option``
per field of its ``Args``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import enum
import json
import os
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
import torch

from skena_bench.errors import InvalidArgument, UserError
from skena_bench.options import add_dataclass_options, from_options


@dataclass(frozen=True, kw_only=True)
class RunArgs:
    """The settings of every training run; a trainer's ``Args`` adds its algorithm's (``--help`` lists them)."""

    out: str
    """Run directory: checkpoint.pt, model.pt, model.json, log.csv, curve.png."""
    seed: int = 0
    """Seed of every generator (torch, numpy, Python): episode order, batches, noise, initial weights."""
    checkpoint_minutes: float = 5.0
    """Write checkpoint.pt at least this often (and at the end of every phase)."""
    torch_threads: int = 1
    """torch CPU threads (1 is fastest for these small batches on a busy 2-core machine)."""
    resume: bool = False
    """Continue the run in --out from its checkpoint.pt, exactly."""
    halt_after_updates: int = 0
    """Testing aid: checkpoint and stop (as if killed) after this many updates in total (0: never)."""

    def check(self) -> None:
        """Refuse settings no run can have (a trainer's ``Args`` adds its own checks)."""
        if self.torch_threads < 1 or self.halt_after_updates < 0 or not self.checkpoint_minutes > 0:
            raise InvalidArgument("--torch-threads must be at least 1, --checkpoint-minutes positive and "
                                  "--halt-after-updates not negative")  # fmt: skip

    def saved(self) -> dict[str, Any]:
        """The settings a run is made of, as its checkpoint, model.pt and model.json record them: plain values (an
        enum as its value), how it was run (``resume``, ``halt_after_updates``) left out."""
        values = dataclasses.asdict(dataclasses.replace(self, resume=False, halt_after_updates=0))
        return {k: v.value if isinstance(v, enum.Enum) else v for k, v in values.items()}


@dataclass
class Progress:
    """How far a run is (saved in every checkpoint); a trainer's subclass adds its own counters."""

    update: int = 0
    """Optimiser updates so far, in all phases."""
    samples: int = 0
    """Training samples seen so far (with repeats)."""
    wall_s: float = 0.0
    """Seconds of training so far, over every resume (as of the last checkpoint)."""


class Part(Protocol):
    """What a run checkpoints: a module, an optimiser, a schedule, an EMA, a trainer's own state."""

    def state_dict(self) -> Any: ...

    def load_state_dict(self, state: Any, /) -> Any: ...


class Halted(Exception):
    """Raised by ``Run.tick`` after the checkpoint at ``--halt-after-updates``: the run stops as if killed."""


ProgressT = TypeVar("ProgressT", bound=Progress)


class Run(Generic[ProgressT]):
    """One training run in its ``--out`` directory: refusals, seeding, checkpoints, halting, the log (see above)."""

    def __init__(self, args: RunArgs, progress: ProgressT, log_fields: Sequence[str]):
        """Check ``args``, load the checkpoint on ``--resume``, seed every generator and open ``log.csv``.

        ``progress`` is the counters of a fresh run (a resumed run takes its checkpoint's). Refused with a
        UserError, before anything is written: ``--out`` holding a run without ``--resume``, ``--resume`` without
        a checkpoint, and a resume with other settings than the run's (an option newer than the checkpoint counts
        as its default).
        """
        args.check()
        self.args = args
        self.out = Path(args.out)
        self.checkpoint_path = self.out / "checkpoint.pt"
        if not args.resume and self.checkpoint_path.exists():
            raise UserError(f"{self.out} already holds a run (checkpoint.pt); add --resume to continue it, or pick "
                            "a new --out")  # fmt: skip
        saved = self._saved_run(args) if args.resume else None
        torch.set_num_threads(args.torch_threads)
        torch.manual_seed(args.seed)
        random.seed(args.seed)
        self.rng = np.random.default_rng(args.seed)
        """The run's numpy generator (episode order, batches); torch's and Python's are the global ones."""
        self.progress: ProgressT = type(progress)(**saved["progress"]) if saved else progress
        self._saved_parts: dict[str, Any] = saved["parts"] if saved else {}
        self._saved_generators = saved["generators"] if saved else None
        self._parts: dict[str, Part] = {}
        self.out.mkdir(parents=True, exist_ok=True)
        self.log = Log(self.out / "log.csv", log_fields, saved["log"] if saved else [])
        self._started = time.monotonic() - self.progress.wall_s
        self._last_save = time.monotonic()
        if saved:
            print(f"resumed {self.out} at update {self.progress.update}", flush=True)

    def _saved_run(self, args: RunArgs) -> dict[str, Any]:
        if not self.checkpoint_path.is_file():
            raise UserError(f"--resume: no checkpoint at {self.checkpoint_path}; start the run without --resume")
        saved = torch.load(self.checkpoint_path, weights_only=False)
        if "parts" not in saved:
            raise UserError(f"{self.checkpoint_path} was written by an older trainer, whose checkpoints this one "
                            "cannot continue; start the run again in a new --out")  # fmt: skip
        defaults = {f.name: f.default for f in dataclasses.fields(args)}
        changed = [k for k, v in args.saved().items() if saved["args"].get(k, defaults[k]) != v]
        if changed:
            raise UserError(f"--resume with other settings than the run in {self.out} ({', '.join(changed)}); "
                            "give the same arguments")  # fmt: skip
        return saved

    def resume(self, **parts: Part) -> None:
        """``track(**parts)``, then, on a resume, every generator as the checkpoint left it.

        Call it once, after building what draws from the generators when it is made (a network's initial weights):
        a resumed run builds it the same way and then goes on from the saved state.
        """
        self.track(**parts)
        if self._saved_generators is not None:
            torch.set_rng_state(self._saved_generators["torch"])
            self.rng.bit_generator.state = self._saved_generators["numpy"]
            random.setstate(self._saved_generators["python"])
            self._saved_generators = None

    def track(self, **parts: Part) -> bool:
        """Save ``parts`` (name: part) in every checkpoint from now on; on a resume, load each one's saved state.

        A saved state is loaded once: a phase that starts afresh after the checkpoint's phase builds its parts
        anew. Returns whether any saved state was loaded (the run resumes inside the phase that tracks them).
        """
        loaded = False
        for name, part in parts.items():
            self._parts[name] = part
            if name in self._saved_parts:
                part.load_state_dict(self._saved_parts.pop(name))
                loaded = True
        return loaded

    def untrack(self, *names: str) -> None:
        """Stop saving the parts ``names`` (a phase's optimiser, at the phase's end)."""
        for name in names:
            self._parts.pop(name)
            self._saved_parts.pop(name, None)

    def elapsed(self) -> float:
        """Seconds of training so far, over every resume."""
        return time.monotonic() - self._started

    def save(self) -> None:
        """Write ``checkpoint.pt`` now."""
        self.progress.wall_s = self.elapsed()
        save_atomic({"args": self.args.saved(), "progress": dataclasses.asdict(self.progress), "log": self.log.rows,
                     "parts": {name: part.state_dict() for name, part in self._parts.items()},
                     "generators": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state,
                                    "python": random.getstate()}}, self.checkpoint_path)  # fmt: skip
        self._last_save = time.monotonic()

    def tick(self) -> None:
        """After each update: a checkpoint every ``--checkpoint-minutes``; at ``--halt-after-updates``, a checkpoint
        and ``Halted``."""
        if time.monotonic() - self._last_save > self.args.checkpoint_minutes * 60:
            self.save()
        if self.args.halt_after_updates and self.progress.update >= self.args.halt_after_updates:
            self.save()
            raise Halted(f"halted after {self.progress.update} updates (--halt-after-updates)")

    def write_model(self, config: dict[str, Any], weights: dict[str, torch.Tensor], meta: dict[str, Any],
                    summary: dict[str, Any]) -> Path:  # fmt: skip
        """``model.pt``, what an agent loads (``config``, ``weights`` and ``meta``), and ``model.json``
        (``summary``); returns the path of ``model.pt``."""
        path = self.out / "model.pt"
        save_atomic({"config": config, "model": weights, "meta": meta}, path)
        (self.out / "model.json").write_text(json.dumps(summary, indent=1) + "\n")
        return path


class Log:
    """``log.csv``: one row per update with the columns ``fields``."""

    def __init__(self, path: Path, fields: Sequence[str], rows: list[dict[str, Any]]):
        """A fresh file at ``path`` holding ``rows`` (a resumed run's rows from its checkpoint): the log always
        matches the weights."""
        self.path = path
        self.fields = list(fields)
        self.rows = rows
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.fields)
            writer.writeheader()
            writer.writerows(rows)

    def add(self, **row: Any) -> None:
        """Append a row (floats to 6 significant digits; a missing column is left empty)."""
        row = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.fields).writerow(row)


def save_atomic(obj: Any, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename over ``path``: a kill leaves the old file or the new one."""
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def open_demos(root: str, resolution: int, sketch_size: int, rgb: bool = False, task_version: str = "1"):
    """The demonstration collection at ``root`` (a ``DemoDataset``), refused with a UserError that says how to
    collect a fitting one unless it holds what the model reads: depth of ``resolution`` px, sketches of
    ``sketch_size`` px, the task version the model is for (a collection older than task versions is task v1's)
    and, with ``rgb``, the RGB camera."""
    from skena_bench.demos.store import DemoDataset

    data = DemoDataset(root)
    got = data.settings
    if (got["resolution"], got["sketch_size"]) != (resolution, sketch_size):
        raise UserError(
            f"{root} holds {got['resolution']} px depth and {got['sketch_size']} px sketches; the model reads "
            f"{resolution} px and {sketch_size} px: collect with `skena-bench demos collect --resolution {resolution} "
            f"--sketch-size {sketch_size}{' --rgb --renderer tiny' if rgb else ''} ...`"
        )
    collected = str(got.get("task_version", "1"))
    if collected != task_version:
        shown = "the markers only (no start heading)" if collected == "2" else "the start heading"
        raise UserError(
            f"{root} was collected under task v{collected} ({shown}); the model is trained for task v{task_version}: "
            f"collect with `skena-bench demos collect --task-version {task_version} ...`"
        )
    if rgb and not data.has_rgb:
        raise UserError(f"{root} holds no RGB; the model reads RGB-D: collect with `skena-bench demos collect --rgb "
                        "--renderer tiny ...`")  # fmt: skip
    return data


def ship_half(saved: dict[str, Any], meta: dict[str, Any], out: Path, run: Path, curve: Path,
              plot_curve: Callable[[list[dict[str, str]], Path], Any]) -> Path:  # fmt: skip
    """Write a trained model as shipped: its float16 weights (half the size; agents compute in float32) with
    ``meta``, and its training curve redrawn from ``run/log.csv`` by the trainer's own ``plot_curve``, so every
    shipped curve is drawn by the same code. Returns ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in saved["model"].items()}
    torch.save({"config": saved["config"], "model": half, "meta": meta}, out)
    if (run / "log.csv").is_file():
        with (run / "log.csv").open() as f:
            plot_curve(list(csv.DictReader(f)), curve)
    return out


def cli_main(
    description: str, args_class: type[RunArgs], train: Callable[[Any], Any], argv: list[str] | None = None,
    skip: Sequence[str] = (), **overrides: Any,
) -> int:  # fmt: skip
    """Parse ``argv`` into ``args_class`` (``skip`` and ``overrides`` as for ``add_dataclass_options``) and train: 0
    when the run ends or halts (``--halt-after-updates``), 2 on a UserError."""
    parser = argparse.ArgumentParser(description=description)
    add_dataclass_options(parser, args_class, skip=skip, **overrides)
    try:
        train(from_options(args_class, parser.parse_args(argv)))
    except Halted as halted:
        print(halted, flush=True)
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

    versions = getattr(agent, "task_versions", None)  # an agent that plays one task version is probed on it
    env = SkeNaEnv(split="train", renderer=renderer, resolution=agent.resolution, sketch_size=agent.sketch_size,
                   rgb=bool(getattr(agent, "rgb", False)), task_version=versions[-1] if versions else None)  # fmt: skip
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
