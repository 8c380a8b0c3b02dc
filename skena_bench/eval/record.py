"""Episode pictures: the path walked over the true layout beside the sketch; optionally a depth GIF."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from skena_bench.core import file_stem
from skena_bench.env import SkeNaEnv


class EpisodeRecorder:
    """Writes ``DIR/<episode_id>.png`` (and ``.gif`` with ``gif=True``) after every episode."""

    def __init__(self, directory: str | Path, gif: bool = False, size: int = 512):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.gif = gif
        self.size = size

    def __call__(self, env: SkeNaEnv, record: dict[str, Any], depth_frames: list[np.ndarray]) -> None:
        name = file_stem(record["episode_id"])
        layout = env.topdown(self.size)
        sketch = cv2.resize(env.sketch_observation["sketch"], (self.size, self.size), interpolation=cv2.INTER_AREA)
        panel = np.concatenate([layout, np.full((self.size, 8, 3), 255, np.uint8), sketch], axis=1)
        banner = np.full((40, panel.shape[1], 3), 255, np.uint8)
        verdict = "SUCCESS" if record["success"] else ("ERROR" if record["error"] else "failure")
        text = (
            f"{record['episode_id']}  {verdict}  SPL {record['spl']:.2f}  DTG {record['dtg']:.2f} m  "
            f"steps {record['steps']}  collisions {record['collisions']}"
        )
        cv2.putText(banner, text, (10, 27), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (20, 20, 20), 1, cv2.LINE_AA)
        image = np.concatenate([banner, panel], axis=0)
        cv2.imwrite(str(self.directory / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        if self.gif and depth_frames:
            from PIL import Image

            lo, hi = env.task.camera.min_depth, env.task.camera.max_depth
            frames = []
            for depth in depth_frames:
                gray = np.uint8(255 * (np.clip(depth[..., 0], lo, hi) - lo) / (hi - lo))
                frames.append(Image.fromarray(cv2.applyColorMap(gray, cv2.COLORMAP_VIRIDIS)[..., ::-1]))
            frames[0].save(
                self.directory / f"{name}.gif", save_all=True, append_images=frames[1:], duration=120, loop=0
            )
