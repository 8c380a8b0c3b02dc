"""How far a sketch's markers mislead a reader who trusts its scale: the constant-scale goal estimate per style.

    python benchmarks/sketch_scale_error.py [--episodes 200] [--seed 0] [--out FILE]

Draws N episodes of the seen procedural scenes (episode i: scene ``SEEN_SCENE_SEEDS[i % 60]``, sampled with
``sample_episode`` from the generator ``[seed, i]``) in three styles: low; high with one global distortion only
(``Distortion(room_scale=(1.0, 1.0))``, the mapping of pipeline v1's high sketches); and high as drawn now (each
room at its own scale). For each drawing it reads the goal off the sketch as a reader who trusts a constant scale
would: goal_estimate = R(-heading) (goal_px - start_px) / K in the start frame (x forward, y left), with K the
median pixels per metre of the start-goal line over the low sketches (the same K for every style), and compares
it with the true goal in the start frame. Prints, per style, the coefficient of variation of the start-goal line's
pixels per metre across episodes, and of its ratio to the same episode's low sketch (the part the style adds: the
crop's size, the same in both, drops out); the median and mean goal error and the fraction within 1 m; and the
paired differences of the error between styles (a positive difference: the first style misleads more) with a 95 %
bootstrap interval over episodes (10,000 resamples). About 40 s for 200 episodes on one core.

    python benchmarks/sketch_scale_error.py --data sor-procedural-v3 [--out FILE]

reads a built dataset's val splits instead (its stored markers and drawn headings, no drawing): K is the median
over the dataset's low sketches, and for seen and unseen it prints each style's median error and share within
1 m, then high minus low, paired by episode, with the scene bootstrap of the leaderboard
(``skena_bench.eval.stats``): the goal error, and the share of episodes within 1 m. About 2 s.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, sample_episode
from skena_bench.dataset.store import Dataset
from skena_bench.eval.stats import scene_bootstrap
from skena_bench.scenes.procedural import cached_apartment
from skena_bench.sketch import SketchConfig, SketchQualityError, draw_sketch, stages
from skena_bench.sketch.reading import goal_read_off, marker_pixels, markers_read_off, true_goal
from skena_bench.sketch.transform import Distortion

STYLES = {
    "low": ("low", SketchConfig()),
    "high, global distortion (v1)": ("high", SketchConfig(distortion=Distortion(room_scale=(1.0, 1.0)))),
    "high, rooms rescaled (v2)": ("high", SketchConfig()),
}
"""Name -> (sketch style, pipeline config) of the styles compared."""


def bootstrap_mean(x: np.ndarray, rng: np.random.Generator, resamples: int = 10_000) -> tuple[float, float, float]:
    """(mean, 2.5 %, 97.5 % bootstrap percentiles) of ``x``."""
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(x.mean()), float(lo), float(hi)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="episodes drawn in every style")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episode draws and of the bootstrap")
    ap.add_argument("--out", type=Path, help="write the table and the per-episode numbers as JSON here too")
    ap.add_argument("--data", help="read this dataset's val splits (a directory, or an embedded one's name)")
    a = ap.parse_args(argv)
    if a.data is not None:
        return dataset_gaps(a.data, a.out)
    t0 = time.perf_counter()
    sketches: dict[str, list] = {name: [] for name in STYLES}
    episodes, failed = [], dict.fromkeys(STYLES, 0)
    for i in range(a.episodes):
        scene = cached_apartment(SEEN_SCENE_SEEDS[i % len(SEEN_SCENE_SEEDS)])
        episode = sample_episode(scene, scene.navigability(), np.random.default_rng([a.seed, i]), f"scale-{i:05d}")
        st = stages(scene, episode)
        drawn = {}
        for name, (style, cfg) in STYLES.items():
            try:
                drawn[name] = draw_sketch(scene, episode, style, a.seed, cfg, st)
            except SketchQualityError:
                failed[name] += 1
        if len(drawn) < len(STYLES):  # kept paired: the dataset drops an episode whose sketch fails, too
            continue
        for name, sketch in drawn.items():
            sketches[name].append(sketch)
        episodes.append(episode)
    truth = np.array([true_goal(ep) for ep in episodes])
    metres = np.array([ep.euclidean_distance for ep in episodes])
    k = float(np.median([marker_pixels(sk) for sk in sketches["low"]] / metres))
    rng = np.random.default_rng(a.seed)
    errors, table = {}, {}
    fails = ", ".join(f"{n}: {c}" for n, c in failed.items())
    print(f"{len(truth)} episodes (left out, a sketch failing its checks: {fails}); K = {k:.2f} px/m (low median)")
    print(f"{'style':<30} {'CV px/m':>8} {'CV vs low':>9} {'median err':>11} {'mean err':>9} {'<= 1 m':>7}")
    low_ppm = np.array([marker_pixels(sk) for sk in sketches["low"]]) / metres
    for name, drawn_sketches in sketches.items():
        ppm = np.array([marker_pixels(sk) for sk in drawn_sketches]) / metres
        own = ppm / low_ppm
        errors[name] = np.linalg.norm(np.array([goal_read_off(sk, k) for sk in drawn_sketches]) - truth, axis=1)
        e = errors[name]
        table[name] = {"cv_px_per_m": float(ppm.std() / ppm.mean()), "cv_vs_low": float(own.std() / own.mean()),
                       "median_error_m": float(np.median(e)), "mean_error_m": float(e.mean()),
                       "within_1m": float((e <= 1.0).mean())}  # fmt: skip
        row = table[name]
        print(f"{name:<30} {row['cv_px_per_m']:>8.3f} {row['cv_vs_low']:>9.3f} {row['median_error_m']:>10.2f}m "
              f"{row['mean_error_m']:>8.2f}m {row['within_1m']:>7.1%}")  # fmt: skip
    names = list(STYLES)
    pairs = {}
    for a_name, b_name in ((names[1], names[0]), (names[2], names[0]), (names[2], names[1])):
        mean, lo, hi = bootstrap_mean(errors[a_name] - errors[b_name], rng)
        pairs[f"{a_name} - {b_name}"] = {"mean_m": mean, "ci95_m": [lo, hi]}
        print(f"goal error, {a_name} minus {b_name}: {mean:+.2f} m, 95 % CI [{lo:+.2f}, {hi:+.2f}] (paired)")
    print(f"{time.perf_counter() - t0:.0f} s")
    if a.out:
        per_episode = {name: e.round(4).tolist() for name, e in errors.items()}
        report = {"episodes": len(truth), "failed_checks": failed, "k_px_per_m": k, "styles": table, "paired": pairs,
                  "per_episode_error_m": per_episode, "command": f"python benchmarks/sketch_scale_error.py "
                  f"--episodes {a.episodes} --seed {a.seed}"}  # fmt: skip
        a.out.write_text(json.dumps(report, indent=1))
    return 0


def dataset_gaps(data: str, out: Path | None) -> int:
    """The constant-scale reader on a built dataset's val splits: per group, each style, then high minus low."""
    dataset = Dataset(data)
    split = {(group, style): dataset.split(f"val_{group}_{style}").episodes
             for group in ("seen", "unseen") for style in ("low", "high")}  # fmt: skip

    def markers(episode, style):
        info = episode.info["sketches"][style] if "sketches" in episode.info else episode.info
        return np.array(info["sketch_start"]), np.array(info["sketch_goal"]), float(info["sketch_heading"])

    lows = [e for g in ("seen", "unseen") for e in split[g, "low"]]
    k = float(np.median([np.linalg.norm(np.subtract(*markers(e, "low")[:2])) / e.euclidean_distance for e in lows]))
    print(
        f"{dataset.version}: K = {k:.5f} canvas per metre (median over the low sketches); the reader is given "
        "the drawn heading"
    )
    report = {"dataset": dataset.version, "dataset_hash": dataset.hash, "k_canvas_per_m": k, "groups": {},
              "command": f"python benchmarks/sketch_scale_error.py --data {data}"}  # fmt: skip
    for group in ("seen", "unseen"):
        errors = {}
        for style in ("low", "high"):
            eps = split[group, style]
            errors[style] = np.array([np.linalg.norm(markers_read_off(*markers(e, style), k) - true_goal(e))
                                      for e in eps])  # fmt: skip
        low_ids = [e.episode_id for e in split[group, "low"]]
        if low_ids != [e.episode_id for e in split[group, "high"]]:
            raise SystemExit(f"val_{group}_low and val_{group}_high do not hold the same episodes in the same order")
        scenes = [e.scene_id for e in split[group, "low"]]
        entry = {}
        for style, e in errors.items():
            entry[style] = {"median_error_m": float(np.median(e)), "mean_error_m": float(e.mean()),
                            "within_1m": float((e <= 1.0).mean())}  # fmt: skip
            print(f"val_{group}_{style:<5} median {np.median(e):.2f} m, mean {e.mean():.2f} m, "
                  f"within 1 m {(e <= 1.0).mean():.1%}")  # fmt: skip
        err = scene_bootstrap(errors["high"] - errors["low"], scenes)
        hit = scene_bootstrap(100.0 * ((errors["low"] <= 1.0).astype(float) - (errors["high"] <= 1.0)), scenes)
        for name, iv, unit in (("goal error, high minus low", err, "m"), ("within 1 m, low minus high", hit, "points")):
            mark = "significant" if iv.excludes_zero else "not significant"
            print(f"  {name}: {iv.mean:+.2f} {unit} [{iv.low:+.2f}, {iv.high:+.2f}] ({iv.episodes} episodes, "
                  f"{iv.scenes} scenes; {mark})")  # fmt: skip
        entry["error_high_minus_low_m"] = [err.mean, err.low, err.high]
        entry["within_1m_low_minus_high_points"] = [hit.mean, hit.low, hit.high]
        report["groups"][group] = entry
    if out:
        out.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
