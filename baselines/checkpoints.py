"""Loading a learned baseline's checkpoint: one error type and one message shape for every agent.

Kept apart from ``training.py`` so an agent (evaluation) never imports the trainers' plumbing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from skena_bench.errors import UserError


class CheckpointError(UserError, ValueError):
    """A checkpoint that is missing, broken, or of another model."""


def load_model(checkpoint: str | None, default: Path, kind: str, train_hint: str, config_cls: type, net_cls: type):
    """(path, saved dict, config, float32 net in eval mode) of ``checkpoint`` (None: ``default``, the shipped one).

    ``kind`` names the model in the error ("a FloDiff checkpoint"), ``train_hint`` is the command that trains one.
    """
    import torch

    path = Path(checkpoint) if checkpoint is not None else default
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}; train one with `{train_hint}` and pass --checkpoint "
                              "RUN/model.pt")  # fmt: skip
    try:
        saved: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
        config = config_cls(**saved["config"])
        net = net_cls(config)
        net.load_state_dict({k: v.float() for k, v in saved["model"].items()})
    except Exception as exc:  # a truncated file, another model's checkpoint, a config from another version
        raise CheckpointError(f"{path} is not a {kind} checkpoint ({type(exc).__name__}: {exc})") from None
    return path, saved, config, net.eval()
