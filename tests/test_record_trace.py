"""--record with an agent that has a trace(): the trace file, its picture and the goal error by step."""

import json

import cv2
import numpy as np
import pytest

from skena_bench.core import file_stem
from skena_bench.dataset.store import Dataset
from skena_bench.env import SkeNaEnv
from skena_bench.errors import InvalidArgument
from skena_bench.eval.record import TRACE_FORMAT, EpisodeRecorder, goal_error_by_step
from skena_bench.sketch.topdown import View
from tests.conftest import env_at, evaluate, write_agent

SPLIT = "val_unseen_high"
ERROR_DIRECTIONS = 7
"""The tracer's prediction at step k is off by error(j, k) in direction 2 pi k / 7: its errors are known exactly."""


def error(j: int, k: int) -> float:
    """How far the tracer's predicted goal is from the true one at act() call k of split episode j, metres."""
    return 0.5 + 0.25 * k + j


TRACER = """
    import math
    import os

    import numpy as np


    class Tracer:
        name = "tracer"

        def reset(self, start):
            from skena_bench.dataset.store import Dataset  # the start holds only the id: the test looks it up

            e = next(e for e in Dataset().split("val_unseen_high").episodes if e.episode_id == start.episode_id)
            self.j = int(e.episode_id.split("-")[-1])
            (sx, sy), (gx, gy), h = e.start_position, e.goal_position, e.start_heading
            c, s = math.cos(h), math.sin(h)  # the true goal in the start frame: only to make known errors
            self.goal = (c * (gx - sx) + s * (gy - sy), -s * (gx - sx) + c * (gy - sy))
            self.goals, self.other = [], []

        def act(self, obs):
            k = len(self.goals)
            off, angle = 0.5 + 0.25 * k + self.j, 2 * math.pi * k / 7
            goal = [self.goal[0] + off * math.cos(angle), self.goal[1] + off * math.sin(angle)]
            self.goals.append(None if (self.j, k) == (0, 1) else np.array(goal))  # no prediction at one step
            self.other.append(np.float32(k / 2))
            return 0 if k == 2 + self.j else (1, 2, 1, 3)[k % 4]

        def trace(self):
            if os.environ.get("TRACER_LOG"):
                with open(os.environ["TRACER_LOG"], "a") as f:
                    f.write(f"{self.j}\\n")
            if self.j == 2:
                raise RuntimeError("no trace today")
            if self.j == 3:
                return self.goals  # not a dict
            return {"goal": self.goals, "confidence": self.other, "flat": np.arange(len(self.goals))}
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A recorded run of the tracer on the split's first 4 episodes: (results, record directory, log)."""
    tmp = tmp_path_factory.mktemp("trace")
    path = write_agent(tmp, TRACER)
    log = tmp / "trace_calls.txt"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TRACER_LOG", str(log))
        results = evaluate(tmp, agent=f"{path}:Tracer", episodes=4, record=str(tmp / "rec"))
        evaluate(tmp, "unrecorded.json", agent=f"{path}:Tracer", episodes=1)
    return results, tmp / "rec", log


def test_the_trace_file_holds_the_path_the_true_goal_and_the_trace(recorded):
    results, rec, log = recorded
    episodes = Dataset().split(SPLIT).episodes
    env = SkeNaEnv(split=SPLIT, resolution=32, renderer="fast")
    for j in (0, 1):
        record = results["episodes"][j]
        data = json.loads((rec / f"{file_stem(record['episode_id'])}.json").read_text())
        _, info = env.reset(options={"episode_index": j})
        assert data["format"] == TRACE_FORMAT and data["episode_id"] == episodes[j].episode_id
        assert data["record"] == record and data["trace_error"] is None
        assert data["goal"]["world"] == pytest.approx(list(episodes[j].goal_position))
        assert data["goal"]["start_frame"] == pytest.approx(info["goal"].tolist(), abs=1e-5)
        steps = record["steps"]
        assert steps == 3 + j and len(data["trace"]["goal"]) == steps  # one entry per act() call
        assert data["trace"]["confidence"] == [k / 2 for k in range(steps)]
        assert data["trace"]["flat"] == list(range(steps))
        world, local = data["path"]["world"], data["path"]["start_frame"]
        assert len(world) == len(local) == steps + 1  # before every act() call, and the end
        assert world[0] == pytest.approx([*episodes[j].start_position, episodes[j].start_heading])
        assert local[0] == pytest.approx([0.0, 0.0, 0.0])
        assert world[-1][:2] == pytest.approx(list(_final_position(env, j, steps)))
    assert (
        json.loads((rec / f"{file_stem(results['episodes'][0]['episode_id'])}.json").read_text())["trace"]["goal"][1]
        is None
    )
    env.close()


def _final_position(env: SkeNaEnv, j: int, steps: int) -> tuple[float, float]:
    """Where the tracer's actions end episode j, replayed in the env."""
    env.reset(options={"episode_index": j})
    for k in range(steps):
        env.step(0 if k == 2 + j else (1, 2, 1, 3)[k % 4])
    return env.position


def test_a_failing_or_malformed_trace_is_noted_and_never_fails_the_episode(recorded):
    results, rec, log = recorded
    assert all(r["error"] is None for r in results["episodes"])
    files = {j: json.loads((rec / f"{file_stem(results['episodes'][j]['episode_id'])}.json").read_text())
             for j in (2, 3)}  # fmt: skip
    assert "trace() failed: RuntimeError: no trace today" in files[2]["trace_error"]
    assert "trace() returned a list; return a dict of per-step lists" in files[3]["trace_error"]
    assert files[2]["trace"] == files[3]["trace"] == {}
    # trace() is called once per recorded episode, and never without --record
    assert log.read_text().split() == ["0", "1", "2", "3"]


def test_goal_error_by_step_from_the_trace_files(recorded):
    _, rec, _ = recorded
    (rec / "notes.json").write_text('{"not": "a trace"}')  # other files in the directory are ignored
    table = goal_error_by_step(rec, [0, 1, 2, 3, 4, 100])
    # episodes 0 and 1 hold goals (episode 0 none at step 1); episode j acts 3 + j times
    expected = {0: [error(0, 0), error(1, 0)], 1: [error(1, 1)], 2: [error(0, 2), error(1, 2)], 3: [error(1, 3)],
                4: [], 100: []}  # fmt: skip
    assert [row["step"] for row in table] == [0, 1, 2, 3, 4, 100]
    for row in table:
        want = expected[row["step"]]
        assert row["episodes"] == len(want)
        assert row["mean_error"] == (pytest.approx(float(np.mean(want)), abs=1e-5) if want else None)
    assert goal_error_by_step(rec)[0]["step"] == 0  # the default steps: 0, 25, 50, 100, 200
    with pytest.raises(InvalidArgument, match="step -1"):
        goal_error_by_step(rec, [-1])
    with pytest.raises(InvalidArgument, match="not a directory"):
        goal_error_by_step(rec / "missing")


def test_the_picture_draws_the_predicted_goals_and_the_true_goal(two_rooms, tmp_path):
    recorder = EpisodeRecorder(tmp_path)
    env, obs, _ = env_at(two_rooms, (1.0, 1.0), 0.0, (8.0, 1.0), resolution=32, renderer="fast")
    poses = [(*env.position, env.yaw)]
    for action in (1, 1, 1, 1):
        env.step(action)
        poses.append((*env.position, env.yaw))
    record = {"episode_id": env.episode.episode_id, "index": 0, "seed": 0, "success": 0.0, "error": None,
              "spl": 0.0, "dtg": env.measure.distance_to_goal, "steps": 4, "collisions": 0}  # fmt: skip
    goals = [[2.0, 2.0], [3.0, -0.5], [5.5, 2.0], [7.0, 0.0]]  # start frame = world - (1, 1) here (heading 0)
    recorder(env, record, [obs["depth"]], poses=poses, trace={"goal": goals})
    image = cv2.cvtColor(cv2.imread(str(tmp_path / f"{file_stem(record['episode_id'])}.png")), cv2.COLOR_BGR2RGB)
    banner = image.shape[0] - 512
    assert banner > 40  # the legend lines under the usual one
    view = View.fit(two_rooms.bounds(), 512)

    def pixel(x, y):
        col, row = (int(round(float(v))) for v in view.px(x, y))
        return image[banner + row, col].astype(int)

    colors = [pixel(1.0 + gx, 1.0 + gy) for gx, gy in goals[:3]]
    early, late = colors[0], colors[2]
    assert early[2] > early[0] and late[0] > late[2]  # coloured by step: blue first, orange-red last
    assert not any(np.all(c > 235) for c in colors)  # and drawn (not the white or light floor)
    assert np.all(pixel(8.0, 1.0) < 40)  # the true goal: a black cross
    legend = image[:banner]
    assert (np.abs(legend.astype(int) - late).sum(axis=2) < 30).any()  # the colour bar's late end


def test_agents_without_trace_keep_todays_pictures(tmp_path):
    evaluate(tmp_path, agent="random", episodes=1, record=str(tmp_path / "rec"))
    files = list((tmp_path / "rec").iterdir())
    assert [p.suffix for p in files] == [".png"]
    assert cv2.imread(str(files[0])).shape == (40 + 512, 2 * 512 + 8, 3)
