"""The command line: the main job writes its JSON; errors exit 2 with a message."""

import json

from skena_bench.cli import main


def test_rollout_writes_metrics_json(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["rollout", "--episodes", "2", "--resolution", "32", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "SR" in text and "SPL" in text and "DTG" in text
    data = json.loads(out.read_text())
    assert data["aggregates"]["episodes"] == 2 and len(data["episodes"]) == 2
    assert data["aggregates"]["success"]["mean"] == 100.0
    assert data["task"]["forward_step"] == 0.25 and data["task_version"] == "1"


def test_bench_prints_the_table(capsys):
    assert main(["bench", "--resolutions", "32", "--steps", "10"]) == 0
    assert "env steps/s" in capsys.readouterr().out


def test_bad_input_exits_2_with_a_message(capsys):
    assert main(["rollout", "--episodes", "1", "--resolution", "8"]) == 2
    assert "32..640" in capsys.readouterr().err
