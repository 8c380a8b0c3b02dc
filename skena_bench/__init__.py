"""skena-bench: sketch-map navigation (SkeNa) without Habitat.

Importing the package registers the environment with gymnasium: ``skena/SkeNa-v2`` runs task v2, the paper's
(the sketch shows the start and goal markers only), ``skena/SkeNa-v1`` task v1 (the start heading given too).
"""

import gymnasium

from skena_bench.config import TASK_VERSION, TASK_VERSIONS, TaskConfig

__version__ = "0.1.0"
ENV_IDS = {version: f"skena/SkeNa-v{version}" for version in TASK_VERSIONS}
"""The registered id of each task version's env."""
ENV_ID = ENV_IDS[TASK_VERSION]
"""The default env: the default task's (v2, the paper's)."""

for _version, _id in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point="skena_bench.env:SkeNaEnv", kwargs={"task_version": _version})

__all__ = ["ENV_ID", "ENV_IDS", "TASK_VERSION", "TASK_VERSIONS", "TaskConfig", "__version__"]
