"""The ``skena-bench`` command line: thin wrappers over typed functions."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from collections.abc import Sequence

from skena_bench.errors import InvalidArgument, RunInterrupted, UserError
from skena_bench.metrics import format_table
from skena_bench.options import add_dataclass_options, from_options
from skena_bench.sim.renderer import RENDERER_NAMES, renderer_help

EXAMPLES = {
    "eval": "example: skena-bench eval --agent oracle --split val_unseen_high --episodes 20 --workers 2 "
    "(on a Ray cluster: --backend ray --address auto --workers 64)",
    "validate": "example: skena-bench validate results/oracle_val_unseen_high.json",
    "leaderboard": "example: skena-bench leaderboard leaderboard/results my-results/ --out runs/leaderboard --html "
    "(the committed board is rebuilt with --out leaderboard)",
    "ls agents": "example: skena-bench ls agents",
    "bench": "example: skena-bench bench --steps 300 --renderers tiny fast",
    "dataset build": "example: skena-bench dataset build --out my-sor --scenes 90 --train-episodes 1000 --workers 2 "
    "(on a Ray cluster: --backend ray --address auto)",
    "dataset stats": "example: skena-bench dataset stats --figure stats.png",
    "dataset verify": "example: skena-bench dataset verify --data my-sor --deep",
    "ls splits": "example: skena-bench ls splits",
    "sketch show": "example: skena-bench sketch show --split val_unseen_high --episode 7 --out fig.png",
    "sketch import": "example: skena-bench sketch import --split val_seen_high --episode val_seen-00003 drawing.png",
    "demos collect": "example: skena-bench demos collect --split train --episodes 2000 --workers 2 --out demos/train",
    "demos verify": "example: skena-bench demos verify demos/train",
    "play": "example: skena-bench play --split val_unseen_high --episodes 5 --out human.json",
    "draw": "example: skena-bench draw --split val_unseen_high --episode 3 --store human-sketches [--from-views]",
    "scenes import": "example: skena-bench scenes import mp3d/17DRP5sb8fy/17DRP5sb8fy.glb --out my-scenes "
    "(an .obj in centimetres, z up: --up z --scale 0.01)",
}


def _bench(args: argparse.Namespace) -> int:
    from skena_bench.bench import format_report, run_benchmark

    report = run_benchmark(
        resolutions=tuple(args.resolutions),
        steps=args.steps,
        seed=args.seed,
        renderers=tuple(args.renderers),
        worker_episodes=args.worker_episodes,
        agreement_scenes=args.agreement_scenes,
        reset_episodes=args.reset_episodes,
        mesh_triangles=args.mesh_scene,
    )
    print(format_report(report))
    if args.out:
        from pathlib import Path

        from skena_bench.eval.runner import write_json_atomic

        print(f"wrote {write_json_atomic(report, Path(args.out))}")
    return 0


def _dataset_build(args: argparse.Namespace) -> int:
    from skena_bench.dataset.build import SceneSkipped, build_dataset
    from skena_bench.dataset.generate import DatasetConfig
    from skena_bench.dataset.manifest import DATASET_NAME

    extra = {"seed": args.seed, "val_episodes": args.val_episodes}
    if args.scene_dir:
        from skena_bench.dataset.scene_sources import imported_scene_files

        if args.scenes is not None:
            raise InvalidArgument("--scenes counts procedural scenes; with --scene-dir every imported scene is used")
        config = DatasetConfig.imported(len(imported_scene_files(args.scene_dir)), args.layout, **extra)
    elif args.scenes is not None:
        config = DatasetConfig.with_scene_count(args.scenes, args.layout, **extra)
    else:
        config = DatasetConfig(**extra) if args.layout == "v3" else DatasetConfig.v2(**extra)
    with warnings.catch_warnings():  # a skipped scene is a note for the user, printed as the build skips it
        shown = warnings.showwarning

        def note(message: Warning | str, category: type[Warning], *rest: object) -> None:
            if issubclass(category, SceneSkipped):
                print(f"skena-bench dataset build: note: {message}", file=sys.stderr, flush=True)
            else:
                shown(message, category, *rest)

        warnings.simplefilter("always", SceneSkipped)
        warnings.showwarning = note
        manifest = build_dataset(
            args.out or f"{DATASET_NAME}-v{config.dataset_version}",
            config,
            materialise_train=args.train_episodes,
            workers=args.workers,
            overwrite=args.overwrite,
            backend=args.backend,
            address=args.address,
            scene_dir=args.scene_dir,
        )
    print(f"wrote {manifest}")
    from skena_bench.core import sha256_file
    from skena_bench.dataset.store import EMBEDDED_DIR

    if manifest.parent.resolve().parent == EMBEDDED_DIR:
        print(f"this is an embedded dataset: set its EMBEDDED_MANIFESTS_SHA256 in skena_bench/dataset/store.py to "
              f"{sha256_file(manifest)} so `dataset verify` accepts it")  # fmt: skip
    return _print_splits(manifest.parent)


def _dataset_stats(args: argparse.Namespace) -> int:
    from skena_bench.dataset.stats import dataset_stats, format_stats, stats_figure
    from skena_bench.dataset.store import Dataset

    dataset = Dataset(args.data)
    print(format_stats(dataset_stats(dataset)))
    if args.figure:
        print(f"wrote {stats_figure(dataset, args.figure)}")
    return 0


def _dataset_verify(args: argparse.Namespace) -> int:
    from skena_bench.dataset.store import Dataset

    dataset = Dataset(args.data)
    checked = dataset.verify(deep=args.deep, progress=args.deep)
    print(f"{dataset.version} at {dataset.root}: {len(checked)} files match their sha256; dataset hash {dataset.hash}")
    if args.deep:
        print(f"{len(dataset.stored_episodes())} stored episodes keep every episode rule and the expert solves each")
    return 0


def _print_splits(data) -> int:
    from skena_bench.dataset.store import Dataset

    dataset = Dataset(data)
    print(f"{dataset.version} at {dataset.root}")
    print(f"{'split':<17} {'episodes':>9}  {'scenes':>6}  style")
    for name in dataset.split_names():
        e = dataset.manifest.splits[name]
        note = "" if name != "train" or e.materialised else " (generated on demand)"
        print(f"{name:<17} {e.episodes:>9}  {e.scenes:>6}  {e.style}{note}")
    return 0


def _ls(args: argparse.Namespace) -> int:
    if args.what == "splits":
        return _print_splits(args.data)
    from skena_bench.agents import is_privileged, registered_agents

    print(f"{'agent':<16} {'privileged':<10}  target")
    for name, target in registered_agents().items():
        print(f"{name:<16} {'yes' if is_privileged(name) else 'no':<10}  {target}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from skena_bench.eval.runner import EvalConfig, run_eval

    config = from_options(EvalConfig, args)
    results, path = run_eval(config, progress=not args.quiet)
    agent = results["agent"]
    print(f"\n{agent['name']} {agent['version']}{' (privileged)' if agent['privileged'] else ''} on {results['split']}"
          f"  [{results['dataset']['version']}, task v{results['task']['version']}, seed {config.seed}]")  # fmt: skip
    if config.sketch_shuffle:
        print("sketch-shuffle control: every episode was shown another episode's sketch; not the agent's result")
    print(format_table(results["aggregates"]))
    print(f"wrote {path}")
    errors = results["aggregates"]["errors"]
    if errors:
        print(f"{errors} episode(s) ended in an agent error; see 'error' in the results file", file=sys.stderr)
        return 3
    return 0


def _validate(args: argparse.Namespace) -> int:
    from skena_bench.eval.schema import load_results

    r = load_results(args.file)
    print(f"{args.file}: valid (schema_version {r['schema_version']}, {r['aggregates']['episodes']} episodes)")
    return 0


def _leaderboard(args: argparse.Namespace) -> int:
    from skena_bench.eval.leaderboard import COMPARISONS_CSV, write_leaderboard

    if args.reproduce < 0:
        raise InvalidArgument(f"--reproduce {args.reproduce}: give a number of episodes, 0 or more (0: no replay)")

    try:
        with warnings.catch_warnings(record=True) as notes:  # a skipped file is a note for the user, not a warning
            warnings.simplefilter("always")
            csv, md, board = write_leaderboard(args.paths, args.out, html_page=args.html, data_dirs=args.data or (),
                                               reproduce=args.reproduce)  # fmt: skip
    except OSError as exc:  # a missing input or an unwritable --out
        raise UserError(f"{exc.filename or args.out}: {exc.strerror or exc}") from None
    for note in notes:
        print(f"skena-bench leaderboard: note: {note.message}", file=sys.stderr)
    print(md.read_text())
    page = f" and {md.with_suffix('.html')}" if args.html else ""
    print(f"wrote {csv}, {csv.with_name(COMPARISONS_CSV)}, {md}{page} ({len(board)} rows)")
    return 0


def _find_episode(data, split: str, episode: str):
    from skena_bench.dataset.store import Dataset

    dataset = Dataset(data)
    view = dataset.split(split)
    return dataset, view.episodes[view.index_of(episode)]


def _sketch_show(args: argparse.Namespace) -> int:
    from skena_bench.sketch.figure import pipeline_figure

    dataset, episode = _find_episode(args.data, args.split, args.episode)
    seed = dataset.manifest.config.seed
    figure = pipeline_figure(dataset.scene(episode.scene_id), episode, args.out, seed, dataset.manifest.config.sketch)
    print(f"wrote {figure}")  # drawn as the dataset draws its sketches (v3: markers only)
    return 0


def _sketch_import(args: argparse.Namespace) -> int:
    from skena_bench.sketch.user import import_user_sketch

    _, episode = _find_episode(args.data, args.split, args.episode)
    path = import_user_sketch(
        args.image, args.store, args.split, episode.episode_id, args.heading, args.size, args.keep_original
    )
    print(f"stored the sketch for {episode.episode_id} in {path}")
    print(f"use it with gymnasium.make('skena/SkeNa-v1', split={args.split!r}, user_sketches={args.store!r})")
    return 0


def _demos_collect(args: argparse.Namespace) -> int:
    from skena_bench.demos.collect import collect_demos
    from skena_bench.demos.config import DemoConfig

    config = from_options(DemoConfig, args)
    done = collect_demos(config, progress=not args.quiet)
    t = done.index["totals"]
    rate = 60 * done.transitions_collected / done.seconds if done.seconds else 0.0
    per_million = t["bytes"] / 1e6 / (t["transitions"] / 1e6) if t["transitions"] else 0.0
    print(f"{t['transitions']} transitions from {t['episodes']} episodes ({t['replaced_episodes']} replaced) in "
          f"{t['shards']}/{t['shards_planned']} shards, {t['bytes'] / 1e6:.1f} MB ({per_million:.0f} MB per million "
          f"transitions)")  # fmt: skip
    print(f"this run: {done.transitions_collected} transitions in {done.seconds:.1f} s ({rate:,.0f} per minute)")
    print(f"wrote {done.path}")
    return 0


def _demos_verify(args: argparse.Namespace) -> int:
    from skena_bench.demos.store import DemoDataset

    demos = DemoDataset(args.dir)
    folders = demos.verify()
    state = "complete" if demos.complete else "incomplete: resume it with `skena-bench demos collect ... --resume`"
    print(f"{args.dir}: {len(folders)} shards, {len(demos)} transitions match their sha256 ({state})")
    return 0


def _draw(args: argparse.Namespace) -> int:
    try:
        import uvicorn  # noqa: F401

        from skena_bench.web.draw import prepare, run_draw
        from skena_bench.web.server import check_port
    except ImportError as exc:
        raise UserError(f"skena-bench draw needs the web extra ({exc.name} is missing): pip install "
                        "skena-bench[web]") from None  # fmt: skip
    check_port(args.port)  # before prepare(), which may render a whole walk-through
    task = prepare(args.split, args.episode, args.store, from_views=args.from_views, data=args.data,
                   renderer=args.renderer, resolution=args.resolution, overwrite=args.overwrite)  # fmt: skip
    run_draw(task, host=args.host, port=args.port, open_browser=not args.no_browser)
    return 0


def _play(args: argparse.Namespace) -> int:
    try:
        import uvicorn  # noqa: F401

        from skena_bench.web.play import run_play
    except ImportError as exc:
        raise UserError(f"skena-bench play needs the web extra ({exc.name} is missing): pip install "
                        "skena-bench[web]") from None  # fmt: skip
    run_play(args.split, args.out, episodes=args.episodes, host=args.host, port=args.port,
             open_browser=not args.no_browser, resume=args.resume, data=args.data, renderer=args.renderer,
             resolution=args.resolution)  # fmt: skip
    return 0


def _scenes_import(args: argparse.Namespace) -> int:
    from skena_bench.scenes.import_config import ImportOptions
    from skena_bench.scenes.scene_import import import_scenes

    options = ImportOptions(**{f.name: getattr(args, f.name) for f in dataclasses.fields(ImportOptions)})
    written = import_scenes(args.paths, args.out, options)
    print(f"wrote {len(written)} scene(s) and {args.out}/index.json; build episodes on them with "
          f"`skena-bench dataset build --scene-dir {args.out} --out DATA`")  # fmt: skip
    return 0


DATA_HELP = "dataset directory (default: the dataset embedded in the package)"
NOT_EVALUATED = ("sketch_style", "reward", "expert_labels")
"""Env settings ``skena-bench eval`` does not offer: val splits show their shipped sketches, and no metric reads the
reward or the expert's labels."""


PAGE_ENV_FIELDS = ("data", "renderer", "resolution")
"""The env settings a page's command takes (the rest are the page's own: a person sees the shipped sketches)."""


def add_page_options(parser: argparse.ArgumentParser, port: int, images: str) -> None:
    """The options of a command that serves a local page (play, draw): where to serve, and the env's
    ``PAGE_ENV_FIELDS``, derived from ``EnvSpec`` as eval's are, with the page's defaults (tiny draws RGB too)."""
    from skena_bench.env_spec import EnvSpec

    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default: this machine only)")
    parser.add_argument("--port", type=int, default=port, help="port to serve on")
    parser.add_argument("--no-browser", action="store_true", help="only serve; open the printed address yourself")
    skip = [f.name for f in dataclasses.fields(EnvSpec) if f.name not in PAGE_ENV_FIELDS]
    add_dataclass_options(
        parser,
        EnvSpec,
        skip=skip,
        renderer={"choices": RENDERER_NAMES, "help": f"renderer of {images}: {renderer_help()} (default: tiny)"},
        resolution={"default": 128, "help": f"size in pixels of {images} (default: 128)"},
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser, one subcommand per job."""
    parser = argparse.ArgumentParser(prog="skena-bench", description="Sketch-map navigation benchmark.")
    sub = parser.add_subparsers(dest="command", required=True)

    e = sub.add_parser("eval", help="evaluate an agent on a split and write the results file", epilog=EXAMPLES["eval"])
    from skena_bench.eval.config import AUTO, EvalConfig

    add_dataclass_options(
        e,
        EvalConfig,
        skip=NOT_EVALUATED,
        renderer={"choices": (AUTO, *RENDERER_NAMES),
                  "help": "auto (the default): the fastest validated for the split's scenes and the agent (fast for "
                  "boxes, embree for meshes, tiny for RGB); or one of " + renderer_help()},
    )  # fmt: skip
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_eval)

    v = sub.add_parser("validate", help="check a results file against the schema", epilog=EXAMPLES["validate"])
    v.add_argument("file", help="results JSON file")
    v.set_defaults(func=_validate)

    lb = sub.add_parser("leaderboard", help="results files to leaderboard.csv, comparisons.csv and leaderboard.md",
                        epilog=EXAMPLES["leaderboard"])  # fmt: skip
    lb.add_argument("paths", nargs="*", default=["leaderboard/results"], help="results files or directories")
    lb.add_argument("--out", default="runs/leaderboard", help="directory for leaderboard.csv, "
                    "comparisons.csv and leaderboard.md (default runs/leaderboard; the committed board lives in "
                    "leaderboard/)")  # fmt: skip
    lb.add_argument("--html", action="store_true", help="also write leaderboard.html: a self-contained page with "
                    "sortable tables, the comparisons, SR/SPL bars with 95 %% intervals (a bootstrap over scenes) "
                    "and SR against geodesic distance")  # fmt: skip
    lb.add_argument(
        "--data",
        action="append",
        metavar="DIR",
        help="a dataset directory whose results to check "
        "against it as against the embedded one (repeatable); a file on a dataset not here is unverified",
    )
    lb.add_argument("--reproduce", type=int, default=0, metavar="K",
                    help="replay the first K episodes of every ranked row (a new process per agent) and mark a row "
                    "unverified when its records differ (default 0: no replay)")  # fmt: skip
    lb.set_defaults(func=_leaderboard)

    b = sub.add_parser("bench", help="env steps/s and raw frames/s per renderer, worker scaling, memory per env",
                       epilog=EXAMPLES["bench"])  # fmt: skip
    b.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256], help="square image sizes")
    b.add_argument("--steps", type=int, default=300, help="steps timed per resolution")
    b.add_argument("--seed", type=int, default=0, help="seed of the benchmark episodes and actions")
    b.add_argument("--renderers", nargs="+", choices=RENDERER_NAMES, default=["tiny", "fast"], help="renderers to time")
    b.add_argument("--worker-episodes", type=int, default=400, help="episodes per runner scaling run (0: skip)")
    b.add_argument("--reset-episodes", type=int, default=60, help="episodes per reset timing (0: skip)")
    b.add_argument("--agreement-scenes", type=int, default=20, help="scenes for the fast-vs-tiny check (0: skip)")
    b.add_argument("--mesh-scene", type=int, nargs="?", const=100_000, metavar="TRIANGLES",
                   help="time the renderers on procedural apartment 0 as triangle meshes, subdivided to at least "
                   "TRIANGLES triangles (default 100000), instead of the box scenes; renderers that draw boxes "
                   "only (fast) refuse it")  # fmt: skip
    b.add_argument("--out", help="also write the numbers as JSON")
    b.set_defaults(func=_bench)

    data_help = DATA_HELP
    d = sub.add_parser("dataset", help="build, describe or verify the SoR-procedural dataset")
    dsub = d.add_subparsers(dest="action", required=True)
    db = dsub.add_parser("build", help="build the dataset (val splits with sketches, optional train episodes)",
                         epilog=EXAMPLES["dataset build"])  # fmt: skip
    db.add_argument("--out", help="output directory (default: sor-procedural-v<dataset version>)")
    db.add_argument("--scenes", type=int, help="total scenes, split 2:1 seen:unseen (default: 60 + 30; --layout v2: "
                    "60:11, 60 + 11)")  # fmt: skip
    db.add_argument("--scene-dir", help="build on the imported scenes of this folder (`skena-bench scenes import`) "
                    "instead of procedural ones; all of them, split 2:1 by name (--layout v2: 60:11)")  # fmt: skip
    db.add_argument("--layout", choices=["v3", "v2"], default="v3",
                    help="v3: val episodes drawn to the same d0 quotas in seen and unseen scenes (sor-procedural-v3); "
                    "v2: v2's scenes and draws, to rebuild sor-procedural-v2 as it was")  # fmt: skip
    db.add_argument("--train-episodes", type=int, default=0, help="materialise this many train episodes")
    db.add_argument("--val-episodes", type=int, default=400, help="episodes per val split")
    db.add_argument("--seed", type=int, default=0, help="root seed of every episode draw")
    db.add_argument("--workers", type=int, help="worker processes (local, default 1) or Ray tasks submitted at a time "
                    "(ray, default: twice the cluster's CPUs)")  # fmt: skip
    db.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="local (processes on this machine) or ray (every val episode and scene a Ray task, here or "
                    "on a cluster; needs pip install skena-bench[ray]); the same dataset either way")  # fmt: skip
    db.add_argument("--address", help="with --backend ray: the cluster, auto or HOST:PORT of its head "
                    "(default: a Ray local to this build)")  # fmt: skip
    db.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    db.set_defaults(func=_dataset_build)
    ds = dsub.add_parser("stats", help="scenes, episodes, distances, rooms, strokes", epilog=EXAMPLES["dataset stats"])
    ds.add_argument("--data", help=data_help)
    ds.add_argument("--figure", help="also write histograms to this PNG")
    ds.set_defaults(func=_dataset_stats)
    dv = dsub.add_parser("verify", help="check every file against its sha256", epilog=EXAMPLES["dataset verify"])
    dv.add_argument("--data", help=data_help)
    dv.add_argument("--deep", action="store_true", help="also check every stored episode's rules (about a minute)")
    dv.set_defaults(func=_dataset_verify)

    ls = sub.add_parser(
        "ls", help="list what can be evaluated", epilog=EXAMPLES["ls splits"] + "; " + EXAMPLES["ls agents"]
    )
    ls.add_argument("what", choices=["splits", "agents"], help="what to list")
    ls.add_argument("--data", help=data_help)
    ls.set_defaults(func=_ls)

    sk = sub.add_parser("sketch", help="draw an episode's pipeline, or attach a user-drawn sketch")
    ssub = sk.add_subparsers(dest="action", required=True)
    show = ssub.add_parser("show", help="figure of the pipeline stages of one episode", epilog=EXAMPLES["sketch show"])
    imp = ssub.add_parser("import", help="attach a PNG a person drew (blue start dot with an arrow, purple goal dot)",
                          epilog=EXAMPLES["sketch import"])  # fmt: skip
    for p_ in (show, imp):
        p_.add_argument("--split", required=True, help="split name, e.g. val_unseen_high")
        p_.add_argument("--episode", required=True, help="episode index in the split, or its id")
        p_.add_argument("--data", help=data_help)
    show.add_argument("--out", default="sketch.png", help="PNG to write")
    show.set_defaults(func=_sketch_show)
    imp.add_argument("image", help="the drawing (PNG or JPEG)")
    imp.add_argument("--store", default="user-sketches", help="directory holding imported sketches")
    imp.add_argument(
        "--heading", type=float, help="start heading in degrees (counter-clockwise from right) if no arrow"
    )
    imp.add_argument("--size", type=int, default=256, help="stored sketch size in pixels (the env's sketch_size)")
    imp.add_argument("--keep-original", action="store_true", help="also keep the image file as given")
    imp.set_defaults(func=_sketch_import)

    dm = sub.add_parser("demos", help="collect the shortest-path expert's demonstrations, or check a collection")
    dmsub = dm.add_subparsers(dest="action", required=True)
    dc = dmsub.add_parser("collect", help="play episodes with the expert and write checksummed shards",
                          epilog=EXAMPLES["demos collect"])  # fmt: skip
    from skena_bench.demos.config import NOT_COLLECTED, DemoConfig

    add_dataclass_options(
        dc,
        DemoConfig,
        skip=NOT_COLLECTED,
        renderer={"choices": RENDERER_NAMES, "help": renderer_help() + " (default: fast)"},
    )
    dc.add_argument("--quiet", action="store_true", help="no progress bar")
    dc.set_defaults(func=_demos_collect)
    dver = dmsub.add_parser("verify", help="check every shard of a collection against its sha256",
                            epilog=EXAMPLES["demos verify"])  # fmt: skip
    dver.add_argument("dir", help="the collection directory (its --out)")
    dver.set_defaults(func=_demos_verify)

    pl = sub.add_parser("play", help="play val episodes yourself in a browser; a results file like eval's",
                        epilog=EXAMPLES["play"])  # fmt: skip
    pl.add_argument("--split", required=True, help="a val split, e.g. val_unseen_high")
    pl.add_argument("--out", required=True, help="results file (beside it: <name>_records/, one picture per episode)")
    pl.add_argument("--episodes", type=int, help="play the split's first N episodes (default: all)")
    pl.add_argument("--resume", action="store_true", help="continue an earlier session from its sidecar")
    add_page_options(pl, 8765, "the images shown (depth, and RGB where the renderer draws it)")
    pl.set_defaults(func=_play)

    dr = sub.add_parser("draw", help="draw an episode's sketch yourself in a browser; stored as a user sketch",
                        epilog=EXAMPLES["draw"])  # fmt: skip
    dr.add_argument("--split", required=True, help="split name, e.g. val_unseen_high")
    dr.add_argument("--episode", required=True, help="episode index in the split, or its id")
    dr.add_argument("--store", default="user-sketches", help="directory holding user sketches (as sketch import)")
    dr.add_argument("--from-views", action="store_true",
                    help="draw from a walk-through of the expert's depth/RGB frames only, not the layout")  # fmt: skip
    dr.add_argument("--overwrite", action="store_true", help="draw an episode that already has a stored sketch")
    add_page_options(dr, 8766, "the walk-through of --from-views")
    dr.set_defaults(func=_draw)

    sc = sub.add_parser("scenes", help="turn mesh files (a scan, a CAD model) into skena-bench scenes")
    scsub = sc.add_subparsers(dest="action", required=True)
    si = scsub.add_parser("import", help="import .glb/.gltf/.obj/.ply files (or folders of them), one scene per floor",
                          epilog=EXAMPLES["scenes import"])  # fmt: skip
    from skena_bench.scenes.import_config import ImportOptions

    si.add_argument("paths", nargs="+", help="mesh files, or folders holding them")
    si.add_argument("--out", required=True, help="folder for the scene files and their index.json")
    add_dataclass_options(si, ImportOptions, up={"choices": ["auto", "y", "z"]})
    si.set_defaults(func=_scenes_import)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``skena-bench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except RunInterrupted as exc:  # Ctrl-C is no error: say what was kept and how to go on
        print(f"skena-bench {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except UserError as exc:  # anything else is a bug, and keeps its traceback
        print(f"skena-bench {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"skena-bench {args.command}: interrupted", file=sys.stderr)
        return RunInterrupted.exit_code


if __name__ == "__main__":
    sys.exit(main())
