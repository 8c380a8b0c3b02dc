"""The command line: the main job writes its JSON; errors exit 2 with a message."""

import json

import pytest

from skena_bench.cli import main


def test_eval_prints_metrics_and_writes_json(tmp_path, capsys):
    out = tmp_path / "demo.json"
    args = ["eval", "--agent", "oracle", "--split", "val_unseen_high", "--episodes", "2", "--resolution", "32",
            "--out", str(out), "--quiet"]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "SR" in text and "SPL" in text and "DTG" in text and "(privileged)" in text
    data = json.loads(out.read_text())
    assert data["aggregates"]["episodes"] == 2 and len(data["episodes"]) == 2
    assert data["aggregates"]["success"]["mean"] == 100.0
    assert data["task"]["config"]["forward_step"] == 0.25 and data["task"]["version"] == "1"
    assert data["dataset"]["version"] == "sor-procedural-v2" and data["split"] == "val_unseen_high"


def test_bench_prints_the_table(capsys):
    assert (
        main(["bench", "--resolutions", "32", "--steps", "10", "--worker-episodes", "2", "--agreement-scenes", "1"])
        == 0
    )
    assert "env steps/s" in capsys.readouterr().out


def test_bad_input_exits_2_with_a_message(tmp_path, capsys):
    args = [
        "eval",
        "--agent",
        "random",
        "--split",
        "val_seen_low",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "x.json"),
    ]
    assert main([*args, "--resolution", "8"]) == 2
    assert "32..640" in capsys.readouterr().err
    assert main(["eval", "--agent", "randon", "--split", "val_seen_low"]) == 2
    assert "Did you mean 'random'" in capsys.readouterr().err
    assert main(["eval", "--agent", "random", "--split", "val_unseen"]) == 2
    assert "unknown split 'val_unseen'" in capsys.readouterr().err


def test_dataset_commands_on_a_tiny_build(tmp_path, capsys):
    data = tmp_path / "tiny"
    assert main(["dataset", "build", "--out", str(data), "--scenes", "3", "--val-episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "val_unseen_high" in out and "generated on demand" in out
    assert main(["dataset", "verify", "--data", str(data)]) == 0
    assert "match their sha256" in capsys.readouterr().out
    assert main(["dataset", "stats", "--data", str(data), "--figure", str(tmp_path / "stats.png")]) == 0
    assert "| val_seen_low | 2 |" in capsys.readouterr().out and (tmp_path / "stats.png").stat().st_size > 0
    fig = tmp_path / "fig.png"
    assert (
        main(["sketch", "show", "--data", str(data), "--split", "val_seen_high", "--episode", "1", "--out", str(fig)])
        == 0
    )
    assert fig.stat().st_size > 10_000
    assert main(["sketch", "show", "--data", str(data), "--split", "val_seen_high", "--episode", "nope"]) == 2
    assert "no episode 'nope'" in capsys.readouterr().err
    (data / "sketches" / "val_seen_low" / "00000.png").write_bytes(b"not a png")
    assert main(["dataset", "verify", "--data", str(data)]) == 2
    assert "val_seen_low/00000.png" in capsys.readouterr().err


def test_ls_splits_on_the_embedded_dataset(capsys):
    assert main(["ls", "splits"]) == 0
    out = capsys.readouterr().out
    for name in ("train", "val_seen_low", "val_seen_high", "val_unseen_low", "val_unseen_high"):
        assert name in out
    assert "400" in out and "54000" in out


def test_sketch_import_via_cli(tmp_path, capsys):
    import cv2

    from tests.test_sketch import user_drawing

    img = tmp_path / "drawing.png"
    cv2.imwrite(str(img), cv2.cvtColor(user_drawing(), cv2.COLOR_RGB2BGR))
    store = tmp_path / "store"
    args = ["sketch", "import", "--split", "val_seen_high", "--episode", "0", str(img), "--store", str(store)]
    assert main(args) == 0
    assert "stored the sketch for val_seen-00000" in capsys.readouterr().out
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(split="val_seen_high", resolution=32, user_sketches=str(store))
    obs, _ = env.reset()
    assert obs["sketch_start"] == pytest.approx([80 / 400, (220 + 50) / 400], abs=0.01)  # padded to a square
