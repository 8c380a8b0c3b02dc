"""A minimal skena-bench agent plugin: walks forward, turns away from near walls, stops late."""

import numpy as np

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3


class WallFollower:
    name = "wall-follower"
    version = "0.1.0"

    def reset(self, start):
        self.rng = np.random.default_rng(start.seed)  # the agent owns its seeded generator
        self.steps_left = start.task.max_steps - 1

    def act(self, observation):
        self.steps_left -= 1
        if self.steps_left <= 0:
            return STOP
        depth = observation["depth"][..., 0]
        h, w = depth.shape
        ahead = float(np.median(depth[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]))  # metres, centre of view
        if ahead < 0.8:
            return TURN_LEFT if self.rng.random() < 0.5 else TURN_RIGHT
        return MOVE_FORWARD
