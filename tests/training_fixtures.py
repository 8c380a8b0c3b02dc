"""One tiny training run of each learned baseline per pytest run, for every test that needs a trained model.

``tiny_run`` (session-scoped; a test module has it once it imports ``tiny_run_fixture``, its function) collects
three train episodes of demonstrations once and trains a baseline the first time a test asks for it: a straight
run, and the same run halted (``--halt-after-updates``) in each phase and resumed. The trainers run in this process
through their ``main``, except the last resume: a subprocess, so ``python -m ...train`` and a resume in a fresh
process (what a killed run meets) are tested too.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

SKENAVIGATOR_TINY = ["--bc-updates", "2", "--bc-episodes", "2", "--dagger-rounds", "1", "--dagger-episodes", "1",
                     "--dagger-updates", "1", "--dagger-max-steps", "8", "--total-steps", "40", "--num-envs", "2",
                     "--rollout", "10", "--critic-warmup", "1"]  # fmt: skip
"""Two BC updates, one DAgger round of one update, two PPO updates: five updates in all."""
FLODIFF_TINY = ["--updates", "6", "--batch-size", "8", "--warmup", "2", "--eval-every", "3", "--holdout", "1"]


@dataclass(frozen=True)
class Finished:
    """What a trainer's ``main`` did in this process: its exit code and what it printed."""

    code: int
    out: str
    err: str


def run_main(main: Callable[[list[str]], int], *argv: str) -> Finished:
    """A trainer's ``main(argv)`` in this process, its output captured; the process's torch thread count is kept
    (a trainer sets its own)."""
    import torch

    threads = torch.get_num_threads()
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(argv))
    finally:
        torch.set_num_threads(threads)
    return Finished(code, out.getvalue(), err.getvalue())


def trained_here(main: Callable[[list[str]], int], *argv: str) -> str:
    """What a trainer printed, run in this process; it must end well."""
    done = run_main(main, *argv)
    assert done.code == 0, done.err
    return done.out


def trained_apart(module: str, *argv: str) -> str:
    """What ``python -m module argv`` printed; it must end well."""
    command = [sys.executable, "-m", module, *argv]
    done = subprocess.run(command, capture_output=True, text=True, timeout=900, cwd=REPO)  # a busy machine is slow
    assert done.returncode == 0, done.stderr
    return done.stdout


@dataclass(frozen=True)
class Runs:
    """Two run directories of one configuration: trained straight, and halted in every phase and resumed."""

    straight: Path
    resumed: Path


class TinyRun:
    """The session's demonstrations and tiny runs, each made when first asked for."""

    def __init__(self, root: Path):
        self.root = root

    @cached_property
    def demos(self) -> Path:
        """Three train episodes of expert demonstrations at the models' sizes (64 px depth, 128 px sketch), under task
        v1 (the shipped models read the start heading)."""
        from skena_bench.cli import main

        out = self.root / "demos"
        argv = ["demos", "collect", "--episodes", "3", "--out", str(out), "--sketch-size", "128", "--task-version", "1"]
        assert main([*argv, "--quiet"]) == 0
        return out

    @cached_property
    def small_demos(self) -> Path:
        """One episode of demonstrations at 32 px: the wrong size for both models."""
        from skena_bench.cli import main

        out = self.root / "small-demos"
        assert main(["demos", "collect", "--episodes", "1", "--out", str(out), "--resolution", "32", "--quiet"]) == 0
        return out

    @cached_property
    def v2_demos(self) -> Path:
        """One episode of demonstrations at the models' sizes under task v2 (no heading): the wrong task for both."""
        from skena_bench.cli import main

        out = self.root / "v2-demos"
        argv = ["demos", "collect", "--episodes", "1", "--out", str(out), "--sketch-size", "128", "--task-version", "2"]
        assert main([*argv, "--quiet"]) == 0
        return out

    @cached_property
    def skenavigator(self) -> Runs:
        """SkeNavigator (full) on ``SKENAVIGATOR_TINY``; the resumed run halted in BC, in DAgger and in PPO."""
        from skena_baselines.skenavigator.train import main

        runs = Runs(self.root / "skenavigator", self.root / "skenavigator-resumed")
        common = ["--demos", str(self.demos), *SKENAVIGATOR_TINY]
        trained_here(main, "--out", str(runs.straight), *common)
        for halt in (1, 3, 4):  # in BC, in DAgger, in PPO
            again = ["--resume"] if halt > 1 else []
            printed = trained_here(main, "--out", str(runs.resumed), *common, "--halt-after-updates", str(halt), *again)
            assert f"halted after {halt} updates" in printed
        printed = trained_apart("skena_baselines.skenavigator.train", "--out", str(runs.resumed), *common, "--resume")
        assert "resumed" in printed
        return runs

    @cached_property
    def flodiff(self) -> Runs:
        """FloDiff on ``FLODIFF_TINY``; the resumed run halted after 4 of its 6 updates."""
        from skena_baselines.flodiff.train import main

        runs = Runs(self.root / "flodiff", self.root / "flodiff-resumed")
        common = ["--demos", str(self.demos), *FLODIFF_TINY]
        trained_here(main, "--out", str(runs.straight), *common)
        assert "halted after 4 updates" in trained_here(main, "--out", str(runs.resumed), *common,
                                                        "--halt-after-updates", "4")  # fmt: skip
        assert "resumed" in trained_apart("skena_baselines.flodiff.train", "--out", str(runs.resumed), *common,
                                          "--resume")  # fmt: skip
        return runs


@pytest.fixture(scope="session", name="tiny_run")
def tiny_run_fixture(tmp_path_factory: pytest.TempPathFactory) -> TinyRun:
    """The session's ``TinyRun``: demonstrations and tiny runs made once, when a test first asks for them."""
    return TinyRun(tmp_path_factory.mktemp("tiny-run"))


def collect_v2_demos(demos: Path) -> Path:
    """Three train episodes of demonstrations under task v2 at ``demos`` (no heading: NaN in the store; ``distance``
    per step), as the task-v2 trainers' tests use them."""
    from skena_bench.cli import main

    argv = ["demos", "collect", "--episodes", "3", "--out", str(demos), "--sketch-size", "128", "--task-version", "2"]
    assert main([*argv, "--quiet"]) == 0
    return demos
