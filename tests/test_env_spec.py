"""One description of a run: EnvSpec checked once, in the env's words and the command line's; the split parsed
once; the sources and scene sources as tables; the configs that derive from EnvSpec."""

import argparse
import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import skena_bench  # noqa: F401 - registers skena/SkeNa-v1
from skena_bench.core import SketchStyle
from skena_bench.dataset.manifest import DatasetError, SceneEntry
from skena_bench.dataset.scene_sources import PROCEDURAL, SCENE_SOURCES
from skena_bench.dataset.splits import SPLITS, VAL_SPLITS, Split
from skena_bench.demos.config import DemoConfig
from skena_bench.env import SkeNaEnv
from skena_bench.env_spec import EnvSpec, RewardConfig, SettingError
from skena_bench.errors import InvalidArgument, RunError
from skena_bench.eval.config import EvalConfig
from skena_bench.options import add_dataclass_options, field_docs, from_options
from skena_bench.sources import SOURCES, GivenEpisodes, source_name
from tests.conftest import make_episode


def test_a_split_is_parsed_once_into_its_group_and_style():
    split = Split("val_unseen_high")
    assert split == "val_unseen_high" and f"{split}" == "val_unseen_high"
    assert (split.group, split.style, split.is_val, split.unseen) == ("val_unseen", SketchStyle.HIGH, True, True)
    assert (Split.TRAIN.group, Split.TRAIN.style, Split.TRAIN.is_val) == ("train", None, False)
    assert ("train", *VAL_SPLITS) == SPLITS and all(type(s) is str for s in SPLITS)
    with pytest.raises(InvalidArgument, match="unknown split 'val_unseen'. Did you mean 'val_unseen_low'"):
        Split("val_unseen")


@pytest.mark.parametrize(
    ("settings", "keyword", "option"),
    [
        ({"resolution": 16}, "camera width=16 is outside 32..640", "--resolution 16 / --sketch-size None: camera"),
        ({"resolution": 64.5}, "resolution=64.5; give an integer", "--resolution 64.5: give a whole number"),
        ({"sketch_size": 0}, "sketch_size=0; give an integer", "--sketch-size 0: give a whole number"),
        ({"renderer": "fast", "rgb": True}, "renderer='fast' renders depth only", "--rgb with --renderer fast"),
        ({"split": "train", "sketch_shuffle": True}, "sketch_shuffle=True with split='train'",
         "--sketch-shuffle with --split train"),
        ({"split": "train", "user_sketches": "."}, "user_sketches with split='train'",
         "--user-sketches with --split train"),
        ({"sketch_style": "medium"}, "sketch_style='medium'; choose", "--sketch-style 'medium'; choose"),
    ],
)  # fmt: skip
def test_a_setting_no_env_can_use_is_refused_once_in_the_words_of_who_made_it(settings, keyword, option, tmp_path):
    with pytest.raises(SettingError, match=keyword) as refused:
        EnvSpec(**settings)
    assert refused.value.option_message.startswith(option)
    with pytest.raises(ValueError, match=keyword):
        SkeNaEnv(**settings)
    with pytest.raises(RunError, match=option.replace("(", r"\(")):
        EvalConfig(agent="random", **{"split": "val_seen_low", **settings})


def test_the_other_settings_are_refused_as_they_were():
    with pytest.raises(InvalidArgument, match="unknown renderer 'fats'"):
        EnvSpec(renderer="fats")
    with pytest.raises(InvalidArgument, match="Did you mean 'paper'"):
        EnvSpec(reward="papr")
    with pytest.raises(InvalidArgument, match="scene_seeds is empty"):
        EnvSpec(scene_seeds=())
    with pytest.raises(TypeError, match="env_spec or the settings"):
        SkeNaEnv(env_spec=EnvSpec(), resolution=32)


def test_the_env_and_gymnasium_make_go_through_the_spec():
    spec = EnvSpec(renderer="fast", resolution=[48, 32], sketch_size=64, scene_seeds=[3])
    assert spec.resolution == (48, 32) and spec.scene_seeds == (3,)
    assert spec.task_config().camera.width == 48 and spec.task_config().sketch_size == 64
    made = gym.make("skena/SkeNa-v2", env_spec=spec).unwrapped  # the id's task version fills the spec's unset one
    keywords = SkeNaEnv(renderer="fast", resolution=(48, 32), sketch_size=64, scene_seeds=(3,), task_version="2")
    assert made.env_spec == keywords.env_spec == dataclasses.replace(spec, task_version="2")
    assert made.observation_space == keywords.observation_space
    a, _ = made.reset(seed=4)
    b, _ = keywords.reset(seed=4)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    made.close()
    keywords.close()


def test_eval_and_demo_configs_derive_from_the_spec_and_their_identity_from_its_fields():
    config = EvalConfig(agent="random", split="val_seen_low", renderer="fast", resolution=32)
    assert isinstance(config, EnvSpec) and isinstance(config.split, Split)
    assert config.env_spec() == EnvSpec(split="val_seen_low", renderer="fast", resolution=32)
    assert set(config.identity()) == {
        "agent", "split", "episodes", "seed", "renderer", "resolution", "sketch_size", "rgb", "checkpoint", "data",
        "sketch_shuffle", "user_sketches", "step_timeout", "episode_timeout", "init_timeout", "allow_modified_data",
        "task_version",
    }  # fmt: skip
    assert config.identity()["split"] == "val_seen_low" and type(config.identity()["split"]) is str
    resolved = config.for_agent({"sketch_size": 128, "rgb": False})
    assert (resolved.resolution, resolved.sketch_size, resolved.rgb) == (32, 128, False)
    assert resolved.task_config().sketch_size == 128 and resolved.identity()["sketch_size"] == 128
    demos = DemoConfig(out="x")
    assert (demos.split, demos.renderer, demos.resolution, demos.sketch_size, demos.rgb) == ("train", "fast", 64, 256,
                                                                                            False)  # fmt: skip
    with pytest.raises(InvalidArgument, match="--rgb with --renderer fast"):
        DemoConfig(out="x", rgb=True)
    with pytest.raises(InvalidArgument, match="expert_labels=True: a collection"):
        DemoConfig(out="x", expert_labels=True)


def test_command_line_options_come_from_the_fields_inherited_and_declared():
    docs = field_docs(DemoConfig)
    assert docs["renderer"] == field_docs(EnvSpec)["renderer"]  # redeclared for its default, documented once
    assert docs["resolution"] == "Depth camera resolution (square)."
    parser = argparse.ArgumentParser()
    add_dataclass_options(parser, DemoConfig, skip=("reward", "expert_labels", "sketch_shuffle", "user_sketches"))
    dests = {a.dest for a in parser._actions}
    assert {"split", "renderer", "resolution", "sketch_style", "out"} <= dests
    assert not dests & {"reward", "expert_labels", "task", "odometry_noise", "scene_seeds", "constraints"}
    args = parser.parse_args(["--out", "x", "--split", "val_seen_low", "--sketch-style", "low", "--rgb",
                              "--renderer", "tiny"])  # fmt: skip
    config = from_options(DemoConfig, args)
    assert (config.split, config.sketch_style, config.rgb, config.expert_labels) == ("val_seen_low", "low", True, False)
    with pytest.raises(SystemExit):
        parser.parse_args(["--out", "x", "--sketch-style", "medium"])


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainerArgs(EnvSpec):
    """A trainer's arguments as they derive from EnvSpec: the env's settings with a trainer's defaults, then its own."""

    out: str
    """Run directory."""
    split: Split | None = Split.TRAIN
    renderer: str = "fast"
    reward: str | RewardConfig | None = "paper"
    expert_labels: bool = True
    seed: int = 0
    """Seed of every generator."""


def test_a_trainers_args_derive_from_the_spec_with_their_own_defaults():
    parser = argparse.ArgumentParser()
    add_dataclass_options(parser, TrainerArgs, skip=("sketch_shuffle", "user_sketches"))
    args = TrainerArgs(**vars(parser.parse_args(["--out", "run", "--seed", "3", "--sketch-style", "high"])))
    assert (args.split, args.renderer, args.reward, args.expert_labels) == ("train", "fast", "paper", True)
    assert args.seed == 3
    spec = args.env_spec(resolution=64, sketch_size=128)  # the model's sizes
    assert spec == EnvSpec(split="train", renderer="fast", reward="paper", expert_labels=True, sketch_style="high",
                           resolution=64, sketch_size=128)  # fmt: skip
    assert spec.reward_config == RewardConfig.paper()


def test_each_spec_picks_its_source_from_the_table():
    assert set(SOURCES) == {"val", "user", "train", "fresh"}
    assert source_name(EnvSpec()) == "fresh" and source_name(EnvSpec(split="train")) == "train"
    assert source_name(EnvSpec(split="val_seen_low")) == "val"
    assert source_name(EnvSpec(split="val_seen_low", user_sketches=".")) == "user"


def test_given_episodes_are_played_in_order(empty_room, two_rooms):
    first = make_episode(empty_room, (1.0, 3.0), 0.0, (4.0, 3.0))
    second = make_episode(two_rooms, (1.0, 1.0), 0.0, (8.0, 1.0))
    env = SkeNaEnv(renderer="fast", resolution=32, source=GivenEpisodes([first, second], [empty_room, two_rooms]))
    played = [env.reset(seed=0)[1]["episode_id"] for _ in range(3)]
    assert played == [first.episode_id, second.episode_id, first.episode_id] and env.scene is empty_room
    env.reset(options={"episode_index": 1})
    assert env.episode is second and env.dataset is None
    env.close()


def test_scene_sources_are_one_table_for_the_builder_and_the_store():
    assert set(SCENE_SOURCES) == {"procedural", "imported"}
    scene = PROCEDURAL.scene(0)
    entry = SceneEntry(seed=0, group="seen", content_hash=scene.content_hash(), rooms=1, floor_area=1.0)
    assert entry.source == "procedural" and dataclasses.replace(entry, file="scenes/a.json.gz").source == "imported"
    assert SCENE_SOURCES[entry.source]().restore(None, "proc-00000", entry).content_hash() == scene.content_hash()
    with pytest.raises(DatasetError, match="regenerated with hash"):
        SCENE_SOURCES["procedural"]().restore(None, "x", dataclasses.replace(entry, content_hash="0" * 64))
