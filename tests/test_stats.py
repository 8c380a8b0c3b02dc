"""The scene bootstrap (``skena_bench.eval.stats``) on hand-worked cases: scenes resampled, then episodes in them."""

import math
import time

import numpy as np
import pytest

from skena_bench.errors import InvalidArgument
from skena_bench.eval.stats import Interval, paired_difference, scene_bootstrap, scene_bootstraps
from skena_bench.metrics import mean_ci


def records(values: list[float], scenes: list[str], key: str = "success") -> list[dict]:
    return [{"episode_id": f"e{i}", "scene_id": s, key: v} for i, (v, s) in enumerate(zip(values, scenes))]


def test_identical_values_give_a_zero_width_interval():
    interval = scene_bootstrap([0.25] * 7, ["a", "a", "a", "b", "c", "c", "c"])
    assert interval == Interval(mean=0.25, low=0.25, high=0.25, episodes=7, scenes=3)
    assert scene_bootstrap([3.0], ["only"]) == Interval(mean=3.0, low=3.0, high=3.0, episodes=1, scenes=1)


def test_two_scenes_of_one_episode_each():
    # a draw picks two scenes with replacement: means 0, 0.5, 1 with chances 1/4, 1/2, 1/4, so the 2.5 and 97.5
    # percentiles of 2000 draws are 0 and 1
    interval = scene_bootstrap([0.0, 1.0], ["a", "b"])
    assert (interval.mean, interval.low, interval.high) == (0.5, 0.0, 1.0)
    assert not interval.excludes_zero


def test_values_that_differ_only_between_scenes_widen_the_interval():
    # 10 scenes of 40 episodes: every episode of an odd scene succeeds, none of an even one
    scenes = [f"s{k}" for k in range(10) for _ in range(40)]
    values = [float(k % 2) for k in range(10) for _ in range(40)]
    per_episode = mean_ci(values)["ci95"]
    interval = scene_bootstrap(values, scenes)
    assert interval.mean == 0.5 and interval.scenes == 10 and interval.episodes == 400
    assert interval.low < 0.5 < interval.high
    assert interval.high - interval.low > 4 * (2 * per_episode)  # 400 episodes, but only 10 scenes of evidence


def test_scenes_alike_give_about_the_per_episode_interval():
    # every scene holds the same half successes: resampling scenes changes nothing, resampling episodes does
    scenes = [f"s{k}" for k in range(10) for _ in range(40)]
    values = [float(i % 2) for _ in range(10) for i in range(40)]
    width = scene_bootstrap(values, scenes).high - scene_bootstrap(values, scenes).low
    assert width == pytest.approx(2 * mean_ci(values)["ci95"], rel=0.2)


def test_the_same_seed_gives_the_same_interval():
    rng = np.random.default_rng(5)
    values, scenes = rng.random(120), [f"s{i % 7}" for i in range(120)]
    assert scene_bootstrap(values, scenes, seed=3) == scene_bootstrap(values, scenes, seed=3)
    assert scene_bootstrap(values, scenes, seed=3) != scene_bootstrap(values, scenes, seed=4)
    # metrics bootstrapped together share their draws: each as if alone
    both = scene_bootstraps({"x": values, "y": 2 * values}, scenes)
    assert both["x"] == scene_bootstrap(values, scenes)
    assert both["y"].low == pytest.approx(2 * both["x"].low) and both["y"].high == pytest.approx(2 * both["x"].high)


def test_a_paired_difference_of_identical_runs_is_exactly_zero():
    run = records([1.0, 0.0, 1.0, 1.0, 0.0], ["a", "a", "b", "c", "c"])
    difference = paired_difference(run, list(reversed(run)), "success", scale=100.0)
    assert difference == Interval(mean=0.0, low=0.0, high=0.0, episodes=5, scenes=3)
    assert not difference.excludes_zero


def test_a_paired_difference_pairs_by_episode_id_over_the_shared_episodes():
    scenes = ["a", "a", "b", "b", "c"]
    a = records([1.0, 1.0, 1.0, 1.0, 1.0], scenes)
    b = records([0.0, 0.0, 0.0, 0.0, 0.0], scenes)[1:]  # b lacks e0
    difference = paired_difference(a, b, "success", scale=100.0)
    assert difference == Interval(mean=100.0, low=100.0, high=100.0, episodes=4, scenes=3)
    assert difference.excludes_zero
    assert paired_difference(b, a, "success").high == -1.0  # b - a, unscaled


def test_bad_input_is_a_clear_error():
    with pytest.raises(InvalidArgument, match="cannot bootstrap zero episodes"):
        scene_bootstrap([], [])
    with pytest.raises(InvalidArgument, match="3 values for 2 scene ids"):
        scene_bootstrap([1.0, 2.0, 3.0], ["a", "b"])
    with pytest.raises(InvalidArgument, match="finite"):
        scene_bootstrap([1.0, math.nan], ["a", "b"])
    with pytest.raises(InvalidArgument, match="draws must be a positive number"):
        scene_bootstrap([1.0], ["a"], draws=0)
    with pytest.raises(InvalidArgument, match="confidence must lie strictly between 0 and 1"):
        scene_bootstrap([1.0], ["a"], confidence=95)
    run = records([1.0, 0.0], ["a", "b"])
    with pytest.raises(InvalidArgument, match="share no episode_id"):
        paired_difference(run, [r | {"episode_id": "x" + r["episode_id"]} for r in run], "success")
    with pytest.raises(InvalidArgument, match="episode 'e0' is in scene 'a' in one run and 'z' in the other"):
        paired_difference(run, [run[0] | {"scene_id": "z"}], "success")
    with pytest.raises(InvalidArgument, match="run b holds episode 'e1' twice"):
        paired_difference(run, [run[1], run[1]], "success")


def test_four_hundred_episodes_take_well_under_a_second():
    rng = np.random.default_rng(0)
    values, scenes = (rng.random(400) < 0.3) * 100.0, [f"s{i % 11}" for i in range(400)]
    started = time.perf_counter()
    interval = scene_bootstrap(values, scenes, draws=2000)
    assert time.perf_counter() - started < 1.0
    assert interval.low < interval.mean < interval.high
