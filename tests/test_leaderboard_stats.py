"""The leaderboard's intervals (a bootstrap over scenes) and its paired comparisons, in the CSV, Markdown and HTML.

Complete runs of the embedded sor-procedural-v2's val_unseen splits (400 episodes from 11 scenes: few scenes, so the
scene bootstrap is much wider than a per-episode interval) are made here from hand-made records
(``tests.test_results.played``), each agent's outcomes a rule of the episode: ``strong`` succeeds in 4 of 5
episodes on the low sketches and 2 of 5 on the high ones, ``twin-a`` and ``twin-b`` hold the same records, ``scened``
succeeds in every episode of two scenes and in no other, the oracle everywhere; ``strong`` also has a sketch-shuffle
control on the low split that succeeds in 1 of 10.
"""

import copy
import csv
from collections.abc import Callable

import pytest

from skena_bench.dataset.store import Dataset
from skena_bench.eval.leaderboard import COMPARISON_COLUMNS, METRICS, KnownDatasets, write_leaderboard
from skena_bench.metrics import mean_ci
from tests.conftest import write
from tests.test_results import embedded_block, played, results_file

LOW, HIGH = "val_unseen_low", "val_unseen_high"
SCENES_THAT_SUCCEED = {"proc-1000000", "proc-1000001"}
DATA = "sor-procedural-v2"
"""The embedded dataset of task v1's table, reached by its name."""


def run(split: str, succeeds: Callable[[int, object], bool], name: str, shuffled: bool = False, **agent) -> dict:
    """A complete run of ``split`` of ``DATA``: episode i succeeds when ``succeeds(i, episode)``."""
    dataset = Dataset(DATA)
    episodes = dataset.split(split).episodes
    records = [
        played(i, e, "success" if succeeds(i, e) else ("near", "lost")[i % 2], DATA) for i, e in enumerate(episodes)
    ]
    if shuffled:  # as the runner records a sketch-shuffle control: each episode shown another episode's sketch
        sketches = KnownDatasets().facts(dataset.hash, split).shuffled_sketches
        for record in records:
            record["sketch_sha256"] = sketches[record["index"]]
    block = embedded_block(dataset, split_hash=dataset.check_split(split).split_hash, split_episodes=len(episodes))
    data = results_file(records, block, name=name, **agent)
    data["split"] = split
    data["run"]["sketch_shuffle"] = shuffled
    return data


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(leaderboard.csv rows, comparisons.csv rows, Markdown, HTML) of the runs of the module docstring."""
    root = tmp_path_factory.mktemp("board")
    rules = {
        "strong": {LOW: lambda i, e: i % 5 != 0, HIGH: lambda i, e: i % 5 != 0 and i % 2 == 0},
        "twin-a": {LOW: lambda i, e: i % 3 == 0, HIGH: lambda i, e: i % 3 == 0},
        "scened": {LOW: lambda i, e: e.scene_id in SCENES_THAT_SUCCEED, HIGH: lambda i, e: False},
    }
    for name, by_split in rules.items():
        for split, succeeds in by_split.items():
            write(root / "runs", f"{name}_{split}.json", run(split, succeeds, name))
    for split in (LOW, HIGH):
        twin = copy.deepcopy(run(split, rules["twin-a"][split], "twin-b"))  # the same records as twin-a
        write(root / "runs", f"twin-b_{split}.json", twin)
        write(root / "runs", f"oracle_{split}.json", run(split, lambda i, e: True, "oracle", privileged=True,
                                                         distribution="skena-bench"))  # fmt: skip
    write(root / "runs", "strong_control.json", run(LOW, lambda i, e: i % 10 == 0, "strong", shuffled=True))
    write_leaderboard([root / "runs"], root / "lb", html_page=True)
    board = list(csv.DictReader((root / "lb" / "leaderboard.csv").open(newline="")))
    compared = list(csv.DictReader((root / "lb" / "comparisons.csv").open(newline="")))
    return board, compared, (root / "lb" / "leaderboard.md").read_text(), (root / "lb" / "leaderboard.html").read_text()


def pair(compared: list[dict], kind: str, split: str, a: str, b: str, metric: str = "SR") -> dict:
    """The one row of ``comparisons.csv`` comparing ``a`` with ``b`` on ``split`` and ``metric``."""
    wanted = (kind, split, a, b, metric)
    [found] = [r for r in compared if (r["comparison"], r["split"], r["a"], r["b"], r["metric"]) == wanted]
    return found


def test_the_csv_carries_scene_bootstrap_intervals_wider_than_per_episode_ones(built):
    board, _, _, _ = built
    header = list(board[0])
    for split in (LOW, HIGH):
        for _, metric in METRICS:
            assert {f"{split} {metric}", f"{split} {metric} lo", f"{split} {metric} hi"} <= set(header)
    scened = next(row for row in board if row["agent"] == "scened")
    low, mean, high = (float(scened[f"{LOW} SR{end}"]) for end in (" lo", "", " hi"))
    assert low < mean < high
    episodes = Dataset(DATA).split(LOW).episodes
    per_episode = mean_ci([100.0 * (e.scene_id in SCENES_THAT_SUCCEED) for e in episodes])["ci95"]
    assert mean == pytest.approx(100.0 * 74 / 400) and high - low > 3 * (2 * per_episode)  # 2 of 11 scenes succeed
    twin = next(row for row in board if row["agent"] == "twin-a")
    assert float(twin[f"{LOW} DTG lo"]) < float(twin[f"{LOW} DTG"]) < float(twin[f"{LOW} DTG hi"])  # metres


def test_a_clearly_better_agent_is_significant_and_identical_records_are_not(built):
    _, compared, _, _ = built
    assert list(compared[0]) == COMPARISON_COLUMNS
    better = pair(compared, "adjacent ranks", LOW, "strong 1", "twin-a 1")
    assert (better["a rank"], better["b rank"]) == ("2", "3")  # the oracle is ranked first, but not in the chain
    assert float(better["difference"]) == pytest.approx(80.0 - 33.5) and better["significant"] == "True"
    assert 0 < float(better["low"]) < float(better["difference"]) < float(better["high"])
    assert better["episodes"] == "400" and better["scenes"] == "11"
    for metric in ("SR", "SPL"):
        same = pair(compared, "adjacent ranks", LOW, "twin-a 1", "twin-b 1", metric)
        assert (float(same["difference"]), float(same["low"]), float(same["high"])) == (0.0, 0.0, 0.0)
        assert same["significant"] == "False"
    assert not [r for r in compared if r["comparison"] == "adjacent ranks" and "oracle 1 †" in (r["a"], r["b"])]


def test_low_minus_high_and_agent_minus_control(built):
    _, compared, _, _ = built
    gap = pair(compared, "low minus high", f"{LOW} - {HIGH}", "strong 1", "strong 1")
    assert float(gap["difference"]) == pytest.approx(80.0 - 40.0) and gap["significant"] == "True"
    flat = pair(compared, "low minus high", f"{LOW} - {HIGH}", "twin-a 1", "twin-a 1")
    assert float(flat["difference"]) == 0.0 and flat["significant"] == "False"
    assert pair(compared, "low minus high", f"{LOW} - {HIGH}", "oracle 1 †", "oracle 1 †")["significant"] == "False"
    control = pair(compared, "agent minus control", LOW, "strong 1", "strong 1 [sketch-shuffle]")
    assert float(control["difference"]) == pytest.approx(80.0 - 10.0) and control["significant"] == "True"
    assert {r["split"] for r in compared if r["comparison"] == "agent minus control"} == {LOW}  # no high control


def test_the_comparisons_are_in_the_markdown_and_the_html(built):
    _, _, md, page = built
    section = md.split("Comparisons, paired by episode, with 95 % intervals of a bootstrap over scenes:")[1]
    assert "| comparison | split | a | b | SR a - b | SPL a - b | episodes |" in section
    assert "| adjacent ranks | val\\_unseen\\_low | strong 1 | twin-a 1 | +46.5 \\[" in section
    assert "| adjacent ranks | val\\_unseen\\_low | twin-a 1 | twin-b 1 | +0.0 \\[+0.0, +0.0\\] | +0.0" in section
    assert "| agent minus control | val\\_unseen\\_low | strong 1 | strong 1 \\[sketch-shuffle\\] | +70.0" in section
    assert "significant when the interval excludes zero" in section and "bootstrap over scenes" in md
    html_section = page.split("<h3>Comparisons, paired by episode</h3>")[1].split("</table>")[0]
    assert html_section.lstrip().startswith('<table class="sortable comparisons">')
    assert ">strong 1</td>" in html_section and ">twin-a 1</td>" in html_section and " significant</td>" in html_section
    assert "Intervals: each number's 95 % interval, a bootstrap over scenes" in page
    assert page.index('<table class="sortable">') < page.index("sortable comparisons")  # the board comes first
