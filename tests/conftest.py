"""Tiny scenes built in the tests themselves, so no test ever waits for or skips on data; and the tiers tests run in.

Tiers are pytest markers given here, by test file or test, so the test files stay free of them: ``make test`` runs
every tier, ``make test-fast`` (``-m "not slow and not train and not ray and not browser"``) the rest, for the edit
loop. ``TIERS`` is the one place to move a test between them.
"""

from __future__ import annotations

import ast
import os
import shutil
import socket
import tempfile

import cv2
import numpy as np
import pytest

from skena_bench.scenes.types import Box, Mesh, Room, Scene

# The scene cache lives in a directory of this session, never the user's ~/.cache. Set at import
# time, in os.environ, so subprocesses the tests spawn (CLI runs, worker pools) inherit it too.
SCENE_CACHE = tempfile.mkdtemp(prefix="skena-bench-test-cache-")
os.environ["SKENA_BENCH_CACHE"] = SCENE_CACHE


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(SCENE_CACHE, ignore_errors=True)


TIERS: dict[str, set[str]] = {
    "train": {
        "test_skenavigator.py",
        "test_skenavigator_v2.py",
        "test_flodiff.py",
        "test_flodiff_v2.py",
        "test_sb3.py::test_ppo_learns_saves_loads_and_predicts",
    },
    "ray": {"test_ray_backend.py"},
    "browser": {"test_browser.py"},
    "slow": {
        "test_behaviour.py",
        "test_batched_agents.py::test_sixteen_slots_that_begin_together_play_as_sixteen_episodes_alone",
        "test_batched_eval.py::test_records_are_the_same_for_any_batch_and_any_workers",
        "test_batched_eval.py::test_the_learned_agents_play_the_same_episodes_batched",
        "test_batched_eval.py::test_a_step_timeout_in_act_batch_fails_the_episodes_in_flight_and_the_run_goes_on",
        "test_agent_isolation.py::test_warm_up_is_timed_as_start_up_not_as_the_first_step",
        "test_demos.py::test_two_collections_are_byte_identical_whatever_the_workers",
        "test_draw.py::test_eval_on_user_sketches_plays_only_the_drawn_episodes_with_their_drawings",
        "test_embree_render.py::test_bench_times_the_renderers_on_a_subdivided_mesh_scene",
        "test_expert.py::test_expert_solves_sampled_episodes",
        "test_expert.py::test_random_policy_almost_never_succeeds",
        "test_leaderboard_claims.py::test_reproduce_marks_a_tampered_row_and_verifies_a_true_one",
        "test_play.py::test_a_killed_play_server_loses_no_finished_episode_and_resume_plays_the_rest",
        "test_runner.py::test_agent_errors_are_recorded_and_the_run_goes_on",
        "test_runner.py::test_killed_run_resumes_without_losing_episodes",
        "test_runner.py::test_oracle_and_random_baselines",
        "test_runner.py::test_plugin_package_is_found_by_name_and_evaluated",
        "test_runner.py::test_same_aggregates_for_one_and_two_workers_and_reruns",
        "test_runner_hardening.py::test_a_second_run_on_the_same_output_is_refused_while_the_first_runs",
        "test_runner_hardening.py::test_an_agent_that_kills_its_process_is_recorded_with_the_episode_and_the_run_goes_on",
        "test_runner_hardening.py::test_empty_and_warm_scene_cache_give_byte_identical_records",
        "test_runner_hardening.py::test_killing_the_runner_stops_its_workers_and_keeps_what_they_finished",
        "test_runner_hardening.py::test_modified_data_is_refused_or_marked_not_comparable",
        "test_runner_hardening.py::test_resume_repairs_a_line_cut_by_a_kill",
        "test_runner_hardening.py::test_step_timeout_records_a_timeout_and_the_run_goes_on",
        # the two tests of one module fixture (a dataset built on imported scenes): marking one would not save it
        "test_scene_import.py::test_a_dataset_builds_on_imported_scenes_and_the_oracle_solves_its_episodes",
        "test_scene_import.py::test_a_changed_scene_file_and_a_folder_of_one_scene_are_refused",
        "test_sketch.py::test_a_huge_scan_is_imported_in_bounded_memory",
        "test_sketch_shuffle.py::test_an_eval_run_records_the_control_and_the_oracle_scores_the_same",
        "test_sketch_shuffle.py::test_resume_never_mixes_shuffled_and_normal_episodes",
        "test_training_env.py::test_random_play_over_the_train_split_never_raises",
        "test_vector.py::test_vector_envs[async]",
        "test_vector.py::test_vector_envs[sb3]",
        "test_world.py::test_random_walk_never_enters_an_obstacle",
    },
}
"""Marker -> the test files (``test_x.py``) and tests (``test_x.py::test_name``, every parameter of it, or
``test_x.py::test_name[param]``, one) it marks. ``train``: runs a trainer; ``ray``: starts Ray; ``browser``: drives
Chromium; ``slow``: the other tests that take more than about 5 s on the 2-core CI machine, so that the rest run in
under 3 minutes there (``make test PYTEST_ARGS=--durations=40`` lists them)."""


def _stale_tiers() -> list[str]:
    """The entries of ``TIERS`` that name no test file or no test function of it (a test renamed or removed; of
    ``test_name[param]`` the function is checked)."""
    here = os.path.dirname(__file__)
    stale = []
    for marker, keys in TIERS.items():
        for key in sorted(keys):
            file, _, test = key.partition("::")
            test = test.partition("[")[0]
            path = os.path.join(here, file)
            if not os.path.isfile(path):
                stale.append(f"{marker}: {key} (no such file)")
                continue
            if test:
                with open(path, encoding="utf-8") as f:
                    tree = ast.parse(f.read())
                if test not in {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}:
                    stale.append(f"{marker}: {key} (no such test)")
    return stale


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    stale = _stale_tiers()
    if stale:
        raise pytest.UsageError("tests/conftest.py TIERS names tests that do not exist: " + "; ".join(stale))
    for item in items:
        file, function = item.path.name, getattr(item, "originalname", item.name)
        for marker, keys in TIERS.items():
            if {file, f"{file}::{function}", f"{file}::{item.name}"} & keys:
                item.add_marker(marker)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for the page servers the tests start)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


WALL = 0.1
HEIGHT = 2.5


def box_room(x0: float, y0: float, x1: float, y1: float, room_id: int = 0, kind: str = "living room") -> Room:
    return Room(id=room_id, type=kind, polygon=((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def outer_walls(x0: float, y0: float, x1: float, y1: float) -> list[Box]:
    """Four walls whose inner faces lie on the rectangle's edges."""
    t = WALL
    return [
        Box(x0 - t, y0 - t, 0, x1 + t, y0, HEIGHT, color=(0.9, 0.1, 0.1)),
        Box(x0 - t, y1, 0, x1 + t, y1 + t, HEIGHT, color=(0.1, 0.9, 0.1)),
        Box(x0 - t, y0, 0, x0, y1, HEIGHT, color=(0.1, 0.1, 0.9)),
        Box(x1, y0, 0, x1 + t, y1, HEIGHT, color=(0.9, 0.9, 0.1)),
    ]


@pytest.fixture
def empty_room() -> Scene:
    """One 8 m x 6 m room, nothing inside: open floor."""
    return Scene(name="test-empty", walls=tuple(outer_walls(0, 0, 8, 6)), rooms=(box_room(0, 0, 8, 6),))


@pytest.fixture
def two_rooms() -> Scene:
    """Two 5 m x 4 m rooms side by side; the wall between them (x = 5) has a 0.9 m door at y in [0.3, 1.2]."""
    walls = outer_walls(0, 0, 10, 4)
    walls += [Box(4.95, 0, 0, 5.05, 0.3, HEIGHT), Box(4.95, 1.2, 0, 5.05, 4, HEIGHT)]
    return Scene(
        name="test-two-rooms",
        walls=tuple(walls),
        obstacles=(Box(1.0, 2.5, 0, 2.0, 3.5, 0.5, label="bed"), Box(7.5, 3.0, 0, 9.5, 3.6, 2.0, label="wardrobe")),
        rooms=(box_room(0, 0, 5, 4, 0, "bedroom"), box_room(5, 0, 10, 4, 1, "kitchen")),
    )


@pytest.fixture
def thin_wall_room() -> Scene:
    """A 10 m x 10 m room with a thin wall from (5, 0) up to (5, 6): paths from left to right go round its end."""
    walls = outer_walls(0, 0, 10, 10) + [Box(4.99, 0, 0, 5.01, 6.0, HEIGHT)]
    return Scene(name="test-thin-wall", walls=tuple(walls), rooms=(box_room(0, 0, 10, 10),))


def make_episode(scene: Scene, start: tuple[float, float], heading: float, goal: tuple[float, float]):
    """An episode in a test scene, with its true geodesic distance."""
    import math

    from skena_bench.dataset import Episode
    from skena_bench.nav import geodesic_distance

    grid = scene.navigability()
    return Episode(
        episode_id=f"{scene.name}:test",
        scene_id=scene.name,
        start_position=start,
        start_heading=heading,
        goal_position=goal,
        geodesic_distance=geodesic_distance(grid, start, goal),
        euclidean_distance=math.dist(start, goal),
        rooms=tuple(sorted({grid.room_at(*start), grid.room_at(*goal)})),
    )


def env_at(scene: Scene, start: tuple[float, float], heading: float, goal: tuple[float, float], **kwargs):
    """A ``SkeNaEnv(**kwargs)`` reset on an episode in ``scene``; (env, obs, info)."""
    from skena_bench.env import SkeNaEnv

    env = SkeNaEnv(**kwargs)
    obs, info = env.reset(seed=0, options={"episode": make_episode(scene, start, heading, goal), "scene": scene})
    return env, obs, info


def centre_depth(obs) -> float:
    """Mean depth of the 2 x 2 pixels at the image centre, metres."""
    d = obs["depth"][..., 0]
    h, w = d.shape
    return float(d[h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1].mean())


def cube_mesh_scene() -> Scene:
    """A 1 m cube as a triangle mesh, beside one wall box."""
    v = np.array([[x, y, z] for z in (0, 1) for y in (1, 2) for x in (1, 2)], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return Scene(name="mesh", meshes=(Mesh(v, f),), walls=(Box(-0.1, -0.1, 0, 4, 0, 2),))


def user_drawing(blue: int = 1, purple: int = 1, arrow: bool = True) -> np.ndarray:
    """A drawing as a user makes one, RGB 400 x 300: two rooms, ``blue`` start discs (arrows up), ``purple`` goals."""
    from skena_bench.sketch import GOAL_COLOR, START_COLOR

    img = np.full((300, 400, 3), 255, np.uint8)
    cv2.rectangle(img, (30, 30), (370, 270), (20, 20, 20), 3)
    cv2.line(img, (200, 30), (200, 120), (20, 20, 20), 3)
    for k in range(blue):
        centre = (80 + 60 * k, 220)
        cv2.circle(img, centre, 9, START_COLOR, -1)
        if arrow:
            cv2.arrowedLine(img, centre, (centre[0], centre[1] - 35), START_COLOR, 4)  # pointing up
    for k in range(purple):
        cv2.circle(img, (320 - 50 * k, 70), 9, GOAL_COLOR, -1)
    return img


def write(directory, name: str, data) -> str:
    """``data`` (text, or JSON-ready) written to ``directory/name``, the folder made if need be; the path."""
    import json

    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


def evaluate(tmp_path, name: str = "r.json", **kwargs):
    """The runner's results for ``EvalConfig(**kwargs)`` on val_unseen_high at 32 px, written to ``tmp_path/name``;
    in one worker unless ``workers`` is given (so what agents write to a shared log comes in episode order)."""
    from skena_bench.eval.runner import EvalConfig, run_eval

    settings = {"split": "val_unseen_high", "out": str(tmp_path / name), "resolution": 32, "workers": 1, **kwargs}
    config = EvalConfig(**settings)
    return run_eval(config, progress=False)[0]


def write_agent(tmp_path, body: str, name: str = "agent.py"):
    """An agent file written from ``body`` (dedented); its path."""
    import textwrap

    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` is running (not gone, not a zombie), from /proc (Linux)."""
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")
