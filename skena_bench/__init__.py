"""skena-bench: sketch-map navigation (SkeNa) without Habitat.

Importing the package registers the environment ``skena/SkeNa-v1`` with gymnasium.
"""

import gymnasium

from skena_bench.config import TASK_VERSION, TaskConfig

__version__ = "0.1.0"
ENV_ID = "skena/SkeNa-v1"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="skena_bench.env:SkeNaEnv")

__all__ = ["ENV_ID", "TASK_VERSION", "TaskConfig", "__version__"]
