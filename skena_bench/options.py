"""Command-line options from typed things: one ``--option`` per dataclass field, booleans and numbers parsed as
what they mean. Used by the ``skena-bench`` command line and by the trainers' scripts."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import textwrap
import typing
from typing import Any

TRUE_WORDS, FALSE_WORDS = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_bool(text: str) -> bool:
    """An option's boolean: true/false, 1/0, yes/no, on/off (any case); anything else is refused."""
    word = text.strip().lower()
    if word in TRUE_WORDS or word in FALSE_WORDS:
        return word in TRUE_WORDS
    raise argparse.ArgumentTypeError(f"{text!r} is not a boolean; give one of {', '.join(TRUE_WORDS + FALSE_WORDS)}")


def parse_float(text: str) -> float:
    """A finite number (``inf`` and ``nan`` are refused: no option here means 'forever' by them)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (0 means no limit where one is allowed)")
    return value


OPTION_TYPES: dict[type, Any] = {float: parse_float}
"""How a dataclass field of a type is parsed from the command line, where ``type(text)`` would mislead."""


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (the string literal right after it), by field name."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:]):
        documented = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
        if documented and isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            docs[node.target.id] = " ".join(str(after.value.value).replace("``", "").split())
    return docs


def add_dataclass_options(parser: argparse.ArgumentParser, cls: type, **overrides: dict[str, Any]) -> None:
    """One ``--option`` per field of the dataclass ``cls``: type, default and help from the field itself.

    Fields without a default are required; ``bool`` fields are flags; ``X | None`` takes an X.
    ``overrides[field]`` adds or replaces ``add_argument`` keywords (e.g. ``choices``).
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        options: dict[str, Any] = {"dest": f.name, "help": docs.get(f.name, "")}
        if f.default is dataclasses.MISSING:
            options["required"] = True
        else:
            options["default"] = f.default
            if f.default is not None and kind is not bool:
                options["help"] += f" (default: {f.default})"
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if kind is bool:
            options["action"] = "store_true"
        elif args == [bool]:  # a tri-state (unset means "as the agent says"): a word, never bool("false") == True
            options["type"], options["metavar"] = parse_bool, "{true,false}"
        else:
            options["type"] = OPTION_TYPES.get(args[0] if args else kind, args[0] if args else kind)
        options.update(overrides.get(f.name, {}))
        parser.add_argument("--" + f.name.replace("_", "-"), **options)
