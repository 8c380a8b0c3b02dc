"""Stable-baselines3 for SkeNa: a features extractor for the env's Dict observation, and policy kwargs that use it.

    from stable_baselines3 import PPO

    from skena_bench.sb3 import skena_policy_kwargs
    from skena_bench.vector import make_vec_env

    env = make_vec_env(1, "sb3-dummy", renderer="fast", resolution=64, sketch_size=64)
    model = PPO("MultiInputPolicy", env, policy_kwargs=skena_policy_kwargs())
    model.learn(10_000)

It needs the learning stack (``pip install "skena-bench[baselines]"``), so nothing else in skena_bench imports it.

What SB3 does to each key before the extractor sees it (``stable_baselines3/common/preprocessing.py`` and
``VecTransposeImage``), which the extractor relies on:

- ``sketch`` and ``rgb`` are uint8 Box(0, 255) images, so SB3 wraps the env in ``VecTransposeImage``: they arrive
  channel-first, (B, 3, H, W), and the policy's observation space says so. With the policy's
  ``normalize_images=True`` (SB3's default) ``preprocess_obs`` divides them by 255; ``skena_policy_kwargs`` turns that
  off and the extractor divides them itself after shrinking them, 16 times fewer pixels for a 256 px sketch.
- ``depth`` is float32 metres, which SB3 does not count as an image (its test wants uint8 in 0..255): it arrives as
  it left the env, (B, H, W, 1) in metres, only cast to float, never divided.
- The vectors (``sketch_start``, ``sketch_goal``, ``sketch_heading``, ``pose``) are only cast to float.

The extractor reads the layout of each image from the space it is given (SB3's channels-first test), so it also
works on an env that is not transposed, and its ``normalize_images`` must be the policy's (``skena_policy_kwargs``
keeps the two equal), so that uint8 images are divided by 255 exactly once.

For training, ``sketch_size=64`` (and ``resolution=64``) in the env saves more than any network can: SB3's rollout
buffer keeps every observation as float32, 786 KB a step for a 256 px sketch (1.6 GB per env at PPO's default
``n_steps=2048``) against 49 KB at 64 px, and copies it for every minibatch. On a busy two-core machine, also call
``torch.set_num_threads(1)``: two threads made a batch-1 forward of this extractor 50 times slower there.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces

from skena_bench.vector import learning_stack

with learning_stack("skena_bench.sb3"):
    import torch as th
    from stable_baselines3.common.preprocessing import is_image_space_channels_first
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch.nn import functional as F

    from skena_bench.torch_layers import MIN_IMAGE_SIZE, small_cnn

REQUIRED_KEYS = ("depth", "sketch", "sketch_start", "sketch_goal", "pose")
HEADING_KEY = "sketch_heading"
"""Read when the space has it (task v1); task v2 gives no heading."""
"""The keys of SkeNaEnv's observation that the extractor reads; ``rgb`` is read when present."""
POSE_SCALE = 10.0
"""Metres per unit of the pose's x and y as the network sees them (an apartment spans about ten metres)."""


class SkeNaExtractor(BaseFeaturesExtractor):
    """Features of a SkeNa observation: (B, 2 * cnn_features + vector size).

    - ``depth`` (divided by the space's maximum depth), with ``rgb`` stacked on as three more channels when present,
      resized to ``image_size`` square (averaging when larger, repeating pixels when smaller) through one small CNN;
    - ``sketch``, resized the same way, through another;
    - a vector of the markers and the odometry: ``sketch_start``, ``sketch_goal``, sin and cos of ``sketch_heading``
      (task v1 only),
      the pose's x and y over ``POSE_SCALE`` and sin and cos of its yaw, then any other key (from a user's wrapper)
      flattened.

    ``normalize_images`` is the policy's setting: True (SB3's default) when SB3 has already divided the uint8 images
    by 255, False when the extractor does it.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        image_size: int = 64,
        cnn_features: int = 128,
        normalize_images: bool = True,
    ):
        missing = [k for k in REQUIRED_KEYS if k not in observation_space.spaces]
        if missing:
            raise ValueError(
                f"SkeNaExtractor reads SkeNaEnv's observation; this space lacks {', '.join(missing)} "
                f"(it has {', '.join(observation_space.spaces)})"
            )
        if image_size < MIN_IMAGE_SIZE:
            raise ValueError(f"image_size={image_size}; the CNN needs at least {MIN_IMAGE_SIZE} pixels")
        space = observation_space.spaces
        self._view_keys = ("depth", "rgb") if "rgb" in space else ("depth",)
        self._heading = HEADING_KEY in space
        self._other_keys = tuple(k for k in space if k not in (*REQUIRED_KEYS, HEADING_KEY, "rgb"))
        vector_size = 2 + 2 + 2 * self._heading + 4 + sum(spaces.flatdim(space[k]) for k in self._other_keys)
        super().__init__(observation_space, features_dim=2 * cnn_features + vector_size)
        self.image_size = image_size
        self._channels_first = {k: is_image_space_channels_first(space[k]) for k in (*self._view_keys, "sketch")}
        self._max_depth = float(space["depth"].high.max())
        self._pixel_scale = 1.0 if normalize_images else 1.0 / 255.0
        self.view_cnn = small_cnn(1 + 3 * ("rgb" in space), image_size, cnn_features)
        self.sketch_cnn = small_cnn(3, image_size, cnn_features)

    def _image(self, obs: dict[str, th.Tensor], key: str) -> th.Tensor:
        """The key's images channel-first at ``image_size`` square."""
        x = obs[key] if self._channels_first[key] else obs[key].permute(0, 3, 1, 2)
        height, width = x.shape[-2:]
        size = self.image_size
        if height == width == size:
            return x
        if height == width and height % size == 0:
            # Block means as two sums over reshaped axes: on the CPU 2-4x faster than avg_pool2d or
            # interpolate(mode="area"), which matters at 256 px (a minibatch of sketches is 50 MB).
            f, (batch, channels) = height // size, x.shape[:2]
            rows = x.reshape(batch, channels, size, f, width).sum(3)
            return rows.reshape(batch, channels, size, size, f).sum(4) / (f * f)
        return F.interpolate(x, size=(size, size), mode="area")

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        view = [self._image(observations, "depth") / self._max_depth]
        if "rgb" in self._view_keys:
            view.append(self._image(observations, "rgb") * self._pixel_scale)
        sketch = self._image(observations, "sketch") * self._pixel_scale
        pose = observations["pose"]
        heading = observations[HEADING_KEY] if self._heading else None
        vector = [
            observations["sketch_start"],
            observations["sketch_goal"],
            *((th.sin(heading), th.cos(heading)) if heading is not None else ()),
            pose[:, :2] / POSE_SCALE,
            th.sin(pose[:, 2:]),
            th.cos(pose[:, 2:]),
            *(observations[k].flatten(1) for k in self._other_keys),
        ]
        return th.cat([self.view_cnn(th.cat(view, 1)), self.sketch_cnn(sketch), *vector], 1)


def skena_policy_kwargs(**overrides: Any) -> dict[str, Any]:
    """``policy_kwargs`` for SB3's ``"MultiInputPolicy"`` (PPO, A2C, DQN, ...) reading SkeNa through SkeNaExtractor.

    ``overrides`` are any policy kwargs (``net_arch=[128, 128]``, ...); ``features_extractor_kwargs`` is merged into
    the defaults (``{"image_size": 48}`` keeps ``cnn_features``). The policy's ``normalize_images`` is False unless
    overridden (the extractor divides the images by 255 after shrinking them), and the extractor's always follows it.
    """
    extractor = {"image_size": 64, "cnn_features": 128, **overrides.pop("features_extractor_kwargs", {})}
    normalize = overrides.get("normalize_images", False)
    if extractor.setdefault("normalize_images", normalize) != normalize:
        raise ValueError(
            "features_extractor_kwargs['normalize_images'] must equal the policy's normalize_images; set only "
            "normalize_images=... and skena_policy_kwargs passes it on"
        )
    return {
        "features_extractor_class": SkeNaExtractor,
        "features_extractor_kwargs": extractor,
        "normalize_images": normalize,
        **overrides,
    }
