"""The command line: the main job writes its JSON; errors exit 2 with a message."""

import json

import pytest

from skena_bench import bench
from skena_bench.bench import format_report
from skena_bench.cli import main
from tests.conftest import user_drawing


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
    assert data["task"]["config"]["forward_step"] == 0.25 and data["task"]["version"] == "2"
    assert data["dataset"]["version"] == "sor-procedural-v3" and data["split"] == "val_unseen_high"


def bench_report() -> dict:
    """What ``run_benchmark`` returns, with round numbers."""
    return {
        "skena_bench_version": "0.1.0",
        "machine": {"cpu": "Test CPU", "cores": 2, "python": "3.11.9"},
        "rows": [
            {"resolution": 64, "renderer": "tiny", "steps": 300, "env_steps_per_s": 400.0, "raw_render_fps": 500.0,
             "env_overhead": 0.25},
            {"resolution": 64, "renderer": "fast", "steps": 300, "env_steps_per_s": 1250.0,
             "raw_render_fps": 1000.0, "env_overhead": -0.2},
        ],
        "workers": [
            {"workers": 1, "episodes": 400, "seconds": 20.0, "episodes_per_min": 1200.0},
            {"workers": 2, "episodes": 400, "seconds": 12.5, "episodes_per_min": 1920.0},
        ],
        "memory": [
            {"renderer": "tiny", "after_imports_mb": 180.2, "one_env_mb": 260.3, "two_envs_mb": 300.7,
             "per_extra_env_mb": 40.4},
        ],
        "agreement": {"scenes": 20, "poses": 500, "resolution": 128, "pixels_within_3cm_mean": 0.9987,
                      "pixels_within_3cm_worst_pose": 0.9712, "median_abs_diff_m": 0.000123, "max_abs_diff_m": 0.412},
    }  # fmt: skip


def test_bench_report_renders_every_number():
    assert format_report(bench_report()).splitlines() == [
        "machine: Test CPU, 2 cores, Python 3.11.9",
        "",
        "| renderer | resolution | env steps/s (one process) | raw render frames/s | env overhead |",
        "|---|---|---|---|---|",
        "| tiny | 64x64 | 400 | 500 | +25.0 % |",
        "| fast | 64x64 | 1250 | 1000 | -20.0 % |",
        "",
        "| runner workers | episodes | wall time (s) | episodes/min | speed-up |",
        "|---|---|---|---|---|",
        "| 1 | 400 | 20.0 | 1200 | 1.00x |",
        "| 2 | 400 | 12.5 | 1920 | 1.60x |",
        "",
        "| renderer | process after imports (MB) | with one env (MB) | each further env (MB) |",
        "|---|---|---|---|",
        "| tiny | 180 | 260 | 40 |",
        "",
        "fast vs tiny depth on 500 random poses in 20 procedural scenes (128x128): 99.87 % of pixels within 3 cm "
        "(worst pose 97.12 %), median |difference| 0.123 mm, max 41.2 cm",
    ]


def test_bench_report_shows_the_reset_timings():
    resets = {"renderer": "fast", "resolution": 128, "episodes": 60, "val_seen_low_reset_ms": 12.5,
              "train_reset_ms": 20.25, "train_steps_per_s": 1500.0, "train_sketch_replacements": 2}  # fmt: skip
    text = format_report({**bench_report(), "resets": resets})
    assert (
        "| val_seen_low | 12.5 |" in text
        and "| train (on demand, after the first visit to each scene) | 20.2 |" in text
    )
    assert "train, 56-step episodes, resets included: 1500 env steps/s (2 train episodes replaced" in text


def test_bench_report_leaves_out_what_was_skipped():
    text = format_report({**bench_report(), "workers": [], "agreement": None})
    assert "runner workers" not in text and "fast vs tiny" not in text
    assert "| tiny | 64x64 | 400 | 500 | +25.0 % |" in text and "| tiny | 180 | 260 | 40 |" in text


def test_bench_command_passes_its_options_and_writes_the_report(tmp_path, capsys, monkeypatch):
    calls = []
    monkeypatch.setattr(bench, "run_benchmark", lambda **kwargs: calls.append(kwargs) or bench_report())
    out = tmp_path / "bench.json"
    args = ["bench", "--resolutions", "32", "64", "--steps", "10", "--renderers", "fast", "--worker-episodes", "0",
            "--agreement-scenes", "0", "--reset-episodes", "5", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert calls == [{"resolutions": (32, 64), "steps": 10, "seed": 0, "renderers": ("fast",), "worker_episodes": 0,
                      "agreement_scenes": 0, "reset_episodes": 5, "mesh_triangles": None}]  # fmt: skip
    assert format_report(bench_report()) in capsys.readouterr().out
    assert json.loads(out.read_text()) == bench_report()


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


def test_ctrl_c_is_said_without_error_and_exits_130(monkeypatch, capsys):
    import skena_bench.cli as cli
    from skena_bench.errors import RunInterrupted

    def interrupted(args):
        raise RunInterrupted("interrupted; 3 finished episodes are kept in r.json.partial.jsonl; rerun with --resume")

    def pressed(args):
        raise KeyboardInterrupt

    for func in (interrupted, pressed):
        monkeypatch.setattr(cli, "_validate", func)
        assert cli.main(["validate", "x.json"]) == 130
        err = capsys.readouterr().err
        assert err.startswith("skena-bench validate: interrupted") and "error" not in err and "Traceback" not in err
