"""SoR-procedural v3: more unseen scenes, val episodes drawn to the same d0 quotas in seen and unseen scenes, the
seen/unseen comparison in ``dataset stats``; and v2 still readable, verifiable and rebuildable as it was.

The builds here are tiny (a few scenes, a handful of val episodes, coarse d0 bins), made in the test.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter

import pytest

from skena_bench.cli import main
from skena_bench.dataset.build import _sketch_payload, build_dataset, make_episode
from skena_bench.dataset.generate import DatasetConfig, episode_draws, generate_episode
from skena_bench.dataset.manifest import DATASET_VERSION, MANIFEST, Manifest
from skena_bench.dataset.stats import dataset_stats, format_stats
from skena_bench.dataset.store import EMBEDDED_ROOT, Dataset, DatasetError, embedded_root
from skena_bench.dataset.strata import D0Strata, StratumUnfilled, ValSlot, val_slots
from tests.test_build_unsatisfiable import good, scene_dir

V2_ROOT = embedded_root("2")
"""The shipped v2 dataset (task v1's; the default is v3)."""
STRATA = D0Strata(edges=(5, 7, 9, 12), weights=(1, 1, 1))
"""Three coarse bins every small apartment reaches: a tiny build's quotas are 2 / 2 / 2 for 6 episodes."""
STRATIFIED = DatasetConfig(seen_scenes=(0, 1, 2), unseen_scenes=(1_000_000, 1_000_001), val_episodes=6,
                           d0_strata=STRATA)  # fmt: skip


@pytest.fixture(scope="module")
def stratified(tmp_path_factory) -> Dataset:
    root = tmp_path_factory.mktemp("v3") / "stratified"
    build_dataset(root, STRATIFIED, progress=False)
    return Dataset(root)


def group_d0(dataset: Dataset, group: str) -> list[float]:
    return [e.geodesic_distance for e in dataset.split(f"{group}_low").episodes]


# -- the config ------------------------------------------------------------------------------------------------------


def test_the_default_build_is_v3_with_at_least_30_unseen_scenes():
    config = DatasetConfig()
    assert len(config.seen_scenes) >= 60 and len(config.unseen_scenes) >= 30
    assert config.layout == "v3" and config.dataset_version == DATASET_VERSION == "3"
    assert config.d0_strata == D0Strata()
    assert not set(config.seen_scenes) & set(config.unseen_scenes)
    for made in (DatasetConfig.with_scene_count(90), DatasetConfig.imported(90)):  # 2:1
        assert (len(made.seen_scenes), len(made.unseen_scenes), made.layout) == (60, 30, "v3")
    for made in (DatasetConfig.with_scene_count(71, "v2"), DatasetConfig.imported(71, "v2")):  # v2's 60:11
        assert (len(made.seen_scenes), len(made.unseen_scenes), made.d0_strata) == (60, 11, None)
    assert DatasetConfig.with_scene_count(90).unseen_scenes == config.unseen_scenes
    v2 = DatasetConfig.v2()
    assert (len(v2.seen_scenes), len(v2.unseen_scenes), v2.dataset_version) == (60, 11, "2")
    assert v2.unseen_scenes == config.unseen_scenes[:11]  # v3 adds unseen scenes, keeps v2's
    with pytest.raises(ValueError, match="unknown dataset layout 'v9'; choose v2 or v3"):
        DatasetConfig.with_scene_count(10, "v9")


def test_the_default_strata_are_the_train_splits_d0_and_fit_400_episodes():
    strata = D0Strata()
    assert strata.edges[0] == 5 and strata.edges[-1] == 30 and sum(strata.weights) == 3000
    quotas = strata.quotas(400)
    assert sum(quotas) == 400 and all(q > 0 for q in quotas)
    assert strata.quotas(3) == (0, 1, 1, 0, 1, *[0] * 11)  # the three largest shares
    assert D0Strata(edges=(5, 6, 7, 8), weights=(1, 1, 1)).quotas(4) == (2, 1, 1)  # a tie goes to the shorter bin
    assert strata.bin_of(5.0) == 0 and strata.bin_of(9.999999) == 4 and strata.bin_of(10.0) == 5
    assert strata.bin_of(30.0) == 15 and strata.bin_of(30.01) is None and strata.bin_of(4.9) is None


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: D0Strata(edges=(5, 10), weights=(1, 1)), "2 edges and 2 weights"),
        (lambda: D0Strata(edges=(5, 10, 8), weights=(1, 1)), "not increasing"),
        (lambda: D0Strata(edges=(5, 10, 15), weights=(0, 0)), "some bin more than 0"),
        (lambda: DatasetConfig(d0_strata=D0Strata(edges=(2, 10), weights=(1,))), "outside the episodes' 5-30 m"),
    ],
    ids=["weights-per-bin", "increasing", "all-zero", "within-constraints"],
)
def test_bad_strata_are_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# -- the slots: which bin and which scene each val episode is drawn in -----------------------------------------------


def test_val_slots_meet_every_quota_and_spread_the_scenes():
    strata = D0Strata()
    scenes = list(range(30))
    reach = {s: 12.0 + s * 0.6 for s in scenes}  # 12 m .. 29.4 m: the long bins reached by few scenes
    slots = val_slots(strata, 400, scenes, reach, "val_unseen")
    assert Counter(s.stratum for s in slots) == {k: q for k, q in enumerate(strata.quotas(400)) if q}
    for slot in slots:
        assert all(reach[s] >= strata.edges[slot.stratum] for s in slot.scenes)  # every scene tried reaches it
        assert set(slot.scenes) == {s for s in scenes if reach[s] >= strata.edges[slot.stratum]}
    per_scene = Counter(s.scenes[0] for s in slots)
    assert set(per_scene) == set(scenes) and max(per_scene.values()) - min(per_scene.values()) <= 1
    first = Counter(s.stratum for s in slots[:100])  # bins interleave: a first part of the list has their shares
    assert all(abs(first[k] - q / 4) <= 1 for k, q in enumerate(strata.quotas(400)))
    assert val_slots(strata, 400, scenes, reach, "val_unseen") == slots  # a fixed rule


def test_a_bin_no_scene_reaches_is_refused_before_any_draw():
    reach = {0: 17.2, 1: 23.9}
    with pytest.raises(StratumUnfilled, match=r"val_unseen: d0 bin 25-30 m needs 2 episode\(s\) and none of the "
                       r"group's 2 scene\(s\) reaches 25 m \(the farthest, flat-b, reaches 23.90 m\).*"
                       r"lower that bin's weight in DatasetConfig.d0_strata"):  # fmt: skip
        val_slots(D0Strata(), 400, [0, 1], reach, "val_unseen", names={0: "flat-a", 1: "flat-b"})


def test_a_bin_the_scenes_reach_but_hold_no_episode_of_is_a_clear_error(tmp_path):
    """Two 5 x 4 m rooms reach 10.95 m, yet no start lies 10.9 m or more from a goal drawn: the quota cannot be met."""
    scenes = scene_dir(tmp_path / "scenes", good("a-good"), good("b-good"), good("c-good"))
    config = DatasetConfig.imported(3, val_episodes=1, d0_strata=D0Strata(edges=(5, 10.9, 12), weights=(0, 1)))
    with pytest.raises(StratumUnfilled, match=r"val_seen episode 0 \(d0 bin 10.9-12 m\): none of the 2 scene\(s\) of "
                       "the group that reach 10.9 m gave an episode in that bin.*d0_strata"):  # fmt: skip
        build_dataset(tmp_path / "data", config, progress=False, scene_dir=scenes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenes"]  # no dataset, no .partial
    counts: Counter = Counter()
    slot = ValSlot(stratum=1, scenes=(0, 1))
    draws = episode_draws(config, "val_seen", 0, counts, scene_of=[good("a"), good("b")].__getitem__, slot=slot)
    with pytest.raises(StratumUnfilled):
        next(draws)
    assert counts["moved_to_another_scene"] == 2  # each scene holds episodes, none in the bin: passed on


# -- a stratified build ----------------------------------------------------------------------------------------------


def test_a_stratified_build_meets_each_bins_quota_exactly_in_both_groups(stratified):
    assert stratified.version == "sor-procedural-v3" and stratified.manifest.version == "3"
    assert stratified.manifest.config == STRATIFIED
    quotas = STRATA.quotas(6)
    assert quotas == (2, 2, 2)
    for group in ("val_seen", "val_unseen"):
        assert STRATA.histogram(group_d0(stratified, group)) == list(quotas)
        low, high = stratified.split(f"{group}_low").episodes, stratified.split(f"{group}_high").episodes
        assert [(e.episode_id, e.start_position, e.goal_position) for e in low] == [
            (e.episode_id, e.start_position, e.goal_position) for e in high
        ]  # one episode list, drawn in two styles
    seen_scenes = {e.scene_id for e in stratified.split("val_seen_low").episodes}
    assert len(seen_scenes) == 3  # spread over the group's scenes
    assert stratified.verify(deep=True)  # 5-30 m, rooms, ratio, expert, on the full constraints


def test_seen_and_unseen_histograms_are_equal_bin_by_bin(stratified):
    stats = dataset_stats(stratified)["seen_vs_unseen"]
    seen, unseen = stats["groups"]["val_seen"], stats["groups"]["val_unseen"]
    assert stats["stratified"] and stats["edges"] == [5.0, 7.0, 9.0, 12.0]
    assert seen["geodesic_histogram"] == unseen["geodesic_histogram"] == [2, 2, 2]
    assert (seen["scenes"], unseen["scenes"]) == (3, 2)
    assert unseen["episodes_per_scene"] == [3, 3.0, 3] and seen["episodes_per_scene"] == [2, 2.0, 2]
    assert 0 <= stats["ks_statistic"] <= 1 and stats["ks_pvalue"] > 0.2


def test_the_stats_output_carries_the_ks_test_and_the_scenes(stratified, capsys, tmp_path):
    text = format_stats(dataset_stats(stratified))
    assert "two-sample Kolmogorov-Smirnov test of d0, val_seen against val_unseen: statistic" in text
    assert "| val_unseen | 6 | 2 | 3 / 3 / 3 |" in text and "| 5-7 | 7-9 | 9-12 |" in text
    assert main(["dataset", "stats", "--data", str(stratified.root), "--figure", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "Kolmogorov-Smirnov" in out and "p-value" in out and (tmp_path / "s.png").stat().st_size > 0
    embedded = format_stats(dataset_stats(Dataset(V2_ROOT)))  # v2: no strata, compared over 5 m bins
    assert "no d0 strata: 5 m bins" in embedded and "| val_unseen | 400 | 11 |" in embedded


def test_a_stratified_build_is_the_same_with_any_number_of_workers(stratified, tmp_path):
    again = Dataset(build_dataset(tmp_path / "two", STRATIFIED, workers=2, progress=False).parent)
    assert again.manifest.files == stratified.manifest.files and again.hash == stratified.hash
    assert (again.root / MANIFEST).read_bytes() == (stratified.root / MANIFEST).read_bytes()


# -- versions: v3 manifests, and v2 as it was ------------------------------------------------------------------------


def test_a_v3_manifest_round_trips_and_a_mismatched_version_is_refused(stratified):
    raw = (stratified.root / MANIFEST).read_bytes()
    assert Manifest.from_bytes(raw).to_bytes() == raw
    data = json.loads(raw)
    assert data["version"] == "3" and data["config"]["d0_strata"] == {"edges": [5, 7, 9, 12], "weights": [1, 1, 1]}
    del data["config"]["d0_strata"]
    with pytest.raises(DatasetError, match="bad.json: key 'config.d0_strata' is missing"):
        Manifest.from_bytes(json.dumps(data).encode(), "bad.json")
    v2 = json.loads((V2_ROOT / MANIFEST).read_bytes())
    v2["config"]["d0_strata"] = {"edges": [5, 30], "weights": [1]}
    with pytest.raises(DatasetError, match="key .config.d0_strata. is there, and a version 2 config has no d0 strata"):
        Manifest.from_bytes(json.dumps(v2).encode(), "bad.json")


def test_the_embedded_v2_dataset_still_loads_and_verifies():
    v2 = Dataset(V2_ROOT)
    assert v2.version == "sor-procedural-v2" and v2.manifest.config == DatasetConfig.v2()
    raw = (V2_ROOT / MANIFEST).read_bytes()
    assert "d0_strata" not in json.loads(raw)["config"] and Manifest.from_bytes(raw).to_bytes() == raw
    assert len(v2.verify()) == 4 * 400 + 2


@pytest.mark.parametrize("group", ["val_seen", "val_unseen"])
def test_the_v2_layout_draws_the_embedded_v2_episodes_and_low_sketches(group):
    embedded = Dataset(V2_ROOT)
    config = DatasetConfig.v2()
    for index in range(3):
        episode, sketches = make_episode(config, group, index)
        shipped = embedded.split(f"{group}_low").episodes[index]
        stored = shipped.to_dict()
        assert {**episode.to_dict(), "info": {}} == {**stored, "split": group, "info": {}}
        for style, sketch in sketches.items():
            if style != "low":  # sketch pipeline 2 draws high sketches its own way; v2's are shipped as drawn
                continue
            rel = f"sketches/{group}_{style}/{index:05d}.png"
            assert hashlib.sha256(_sketch_payload(sketch)["png"]).hexdigest() == embedded.manifest.files[rel], rel


def test_a_v2_layout_build_is_a_v2_dataset(tmp_path, capsys):
    out = tmp_path / "v2"
    assert main(["dataset", "build", "--layout", "v2", "--scenes", "3", "--val-episodes", "2", "--out", str(out)]) == 0
    built = Dataset(out)
    assert built.version == "sor-procedural-v2" and built.manifest.config.d0_strata is None
    assert built.manifest.config == DatasetConfig.with_scene_count(3, "v2", val_episodes=2)
    raw = (out / MANIFEST).read_bytes()
    assert "d0_strata" not in json.loads(raw)["config"] and Manifest.from_bytes(raw).to_bytes() == raw
    assert built.verify()
    config = built.manifest.config
    for group in ("val_seen", "val_unseen"):  # the old rule: episode i in the group's scene i mod n, unstratified
        for i, episode in enumerate(built.split(f"{group}_low").episodes):
            assert episode.scene_seed == config.scene_seed(group, i)
    assert "sor-procedural-v2" in capsys.readouterr().out


def test_on_demand_train_episodes_are_the_same_in_v2_and_v3():
    """v3 changes the val draws only: train episode i of the same seen scenes is v2's, the embedded dataset's."""
    embedded = Dataset(V2_ROOT)
    for i in (0, 61):
        episode = generate_episode(DatasetConfig(), "train", i)
        assert episode == generate_episode(DatasetConfig.v2(), "train", i)
        assert episode.to_dict() == embedded.train_episode(i).to_dict()


@pytest.mark.parametrize("group", ["val_seen", "val_unseen"])
def test_the_embedded_default_is_a_v3_build_of_the_default_config(group):
    """sor-procedural-v3 ships as ``dataset build`` makes it: its config is ``DatasetConfig()``, and the sketch
    pipeline redraws its first episodes' sketches in both styles byte for byte."""
    from skena_bench.scenes.procedural import cached_apartment
    from skena_bench.sketch import draw_sketch, stages

    embedded = Dataset()
    assert embedded.root == EMBEDDED_ROOT and embedded.version == "sor-procedural-v3"
    config = embedded.manifest.config
    assert config == DatasetConfig() and embedded.manifest.task_version == "2"
    for index in range(2):
        for style in ("low", "high"):
            episode = embedded.split(f"{group}_{style}").episodes[index]
            scene = cached_apartment(episode.scene_seed)
            sketch = draw_sketch(
                scene, episode, style, config.seed, config.sketch, stages(scene, episode, config.sketch)
            )
            rel = f"sketches/{group}_{style}/{index:05d}.png"
            assert hashlib.sha256(_sketch_payload(sketch)["png"]).hexdigest() == embedded.manifest.files[rel], rel


def test_the_embedded_default_matches_seen_and_unseen():
    """Issue 26's targets on the shipped data: at least 30 unseen scenes and 60 seen, 400 episodes a split, and
    the two groups' d0 indistinguishable (two-sample KS p > 0.2)."""
    from scipy.stats import ks_2samp

    embedded = Dataset()
    seen, unseen = (embedded.split(f"val_{g}_low").episodes for g in ("seen", "unseen"))
    assert len(seen) == len(unseen) == 400
    assert len({e.scene_id for e in seen}) >= 60 and len({e.scene_id for e in unseen}) >= 30
    assert ks_2samp([e.geodesic_distance for e in seen], [e.geodesic_distance for e in unseen]).pvalue > 0.2
    for g in ("seen", "unseen"):  # low and high are the same episodes, in the same order
        low, high = (embedded.split(f"val_{g}_{s}").episodes for s in ("low", "high"))
        fields = ("episode_id", "scene_id", "start_position", "start_heading", "goal_position", "geodesic_distance")
        assert [[getattr(e, f) for f in fields] for e in low] == [[getattr(e, f) for f in fields] for e in high]
