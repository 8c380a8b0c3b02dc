"""The SB3 features extractor: what it reads from each key, its policy kwargs, and PPO training with it."""

import importlib
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.vec_env import VecTransposeImage

from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS
from skena_bench.env import SkeNaEnv
from skena_bench.sb3 import SkeNaExtractor, skena_policy_kwargs


def policy_space(space: spaces.Dict) -> spaces.Dict:
    """The observation space a SB3 policy sees: uint8 images transposed by VecTransposeImage."""
    return spaces.Dict(
        {k: VecTransposeImage.transpose_space(s) if s.dtype == np.uint8 else s for k, s in space.spaces.items()}
    )


def batch(space: spaces.Dict, n: int = 3, seed: int = 0) -> dict[str, np.ndarray]:
    space.seed(seed)
    return {k: np.stack([s.sample() for _ in range(n)]) for k, s in space.spaces.items()}


def as_sb3_gives_it(obs: dict[str, np.ndarray], space: spaces.Dict, normalize_images: bool = True):
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    return preprocess_obs(tensors, space, normalize_images=normalize_images)


def copy_of(extractor: SkeNaExtractor, space: spaces.Dict, **kwargs) -> SkeNaExtractor:
    other = SkeNaExtractor(space, **kwargs)
    other.load_state_dict(extractor.state_dict())
    return other


@pytest.mark.parametrize("rgb", [False, True])
def test_reads_each_key_as_sb3_hands_it_over(rgb):
    env_space = SkeNaEnv(resolution=128, rgb=rgb, task_version="1").observation_space  # no world before reset
    space = policy_space(env_space)
    extractor = SkeNaExtractor(space)
    obs = batch(env_space)
    transposed = {k: np.transpose(v, (0, 3, 1, 2)) if v.dtype == np.uint8 else v for k, v in obs.items()}
    features = extractor(as_sb3_gives_it(transposed, space))
    assert features.shape == (3, extractor.features_dim) == (3, 2 * 128 + 10)
    assert extractor.view_cnn[0][0].in_channels == (4 if rgb else 1)
    # The same weights on an env that was not transposed, and with SB3's division by 255 left to the extractor
    untransposed = copy_of(extractor, env_space)
    assert th.allclose(untransposed(as_sb3_gives_it(obs, env_space)), features, atol=1e-5)
    raw = copy_of(extractor, space, normalize_images=False)
    assert th.allclose(raw(as_sb3_gives_it(transposed, space, normalize_images=False)), features, atol=1e-5)


def test_the_depth_is_read_in_units_of_the_maximum_depth():
    env_space = SkeNaEnv(resolution=64).observation_space
    extractor = SkeNaExtractor(env_space)
    obs = as_sb3_gives_it(batch(env_space), env_space)
    seen = []
    hook = extractor.view_cnn.register_forward_hook(lambda _m, inputs, _out: seen.append(inputs[0]))
    extractor(obs)
    hook.remove()
    assert seen[0].shape == (3, 1, 64, 64)
    assert th.allclose(seen[0][:, 0], obs["depth"][..., 0] / 5.0)


def test_policy_kwargs_merge_and_keep_the_image_scaling_in_one_place():
    kwargs = skena_policy_kwargs(net_arch=[32], features_extractor_kwargs={"image_size": 48})
    assert kwargs["features_extractor_class"] is SkeNaExtractor and kwargs["net_arch"] == [32]
    # SB3 leaves the uint8 images alone and the extractor divides them, once
    assert kwargs["normalize_images"] is False
    assert kwargs["features_extractor_kwargs"] == {"image_size": 48, "cnn_features": 128, "normalize_images": False}
    assert skena_policy_kwargs(normalize_images=True)["features_extractor_kwargs"]["normalize_images"] is True
    with pytest.raises(ValueError, match="must equal the policy's normalize_images"):
        skena_policy_kwargs(features_extractor_kwargs={"normalize_images": True})


def test_refuses_a_space_that_is_not_skenas():
    space = spaces.Dict({"depth": spaces.Box(0, 5, (32, 32, 1), np.float32)})
    with pytest.raises(ValueError, match="lacks sketch, sketch_start, sketch_goal, pose"):
        SkeNaExtractor(space)
    with pytest.raises(ValueError, match="image_size=32; the CNN needs at least 36 pixels"):
        SkeNaExtractor(SkeNaEnv().observation_space, image_size=32)


@pytest.fixture
def one_torch_thread():
    """One intra-op thread: on a busy 2-core machine two threads make a batch-1 forward ~50x slower."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


def test_ppo_learns_saves_loads_and_predicts(tmp_path, one_torch_thread):
    env = SkeNaEnv(renderer="fast", resolution=32, scene_seeds=SEEN_SCENE_SEEDS[:2])  # scenes stay cached
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=2, seed=0,
                policy_kwargs=skena_policy_kwargs())  # fmt: skip
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(192)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert sum(p.numel() for p in model.policy.parameters()) < 300_000
    path = tmp_path / "ppo.zip"
    model.save(path)
    assert path.stat().st_size < 5_000_000  # the out-of-the-box MultiInputPolicy saves 183 MB here
    loaded = PPO.load(path)
    obs, _ = env.reset(seed=1)
    action, _ = loaded.predict(obs, deterministic=True)
    assert action.shape == () and env.action_space.contains(int(action))
    assert np.array_equal(action, model.predict(obs, deterministic=True)[0])
    actions, _ = loaded.predict({k: np.stack([v, v]) for k, v in obs.items()})
    assert actions.shape == (2,)
    env.close()


def test_importing_it_without_the_baselines_extra_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.delitem(sys.modules, "skena_bench.sb3")
    with pytest.raises(
        ModuleNotFoundError, match=r"skena_bench.sb3 needs torch.*pip install \"skena-bench\[baselines\]\""
    ):
        importlib.import_module("skena_bench.sb3")


def test_the_baselines_models_load_without_stable_baselines3_and_without_each_other():
    """Their shared pieces live in skena_baselines.common and skena_bench.torch_layers (torch only)."""
    code = """
import sys
sys.modules["stable_baselines3"] = None  # as if it were not installed: importing it raises
from skena_baselines.skenavigator.model import ModelConfig, SkeNavigatorNet
SkeNavigatorNet(ModelConfig())
assert "skena_baselines.flodiff.model" not in sys.modules
del sys.modules["skena_baselines.skenavigator.model"]
from skena_baselines.flodiff.model import FloDiffConfig, FloDiffNet
FloDiffNet(FloDiffConfig())
assert "skena_baselines.skenavigator.model" not in sys.modules
assert "skena_bench.sb3" not in sys.modules
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
