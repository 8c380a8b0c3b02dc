"""Reading a learned baseline's checkpoint: one error type and one message shape for the agents and the exports.

A checkpoint is what a trainer saves (``RUN/model.pt``) or an export ships (``weights/<agent>.pt``, float16): a dict
with the model's ``config`` (the dataclass's fields), its ``model`` state dict and an optional ``meta``. Whatever
fails is a ``CheckpointError`` saying either ``no checkpoint at PATH; HINT`` or ``PATH is not a KIND checkpoint
(WHY)``. Kept apart from ``training.py`` so that an agent never imports the trainers' plumbing, and free of any model
so that importing it builds none.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from skena_bench.errors import UserError


class CheckpointError(UserError, ValueError):
    """A checkpoint that is missing, broken, or of another model."""


def not_a_checkpoint(path: Path, kind: str, why: str) -> CheckpointError:
    """The error for a file at ``path`` that is no ``kind`` checkpoint, ``why`` said in brackets."""
    return CheckpointError(f"{path} is not a {kind} checkpoint ({why})")


def read_checkpoint(path: str | Path, kind: str, hint: str) -> dict[str, Any]:
    """The saved dict at ``path`` (loaded on the CPU, tensors only: ``weights_only``), with its ``config`` and
    ``model`` dicts; ``kind`` names the model in the error ("SkeNavigator"), ``hint`` says how to make one."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}; {hint}")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated file, another format, pickled code that weights_only refuses
        raise not_a_checkpoint(path, kind, f"{type(exc).__name__}: {exc}") from None
    if not isinstance(saved, dict) or not all(isinstance(saved.get(key), dict) for key in ("config", "model")):
        raise not_a_checkpoint(path, kind, "it holds no config and model dicts")
    return saved


def load_model(path: str | Path, kind: str, hint: str, config_cls: type, net_cls: type) -> tuple[dict, Any, Any]:
    """(the saved dict, its ``config_cls`` config, the ``net_cls`` net in float32 and eval mode) of the checkpoint at
    ``path`` (``read_checkpoint``); a config from another version or weights that do not fit are a CheckpointError."""
    path = Path(path)
    saved = read_checkpoint(path, kind, hint)
    try:
        config = config_cls(**saved["config"])
        net = net_cls(config)
        net.load_state_dict({k: v.float() for k, v in saved["model"].items()})
    except Exception as exc:  # another model's checkpoint, a config from another version
        raise not_a_checkpoint(path, kind, f"{type(exc).__name__}: {exc}") from None
    return saved, config, net.eval()
