"""Metrics on hand-worked episodes (SPEC section 3)."""

import ast
import math
from pathlib import Path

import pytest

import skena_bench
from skena_bench.config import TaskConfig
from skena_bench.metrics import EpisodeMeasure, aggregate, mean_ci, soft_spl, soft_spl_paper, spl, success


def walk(d0: float, moves: list[tuple[float, bool, float]], stop: bool) -> dict:
    m = EpisodeMeasure(geodesic_distance=d0)
    for moved, collided, dist in moves:
        m.update(moved, collided, dist)
    if stop:
        m.update(0.0, False, moves[-1][2] if moves else d0, stopped=True)
    return m.result()


def test_success_stop_inside_radius():
    # d0 = 6 m; 28 forward steps of 0.25 m = 7 m walked, STOP at 0.6 m from the goal.
    moves = [(0.25, False, 6.0 - 0.2 * (k + 1)) for k in range(27)] + [(0.25, False, 0.6)]
    r = walk(6.0, moves, stop=True)
    assert r["success"] == 1.0
    assert r["path_length"] == pytest.approx(7.0)
    assert r["spl"] == pytest.approx(6.0 / 7.0)
    assert r["soft_spl"] == pytest.approx((1 - 0.6 / 6.0) * 6.0 / 7.0)
    assert r["dtg"] == pytest.approx(0.6)
    assert r["success_at"] == {"0.5": 0.0, "1": 1.0, "2": 1.0, "3": 1.0}
    assert r["steps"] == 29 and r["called_stop"]


def test_short_path_caps_spl_at_one():
    # Walked less than d0 (stopped 0.9 m short): SPL is 1, not more.
    assert spl(1.0, geodesic_distance=5.0, path_length=4.1) == 1.0


def test_blocked_episode():
    # Every move collides: nothing walked, truncated at the step limit without STOP.
    r = walk(8.0, [(0.0, True, 8.0)] * 500, stop=False)
    assert r["success"] == 0.0 and r["spl"] == 0.0
    assert r["soft_spl"] == 0.0  # no progress
    assert r["collisions"] == 500 and r["path_length"] == 0.0 and r["dtg"] == 8.0


def test_early_stop():
    # STOP at the very first step, 10 m from the goal.
    r = walk(10.0, [], stop=True)
    assert r["success"] == 0.0 and r["spl"] == 0.0 and r["soft_spl"] == 0.0
    assert r["steps"] == 1 and r["dtg"] == 10.0 and r["called_stop"]


def test_stop_outside_radius():
    # d0 = 5; walked 4 m and stopped 1.5 m away: a failure; SoftSPL still credits the progress made.
    r = walk(5.0, [(0.25, False, 5.0 - 0.22 * (k + 1)) for k in range(15)] + [(0.25, False, 1.5)], stop=True)
    assert r["success"] == 0.0 and r["spl"] == 0.0
    assert r["soft_spl"] == pytest.approx((1 - 1.5 / 5.0) * 1.0)  # L = 4 < d0, efficiency term is 1
    assert r["success_at"]["2"] == 1.0 and r["success_at"]["1"] == 0.0


def test_truncated_near_goal_is_not_success():
    # Ended inside the radius by the step limit, never calling STOP.
    r = walk(5.0, [(0.25, False, 5.0 - 0.2 * (k + 1)) for k in range(24)] + [(0.25, False, 0.1)], stop=False)
    assert r["success"] == 0.0 and r["spl"] == 0.0
    assert r["soft_spl"] == pytest.approx((1 - 0.1 / 5.0) * 5.0 / 6.25)


def test_overshoot_goes_to_zero_soft_spl():
    assert soft_spl(4.0, final_distance=9.0, path_length=12.0) == 0.0


def test_success_is_inclusive_at_the_radius():
    assert success(True, 1.0, 1.0) == 1.0
    assert success(True, 1.0000001, 1.0) == 0.0
    assert success(False, 0.0, 1.0) == 0.0


def test_zero_start_distance_is_an_error():
    with pytest.raises(ValueError, match="positive"):
        spl(1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        EpisodeMeasure(geodesic_distance=0.0)


def test_aggregate_percent_and_ci():
    base = {"path_length": 1.0, "steps": 1, "collisions": 0, "success_at": {"1": 1.0}}
    recs = [
        {**base, "success": 1.0, "spl": 0.8, "soft_spl": 0.9, "soft_spl_paper": 0.8, "dtg": 0.5},
        {**base, "success": 0.0, "spl": 0.0, "soft_spl": 0.2, "soft_spl_paper": 0.2, "dtg": 4.5},
    ]
    agg = aggregate(recs)
    assert agg["episodes"] == 2
    assert agg["success"]["mean"] == pytest.approx(50.0)
    assert agg["spl"]["mean"] == pytest.approx(40.0)
    assert agg["soft_spl_paper"]["mean"] == pytest.approx(50.0)
    assert agg["dtg"]["mean"] == pytest.approx(2.5)
    # Student t, 1 dof: t(0.975) = 12.706; std of (0.5, 4.5) is 2.828, sem = 2.0.
    assert agg["dtg"]["ci95"] == pytest.approx(12.7062 * 2.0, rel=1e-4)


def test_mean_ci_single_value_has_no_interval():
    assert mean_ci([3.0]) == {"mean": 3.0, "ci95": None}
    with pytest.raises(ValueError):
        aggregate([])
    assert math.isclose(mean_ci([1.0, 1.0, 1.0])["ci95"], 0.0)


def test_soft_spl_paper_counts_a_success_as_full_progress():
    """The paper's variant: a success 0.3 m from the goal scores like SPL; a failure like Habitat's SoftSPL."""
    m = EpisodeMeasure(geodesic_distance=8.0, distance_to_goal=8.0)
    for _ in range(40):  # 10 m walked
        m.update(0.25, False, 0.3)
    m.update(0.0, False, 0.3, stopped=True)
    r = m.result()
    assert r["success"] == 1.0 and r["spl"] == pytest.approx(8.0 / 10.0)
    assert r["soft_spl_paper"] == pytest.approx(8.0 / 10.0)  # progress counted as 1
    assert r["soft_spl"] == pytest.approx((1 - 0.3 / 8.0) * 8.0 / 10.0)  # Habitat's keeps the 0.3 m
    assert soft_spl_paper(0.0, 8.0, 3.0, 10.0) == soft_spl(8.0, 3.0, 10.0)


def test_an_aborted_episode_fails_at_every_threshold():
    """An episode ended by an agent error or a timeout is a failure, even standing on the goal after STOP."""
    m = EpisodeMeasure(geodesic_distance=5.0)
    m.update(0.25, False, 0.2, stopped=True)
    r = m.result(aborted=True)
    assert r["success"] == 0.0 and r["spl"] == 0.0 and set(r["success_at"].values()) == {0.0}
    assert r["soft_spl"] == pytest.approx(soft_spl(5.0, 0.2, 0.25)) and r["soft_spl_paper"] == r["soft_spl"]


def _retyped_task_defaults(tree: ast.Module) -> list[tuple[int, object]]:
    """(line, value) of every task number written as a literal default: argument defaults and class-body values."""
    task = TaskConfig()
    numbers = {task.agent_radius, task.agent_height, task.camera.height}
    thresholds = task.success_thresholds
    defaults: list[ast.expr] = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            defaults += [d for d in (*node.args.defaults, *node.args.kw_defaults) if d is not None]
        elif isinstance(node, ast.ClassDef):
            defaults += [s.value for s in node.body if isinstance(s, (ast.Assign, ast.AnnAssign)) and s.value]
    found = []
    for default in defaults:
        for sub in ast.walk(default):
            if isinstance(sub, ast.Constant) and isinstance(sub.value, float) and sub.value in numbers:
                found.append((sub.lineno, sub.value))
            elif isinstance(sub, ast.Tuple) and [getattr(e, "value", None) for e in sub.elts] == list(thresholds):
                found.append((sub.lineno, thresholds))
    return found


def test_task_numbers_are_defined_only_in_the_task_config():
    """Agent radius and height, camera height and success thresholds: defaults elsewhere derive from TaskConfig."""
    package = Path(skena_bench.__file__).parent
    offenders = {
        str(path.relative_to(package)): found
        for path in sorted(package.rglob("*.py"))
        if path.name != "config.py" or path.parent != package
        if (found := _retyped_task_defaults(ast.parse(path.read_text())))
    }
    assert offenders == {}
    measure = EpisodeMeasure(geodesic_distance=5.0)
    task = TaskConfig()
    assert (measure.success_distance, measure.thresholds) == (task.success_distance, task.success_thresholds)
