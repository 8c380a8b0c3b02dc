"""The simulator: PyBullet collision world, the agent body and its renderers.

Names are loaded on first use, so importing ``skena_bench.sim.renderer`` (the renderer
table, which the CLI reads) does not import PyBullet.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Frame": "skena_bench.sim.renderer",
    "Renderer": "skena_bench.sim.renderer",
    "make_renderer": "skena_bench.sim.renderer",
    "TinyCamera": "skena_bench.sim.camera",
    "EGLCamera": "skena_bench.sim.camera",
    "World": "skena_bench.sim.world",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'skena_bench.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
