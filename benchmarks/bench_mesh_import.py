"""The mesh importer against its targets, on models made from procedural apartments whose box scenes are known.

    python benchmarks/bench_mesh_import.py [--seeds 0 1 2 3 4 5 6 7] [--out docs/mesh_import.json]

Each apartment (``generate_apartment(seed)``) is exported as a mesh in every way a real model comes that this
project knows of, imported back with ``scenes import``'s code, and compared with its box scene:

- ``slab``: walls and furniture as closed boxes over a floor slab (a box), y up, ``.glb``;
- ``quad``, ``fan``, ``strip``, ``duplicated``: the floor as a surface of triangles cut so (``FLOOR_STYLES``), z up;
- ``ceiling``: with a ceiling slab above the walls, y up;
- ``centimetres``: the slab model in centimetres, imported with ``--scale 0.01``.

Per model: the navigable IoU against the box scene (target >= 0.98), and the navigable area the env's grid gives
over the free floor shrunk by the agent's radius, both as the import report gives them (target: within 10 %). The
table (min IoU and the ratio's range per way) goes to stdout, the rows to ``--out``.

``--dataset-episodes N`` then imports one model per seed, each made another way (all but ``slab``, in turn), with
``skena-bench scenes import``, builds a dataset on them with ``dataset build --scene-dir`` (N val episodes a split)
and plays the oracle on every val split (target: it solves at least 95 %). ``--agents oracle sketchnav`` plays
those agents instead (the JSON's ``agents`` holds each one's SR per split; ``oracle`` keeps the oracle's), and
``--dataset-only`` skips the IoU rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skena_bench.scenes import generate_apartment  # noqa: E402
from skena_bench.scenes.grid import navigability_grid  # noqa: E402
from skena_bench.scenes.import_config import ImportOptions  # noqa: E402
from skena_bench.scenes.import_report import StoreyReport  # noqa: E402
from skena_bench.scenes.meshes import FLOOR_STYLES, export_scene, scene_trimesh  # noqa: E402
from skena_bench.scenes.scene_import import import_mesh  # noqa: E402
from tests.test_scene_import import iou  # noqa: E402

WAYS = ("slab", *FLOOR_STYLES, "ceiling", "centimetres")


def export(scene, way: str, folder: Path) -> tuple[Path, ImportOptions]:
    """The model of ``scene`` made ``way``, and the options a user would import it with."""
    if way == "slab":
        return export_scene(scene, folder / "slab.glb", up="y"), ImportOptions()
    if way == "ceiling":
        return export_scene(scene, folder / "ceiling.glb", up="y", ceiling=True), ImportOptions()
    if way == "centimetres":
        mesh = scene_trimesh(scene)
        mesh.apply_scale(100.0)
        mesh.export(folder / "cm.obj")
        return folder / "cm.obj", ImportOptions(up="z", scale=0.01)
    scene_trimesh(scene, floor=way).export(folder / f"{way}.obj")
    return folder / f"{way}.obj", ImportOptions(up="z")


def oracle_on_imports(seeds: list[int], episodes: int, agents: tuple[str, ...] = ("oracle",)) -> dict:
    """Import a model per seed (ways in turn), build a dataset on them, play ``agents`` on each val split: their SR
    (the oracle's under ``sr``, every agent's under ``agents``)."""
    from skena_bench.cli import main as cli
    from skena_bench.dataset.splits import VAL_SPLITS

    ways = [w for w in WAYS if w != "slab"]
    out: dict = {"models": {}, "sr": {}, "agents": {a: {} for a in agents}}
    with tempfile.TemporaryDirectory() as tmp:
        models = Path(tmp) / "models"
        models.mkdir()
        for i, seed in enumerate(seeds):
            folder = models / f"{seed}"
            folder.mkdir()
            path, options = export(generate_apartment(seed), ways[i % len(ways)], folder)
            named = models / f"flat{seed:02d}{path.suffix}"
            path.rename(named)
            out["models"][named.name] = ways[i % len(ways)]
            flags = ["--up", options.up] + (["--scale", str(options.scale)] if options.scale != 1.0 else [])
            assert cli(["scenes", "import", str(named), "--out", str(Path(tmp) / "scenes"), *flags]) == 0
        data = Path(tmp) / "data"
        assert cli(["dataset", "build", "--scene-dir", str(Path(tmp) / "scenes"), "--out", str(data),
                    "--val-episodes", str(episodes)]) == 0  # fmt: skip
        for agent in agents:
            for split in VAL_SPLITS:
                result = Path(tmp) / f"{agent}_{split}.json"
                assert cli(["eval", "--agent", agent, "--split", split, "--data", str(data), "--out", str(result),
                            "--quiet"]) == 0  # fmt: skip
                out["agents"][agent][split] = json.loads(result.read_text())["aggregates"]["success"]["mean"]
                if agent == "oracle":
                    out["sr"][split] = out["agents"][agent][split]
            print(f"{agent} SR on the imported dataset:", out["agents"][agent], flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(8)))
    parser.add_argument("--out", default=str(ROOT / "docs" / "mesh_import.json"))
    parser.add_argument("--dataset-episodes", type=int, default=0, help="build and play the oracle (see above)")
    parser.add_argument("--agents", nargs="+", default=["oracle"], help="agents played on that dataset")
    parser.add_argument("--dataset-only", action="store_true", help="skip the IoU rows")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in [] if args.dataset_only else args.seeds:
            scene = generate_apartment(seed)
            truth = navigability_grid(scene)
            for way in WAYS:
                folder = Path(tmp) / f"{seed}-{way}"
                folder.mkdir()
                path, options = export(scene, way, folder)
                reports: list[StoreyReport] = []
                start = time.perf_counter()
                scenes, _ = import_mesh(path, options, reports)
                seconds = time.perf_counter() - start
                [imported], [report] = scenes, reports
                rows.append({"seed": seed, "way": way, "iou": round(iou(truth, navigability_grid(imported)), 4),
                             "navigable_m2": round(report.navigable_area, 2),
                             "shrunk_free_floor_m2": round(report.shrunk_area, 2),
                             "ratio": round(report.navigable_area / report.shrunk_area, 4),
                             "islands": len(report.regions) - 1, "seconds": round(seconds, 2)})  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
    print(f"\n{len(args.seeds)} apartments (seeds {args.seeds}); targets IoU >= 0.98, ratio 0.9-1.1")
    print(f"{'way':<12} {'min IoU':>8} {'ratio min':>9} {'ratio max':>9} {'s/import':>8}")
    for way in WAYS if rows else []:
        mine = [r for r in rows if r["way"] == way]
        ratios = [r["ratio"] for r in mine]
        print(f"{way:<12} {min(r['iou'] for r in mine):>8.4f} {min(ratios):>9.3f} {max(ratios):>9.3f} "
              f"{np.mean([r['seconds'] for r in mine]):>8.2f}")  # fmt: skip
    oracle = oracle_on_imports(args.seeds, args.dataset_episodes, tuple(args.agents)) if args.dataset_episodes else None
    command = "python benchmarks/bench_mesh_import.py " + " ".join(sys.argv[1:] if argv is None else argv)
    Path(args.out).write_text(json.dumps({"command": command.strip(),
                                          "rows": rows, "oracle": oracle}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
