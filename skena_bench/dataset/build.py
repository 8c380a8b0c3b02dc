"""Building SoR-procedural: scenes from seeds, episodes, both sketch styles, checksums.

Every episode is a pure function of (dataset seed, split group, index), so a build
is reproducible byte for byte and can be spread over worker processes, or over a Ray
cluster (``backend="ray"``: every val episode and every scene a Ray task), with the
same files and checksums.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import shutil
import signal
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import ExitStack, closing, contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import cv2
from tqdm import tqdm

from skena_bench.cluster import check_address, ordered_map, ray_session
from skena_bench.config import TaskConfig
from skena_bench.core import Episode, SketchStyle, sha256_file
from skena_bench.dataset.generate import DatasetConfig, episode_draws, generate_episode
from skena_bench.dataset.manifest import (
    DATASET_NAME,
    DATASET_VERSION,
    MANIFEST,
    Manifest,
    SceneEntry,
    SkippedScene,
    SplitEntry,
    dataset_hash,
)
from skena_bench.dataset.sampling import NoEpisodeFound, scene_feasibility
from skena_bench.dataset.scene_sources import PROCEDURAL, ImportedScenes, SceneSource
from skena_bench.dataset.strata import StratumUnfilled, ValSlot, val_slots
from skena_bench.errors import InvalidArgument, RunInterrupted, UserError
from skena_bench.scenes.procedural import GENERATOR_VERSION
from skena_bench.scenes.types import Scene
from skena_bench.sketch.pipeline import PIPELINE_VERSION, Sketch, SketchQualityError, draw_sketch, stages


def make_episode(
    config: DatasetConfig,
    group: str,
    index: int,
    counts: Counter | None = None,
    scene_of: Callable[[int], Scene] = PROCEDURAL.scene,
    slot: ValSlot | None = None,
) -> tuple[Episode, dict[str, Sketch]]:
    """Val episode ``index`` of ``group`` and its sketch in each style, redrawn while a sketch fails the checks.

    ``slot``: the episode's d0 bin and scenes when the config stratifies its val episodes (``config.d0_strata``;
    ``group_slots`` gives every slot of a group); None for v2's layout."""
    counts = counts if counts is not None else Counter()
    for scene, episode in episode_draws(config, group, index, counts, scene_of=scene_of, slot=slot):
        sketches = {}
        try:
            st = stages(scene, episode, config.sketch)
            for style in SketchStyle:
                sketch = draw_sketch(scene, episode, style, config.seed, config.sketch, st)
                counts[f"regenerated_{style.value}"] += sketch.attempts - 1
                sketches[style.value] = sketch
        except (SketchQualityError, ValueError):
            counts["dropped_sketch_failed_checks"] += 1
            continue
        return episode, sketches
    raise AssertionError("episode_draws raises when its draws run out")


def _val_worker(
    args: tuple[DatasetConfig, str, int, SceneSource, ValSlot | None],
) -> tuple[int, dict[str, Any], dict[str, Any], Counter] | NoEpisodeFound | StratumUnfilled:
    config, group, index, scenes, slot = args
    counts: Counter = Counter()
    try:
        episode, sketches = make_episode(config, group, index, counts, scenes.scene, slot)
    except (NoEpisodeFound, StratumUnfilled) as exc:  # returned, not raised: the build skips the scene or stops
        return exc
    return index, episode.to_dict(), {k: _sketch_payload(v) for k, v in sketches.items()}, counts


def _train_worker(args: tuple[DatasetConfig, str, int, SceneSource]) -> dict[str, Any] | NoEpisodeFound:
    config, group, index, scenes = args
    try:
        return generate_episode(config, group, index, scene_of=scenes.scene).to_dict()
    except NoEpisodeFound as exc:
        return exc


def _sketch_payload(sketch: Sketch) -> dict[str, Any]:
    ok, png = cv2.imencode(".png", cv2.cvtColor(sketch.image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    return {
        "png": png.tobytes(),
        "sketch_start": [round(float(v), 6) for v in sketch.start],
        "sketch_goal": [round(float(v), 6) for v in sketch.goal],
        "sketch_heading": round(float(sketch.heading), 6),
        "strokes": sketch.strokes,
        "attempts": sketch.attempts,
        "room_ids": list(sketch.room_ids),
    }


def _scene_worker(args: tuple[int, str, SceneSource]) -> tuple[str, SceneEntry]:
    seed, group, scenes = args
    scene = scenes.scene(seed)
    entry = SceneEntry(
        seed=seed,
        group=group,
        content_hash=scene.content_hash(),
        rooms=len(scene.rooms),
        floor_area=round(scene.floor_area, 2),
        file=scenes.stored_file(seed),
    )
    return scene.name, entry


def _ignore_sigint() -> None:
    """In a pool's worker: Ctrl-C is the build's to handle (it stops the pool), no traceback from each worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _ordered(tasks: list, worker, workers: int, desc: str, progress: bool, ray: ModuleType | None = None) -> Iterator:
    """``worker(t)`` for each task, in order: here (one worker), in a pool of processes, or as Ray tasks."""
    bar = tqdm(total=len(tasks), desc=desc, unit="ep", disable=not progress)
    try:
        if ray is not None:
            for result in ordered_map(ray, worker, tasks, in_flight=workers):
                yield result
                bar.update()
        elif workers <= 1:
            for t in tasks:
                yield worker(t)
                bar.update()
        else:
            with mp.get_context("spawn").Pool(workers, initializer=_ignore_sigint) as pool:
                for result in pool.imap(worker, tasks, chunksize=4):
                    yield result
                    bar.update()
    finally:  # also when the build stops: an error message then starts on a line of its own
        bar.close()


def _results(tasks: list, worker, workers: int, desc: str, progress: bool, ray: ModuleType | None) -> Iterator:
    """``_ordered``'s results, raising the ``NoEpisodeFound`` a worker returned for a scene it found unusable, or
    the ``StratumUnfilled`` for a d0 bin it could not fill (a worker returns them rather than raising them, so that
    they reach the build the same way from processes and Ray tasks); the workers and the progress bar are stopped
    before it is raised."""
    with closing(_ordered(tasks, worker, workers, desc, progress, ray)) as results:
        for result in results:
            if isinstance(result, (NoEpisodeFound, StratumUnfilled)):
                raise result
            yield result


def train_episodes(config: DatasetConfig, count: int, start: int = 0) -> Iterator[Episode]:
    """Train episodes ``start .. start+count-1`` (generated on demand, always the same for an index)."""
    for index in range(start, start + count):
        yield generate_episode(config, "train", index)


class OutputInUse(UserError, FileExistsError):
    """``--out`` (or the ``<out>.partial`` beside it) holds something a build will not replace."""


class NoUsableScene(InvalidArgument):
    """Every scene of a build (or every seen, or every unseen one) cannot yield an episode: the build is refused,
    the message naming each scene and why."""


class SceneSkipped(UserWarning):
    """A scene of a build cannot yield an episode and is left out while other scenes remain: a note naming it and
    why (``skena-bench dataset build`` prints it as a note)."""


PARTIAL = ".partial"
"""A build writes into ``<out>.partial`` (made by that build, removed if it fails) and renames it into place."""


def build_dataset(
    out: str | Path,
    config: DatasetConfig | None = None,
    materialise_train: int = 0,
    workers: int | None = 1,
    progress: bool = True,
    overwrite: bool = False,
    backend: str = "local",
    address: str | None = None,
    scene_dir: str | Path | None = None,
) -> Path:
    """Build the dataset into ``out``: manifest, episode lists, sketch PNGs; returns the manifest path.

    ``scene_dir``: build on the imported scenes of that folder (``skena-bench scenes import``) instead of
    procedural ones; ``config``'s scene numbers then index its scene files sorted by name
    (``DatasetConfig.imported``), and the scene files are stored in the dataset (``scenes/``, checksummed). The
    workers read the stored copies from the output folder, so with ``backend="ray"`` on several machines that
    folder must be on a filesystem every node sees.

    ``backend`` ``local``: ``workers`` processes on this machine (None: 1). ``ray``: every val episode and scene a
    Ray task, ``workers`` of them submitted at a time (None: twice the cluster's CPUs), on the cluster at
    ``address`` (see ``skena_bench.cluster.ray_session``; None: a Ray local to this build). The same files either way.

    Every scene is checked first (``sampling.scene_feasibility``: is there floor enough for an episode under the
    config's constraints?), before any episode is drawn. One that fails is left out with a ``SceneSkipped`` warning
    naming it and why, and the manifest lists it (``skipped``); so is one whose episode draws still find nothing
    (``sampling.NoEpisodeFound``), its episode lists drawn again without it (the lists whose scenes did not change
    are kept). When no scene, or no seen or no unseen scene, remains the build is refused (``NoUsableScene``,
    naming every scene left out and why).

    A build never destroys what it did not make. It writes into ``<out>.partial``, a folder it makes itself (one
    already there is refused, left as it is), and moves the finished dataset into place. ``out`` must be new, an
    empty folder, or a dataset (replaced only with ``overwrite``, which removes the old dataset's own files, those
    its manifest lists, and keeps anything else in the folder); never the current folder or one above it. A build
    that fails or is interrupted (Ctrl-C: ``RunInterrupted``) removes its ``<out>.partial`` and leaves ``out`` as
    it was.
    """
    if backend not in ("local", "ray"):
        raise InvalidArgument(f"unknown backend {backend!r}; choose local or ray")
    if address is not None and backend != "ray":
        raise InvalidArgument(f"--address {address}: a Ray cluster's address is for --backend ray")
    if workers is not None and workers < 1:
        raise InvalidArgument(f"--workers {workers}: give 1 or more (or leave it out)")
    if materialise_train < 0:
        raise InvalidArgument(f"--train-episodes {materialise_train}: give 0 or more")
    check_address(address)  # its form; ray_session tries the head
    cfg = config or DatasetConfig()
    scenes: SceneSource = PROCEDURAL if scene_dir is None else ImportedScenes(str(scene_dir))
    count = scenes.count()
    if count is not None:
        needed = max(max(cfg.seen_scenes), max(cfg.unseen_scenes)) + 1
        if needed > count:
            raise InvalidArgument(f"--scene-dir {scene_dir} holds {count} scene(s); the config numbers {needed}")
    target, old_files = _check_out(Path(out), overwrite)
    plan = _usable_scenes(cfg, scenes, scene_dir)  # before any episode work: a note per skipped scene
    tmp = target.with_name(target.name + PARTIAL)
    try:
        if backend == "local":
            _build_in(tmp, plan, materialise_train, workers or 1, progress, None, scenes)
        else:
            with ExitStack() as session:
                ray = session.enter_context(ray_session(address, workers or os.cpu_count() or 1,
                                                        "dataset build --backend ray"))  # fmt: skip
                in_flight = workers or 2 * max(1, int(ray.cluster_resources().get("CPU", 1)))
                _build_in(tmp, plan, materialise_train, in_flight, progress, ray, scenes)
    except KeyboardInterrupt:
        raise RunInterrupted(f"dataset build interrupted (Ctrl-C): {out} was not touched and nothing of this build "
                             f"is left ({out}{PARTIAL} removed); run the command again to build") from None  # fmt: skip
    _move_into_place(tmp, target, old_files, Path(out))
    return Path(out) / MANIFEST


@dataclasses.dataclass
class _Plan:
    """What a build draws from: the config (its scene lists without the scenes left out), the scenes left out, and
    the name of each scene number (to find the number of a scene whose draws failed)."""

    config: DatasetConfig
    skipped: dict[str, SkippedScene]
    names: dict[int, str]
    reach: dict[int, float]
    """Each scene's longest geodesic reach (``Feasibility.reach``): which d0 bins it can hold (``val_slots``)."""
    where: str
    """The scenes as the user gave them, for messages: ``--scene-dir DIR`` or ``the procedural scenes``."""
    imported: bool

    def skip(self, failed: list[tuple[int, str]], when: str = "") -> None:
        """Leave out each scene of ``failed`` (its number, the reason): a ``SceneSkipped`` note each, or
        ``NoUsableScene`` naming every scene left out when no seen or no unseen scene would remain."""
        for number, reason in failed:
            group: Literal["seen", "unseen"] = "seen" if number in self.config.seen_scenes else "unseen"
            self.skipped[self.names[number]] = SkippedScene(seed=number, group=group, reason=reason)
        out = {number for number, _ in failed}
        seen = tuple(n for n in self.config.seen_scenes if n not in out)
        unseen = tuple(n for n in self.config.unseen_scenes if n not in out)
        if not seen or not unseen:
            raise NoUsableScene(self._refusal(seen, unseen))
        self.config = dataclasses.replace(self.config, seen_scenes=seen, unseen_scenes=unseen)
        for number, reason in failed:
            e = self.skipped[self.names[number]]
            warnings.warn(f"scene {self.names[number]!r} (scene {number}, {e.group}) skipped{when}: it cannot yield "
                          f"an episode: {reason}. The build goes on with the other {len(seen) + len(unseen)} "
                          "scene(s)", SceneSkipped, stacklevel=3)  # fmt: skip

    def _refusal(self, seen: tuple[int, ...], unseen: tuple[int, ...]) -> str:
        """The one-line refusal of a build left without seen or unseen scenes: every scene left out and why, and
        what to do."""
        if not seen and not unseen:
            what = "no scene"
        else:
            what = f"no {'unseen' if seen else 'seen'} scene (a dataset needs a seen and an unseen one)"
        listed = "; ".join(f"{name!r} ({e.group}): {e.reason}" for name, e in self.skipped.items())
        if self.imported:
            todo = ("check how those scenes were imported (the scale, --scale; the storey, --floor; `skena-bench "
                    "sketch show` on one), or add scenes with more floor")  # fmt: skip
        else:
            todo = "loosen the config's episode constraints or give other scene seeds"
        return f"{self.where}: {what} can yield an episode, so there is nothing to build. Left out: {listed}. To " \
               f"build, {todo}"  # fmt: skip


def _usable_scenes(cfg: DatasetConfig, source: SceneSource, scene_dir: str | Path | None) -> _Plan:
    """Check every scene of ``cfg`` for room enough for an episode (``scene_feasibility``), the scenes one by one
    here (a few fields each, on the grid the draws use); the plan that leaves out those that fail."""
    task = TaskConfig()
    imported = scene_dir is not None
    plan = _Plan(cfg, {}, {}, {}, f"--scene-dir {scene_dir}" if imported else "the procedural scenes", imported)
    numbers = [*cfg.seen_scenes, *cfg.unseen_scenes]
    failed: list[tuple[int, str]] = []
    for number in numbers:
        scene = source.scene(number)
        plan.names[number] = scene.name
        grid = scene.navigability(task.agent_radius, task.grid_cell, task.agent_height)
        check = scene_feasibility(grid, cfg.constraints)
        plan.reach[number] = check.reach
        if check.problem is not None:
            failed.append((number, check.problem))
    if failed:
        plan.skip(failed)
    return plan


def _check_out(out: Path, overwrite: bool) -> tuple[Path, list[str] | None]:
    """The build's target folder (``out`` resolved) and the files of the dataset it holds to replace (None: no
    dataset there, the folder new or empty); UserError for an ``out`` the build must not write."""
    target = out.resolve()
    here = Path.cwd().resolve()
    if target == here or target in here.parents:
        raise InvalidArgument(f"--out {out} is the current folder or one above it ({target}); build into a folder "
                              f"of its own, e.g. --out {DATASET_NAME}-v{DATASET_VERSION}")  # fmt: skip
    if target.exists() and not target.is_dir():
        raise OutputInUse(f"--out {out} is a file, not a folder; give a new or empty folder for the dataset")
    tmp = target.with_name(target.name + PARTIAL)
    if tmp.exists() or tmp.is_symlink():
        shown = f"{out}{PARTIAL}"
        raise OutputInUse(f"{shown} already exists: left by an earlier build into {out} that was stopped, or "
                          "something else of that name. This build does not touch it: look inside, remove it "
                          f"(rm -r {shown}) and build again")  # fmt: skip
    held = sorted(p.name for p in target.iterdir()) if target.is_dir() else []
    if not held:
        return target, None
    files = _dataset_files(target)
    if files is None:
        shown = ", ".join(held[:3]) + (f" and {len(held) - 3} more" if len(held) > 3 else "")
        raise OutputInUse(f"--out {out} is a folder holding {shown}, and no dataset (no readable {MANIFEST}); a "
                          "build writes only into a new or empty folder, or replaces a dataset there with "
                          "--overwrite, and never removes files it did not make: give another --out")  # fmt: skip
    if not overwrite:
        raise OutputInUse(f"{out} already holds a dataset; pass overwrite=True (--overwrite) to replace it (only the "
                          "dataset's own files are removed), or give another --out")  # fmt: skip
    return target, files


def _dataset_files(folder: Path) -> list[str] | None:
    """The files the dataset in ``folder`` holds, as its manifest lists them (any dataset version), or None when
    there is no readable manifest."""
    try:
        data = json.loads((folder / MANIFEST).read_bytes())
    except (OSError, ValueError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict) or not all(isinstance(rel, str) for rel in files):
        return None
    return sorted(files)


def _inside(folder: Path, path: Path) -> bool:
    """Whether ``path`` (symbolic links followed in its folders, not in its own name) lies inside ``folder``."""
    return path.parent.resolve().is_relative_to(folder) and path.name not in ("", ".", "..")


def _build_in(tmp: Path, *args: Any) -> None:
    """``_build`` into ``tmp``, a folder made here; removed again if the build fails or is interrupted."""
    try:
        tmp.mkdir(parents=True)
    except FileExistsError:  # another build of the same --out got there first
        raise OutputInUse(f"{tmp} appeared as this build started (another build into the same --out?); this "
                          "build leaves it as it is") from None  # fmt: skip
    except OSError as exc:
        raise InvalidArgument(f"cannot make {tmp} ({exc.strerror or exc}); give an --out you can write to") from None
    try:
        _build(tmp, *args)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _move_into_place(tmp: Path, target: Path, old_files: list[str] | None, out: Path) -> None:
    """The finished build in ``tmp`` as ``target``: renamed there when ``target`` is new, else the old dataset's
    files (``old_files``) removed and the new ones moved in beside whatever else the folder holds, Ctrl-C held back
    until that is done."""
    if not target.exists():
        tmp.rename(target)
        return
    new = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if not p.is_dir())
    old = set(old_files or ()) | {MANIFEST}
    blocked = [rel for rel in new if _blocks(target, rel, old)]
    if blocked:
        shutil.rmtree(tmp)
        raise OutputInUse(f"{out / blocked[0]} is in the way of the new dataset and is not the old dataset's (its "
                          "manifest does not list it); nothing was changed: move it away and build again")  # fmt: skip
    with _sigint_held():
        if old_files is not None:
            _remove_dataset(target, old_files)
        for rel in sorted(new, key=lambda r: r == MANIFEST):  # the manifest last: a folder with it is complete
            (target / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(tmp / rel, target / rel)
        shutil.rmtree(tmp)  # its folders, empty now


def _blocks(target: Path, rel: str, old: set[str]) -> bool:
    """Whether something not the old dataset's sits where the new file ``rel`` (or one of its folders) goes."""
    path = target / rel
    if (path.exists() or path.is_symlink()) and rel not in old:
        return True
    return any(p.exists() and not p.is_dir() for p in path.parents if p != target and p.is_relative_to(target))


def _remove_dataset(target: Path, files: list[str]) -> None:
    """Remove the dataset in ``target``: its manifest, the files it lists, then its folders left empty; nothing
    else (a listed path outside ``target``, or a folder, is left alone)."""
    folders: set[Path] = set()
    for rel in [MANIFEST, *files]:
        path = target / rel
        if _inside(target, path) and (path.is_file() or path.is_symlink()):
            path.unlink()
            folders.update(p for p in path.parents if p != target and p.is_relative_to(target))
    for folder in sorted(folders, key=lambda p: len(p.parts), reverse=True):  # deepest first
        if folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir()):
            folder.rmdir()


@contextmanager
def _sigint_held() -> Iterator[None]:
    """Ctrl-C (SIGINT) held back while the block runs, delivered when it ends (where the platform can)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@dataclasses.dataclass
class _Drawn:
    """One episode list as drawn: the scenes it was drawn from, its records, the files written for it, its counts."""

    scenes: tuple[int, ...]
    records: list[dict[str, Any]]
    files: dict[str, str]
    counts: Counter


def _build(
    tmp: Path,
    plan: _Plan,
    materialise_train: int,
    workers: int,
    progress: bool,
    ray: ModuleType | None,
    source: SceneSource,
) -> None:
    """Write the whole dataset, its manifest last, into the empty folder ``tmp``.

    A scene whose draws find no episode (``NoEpisodeFound``) is left out (``_Plan.skip``: a note, or the build
    refused) and its copy removed; the episode lists drawn from it are drawn again without it, while those whose
    scenes did not change (the other group's) are kept as they were drawn.
    """
    (tmp / "episodes").mkdir()
    cfg = plan.config
    numbers = (*cfg.seen_scenes, *cfg.unseen_scenes)
    stored_scenes, files = source.store_into(tmp, numbers)  # what travels with the dataset; the workers read those
    groups = ["val_seen", "val_unseen", *(["train"] if materialise_train else [])]
    drawn: dict[str, _Drawn] = {}
    while True:  # each pass that fails leaves out one more scene, so this ends: in a dataset or NoUsableScene
        cfg = plan.config
        try:
            for group in groups:
                if group not in drawn or drawn[group].scenes != cfg.scene_seeds(group):
                    drawn[group] = (_draw_train(cfg, materialise_train, stored_scenes, workers, progress, ray)
                                    if group == "train" else
                                    _draw_val(tmp, plan, group, stored_scenes, workers, progress, ray))  # fmt: skip
            break
        except NoEpisodeFound as exc:
            number = next(n for n, name in plan.names.items() if name == exc.scene)
            plan.skip([(number, exc.reason)], f" while drawing the {group} episodes (the episode lists it was in "
                      "are drawn again without it)")  # fmt: skip
            rel = stored_scenes.stored_file(number)
            if rel is not None:  # the dataset keeps no copy of a scene it left out
                files.pop(rel, None)
                (tmp / rel).unlink(missing_ok=True)
    cfg = plan.config
    counts: Counter = Counter()
    episode_files: dict[str, str] = {}
    splits: dict[str, SplitEntry] = {}
    for group in groups:
        counts.update(drawn[group].counts)
        files.update(drawn[group].files)
        rel = f"episodes/{group}.json"
        (tmp / rel).write_text(json.dumps(drawn[group].records, indent=1, sort_keys=True) + "\n")
        files[rel] = sha256_file(tmp / rel)
        episode_files[group] = rel
        if group == "train":
            continue
        for style in SketchStyle:
            splits[f"{group}_{style.value}"] = SplitEntry(
                episodes=len(drawn[group].records), style=style.value, scenes=len(cfg.scene_seeds(group))
            )
    train = SplitEntry(
        episodes=materialise_train or cfg.train_episodes,
        style="mixed",
        scenes=len(cfg.seen_scenes),
        materialised=bool(materialise_train),
    )
    splits = {"train": train, **splits}
    scene_tasks = [(seed, group, stored_scenes) for group, seeds in (("seen", cfg.seen_scenes),
                   ("unseen", cfg.unseen_scenes)) for seed in seeds]  # fmt: skip
    # here one by one for a local build (cheap, and the episodes' workers have gone), as tasks on Ray
    scenes = dict(_ordered(scene_tasks, _scene_worker, workers if ray else 1, "scenes", False, ray))
    manifest = Manifest(
        name=source.dataset_name,
        version=cfg.dataset_version,
        task_version=cfg.task_version,
        scene_generator_version=GENERATOR_VERSION,
        sketch_pipeline_version=PIPELINE_VERSION,
        config=cfg,
        splits=splits,
        episode_files=episode_files,
        scenes=scenes,
        quality=dict(sorted(counts.items())),
        files=files,
        dataset_hash=dataset_hash(files, scenes),
        skipped=dict(sorted(plan.skipped.items())) or None,
    )
    (tmp / MANIFEST).write_bytes(manifest.to_bytes())


def group_slots(
    config: DatasetConfig, group: str, reach: dict[int, float], names: dict[int, str] | None = None
) -> list[ValSlot | None]:
    """The slot of each val episode of ``group`` (``strata.val_slots`` over the group's scenes, ``reach`` each
    scene's ``Feasibility.reach``, ``names`` their names for messages); all None for v2's layout, which has none."""
    if config.d0_strata is None:
        return [None] * config.val_episodes
    seeds = config.scene_seeds(group)
    return list(val_slots(config.d0_strata, config.val_episodes, seeds, reach, group, names))


def _draw_val(
    tmp: Path,
    plan: _Plan,
    group: str,
    scenes: SceneSource,
    workers: int,
    progress: bool,
    ray: ModuleType | None,
) -> _Drawn:
    """The val episode list ``group`` and its sketches (written into ``tmp``, over those of an earlier draw of it)."""
    cfg = plan.config
    slots = group_slots(cfg, group, plan.reach, plan.names)  # before any folder: a bin no scene reaches stops here
    for style in SketchStyle:
        folder = tmp / "sketches" / f"{group}_{style.value}"
        shutil.rmtree(folder, ignore_errors=True)  # drawn before from a scene since left out
        folder.mkdir(parents=True)
    tasks = [(cfg, group, i, scenes, slot) for i, slot in enumerate(slots)]
    records = []
    files: dict[str, str] = {}
    counts: Counter = Counter()
    for index, ep, sketches, c in _results(tasks, _val_worker, workers, group, progress, ray):
        counts.update(c)
        ep["info"]["sketches"] = {}
        for style, payload in sketches.items():
            rel = f"sketches/{group}_{style}/{index:05d}.png"
            (tmp / rel).write_bytes(payload.pop("png"))
            files[rel] = sha256_file(tmp / rel)
            ep["info"]["sketches"][style] = {"sketch_file": rel, **payload}
        records.append(ep)
    return _Drawn(cfg.scene_seeds(group), records, files, counts)


def _draw_train(
    cfg: DatasetConfig, count: int, scenes: SceneSource, workers: int, progress: bool, ray: ModuleType | None
) -> _Drawn:
    """The first ``count`` train episodes, materialised."""
    tasks = [(cfg, "train", i, scenes) for i in range(count)]
    return _Drawn(cfg.scene_seeds("train"), list(_results(tasks, _train_worker, workers, "train", progress, ray)), {},
                  Counter())  # fmt: skip
