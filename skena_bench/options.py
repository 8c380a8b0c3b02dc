"""Command-line options from typed things: one ``--option`` per dataclass field, booleans and numbers parsed as
what they mean. Used by the ``skena-bench`` command line and by the trainers' scripts."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import enum
import inspect
import math
import textwrap
import typing
from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")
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
    """The docstring under each field of a dataclass (the string literal right after it), by field name; a field
    a subclass redeclares without one keeps its base class's."""
    docs: dict[str, str] = {}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, after in zip(body, body[1:]):
            documented = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
            if documented and isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                docs[node.target.id] = " ".join(str(after.value.value).replace("``", "").split())
    return docs


def add_dataclass_options(
    parser: argparse.ArgumentParser, cls: type, skip: Iterable[str] = (), **overrides: dict[str, Any]
) -> None:
    """One ``--option`` per field of the dataclass ``cls``: type, default and help from the field itself.

    Fields without a default are required; ``bool`` fields are flags; ``X | None`` takes an X; a ``Literal`` takes
    one of its values; an ``Enum`` takes its value's text (the dataclass checks it, with its own message). Fields
    in ``skip`` and those whose metadata says ``option: False`` (a type no option spells) are left out.
    ``overrides[field]`` adds or replaces ``add_argument`` keywords (e.g. ``choices``). ``from_options`` makes the
    dataclass from the parsed arguments.
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.metadata.get("option", True):
            continue
        kind = hints[f.name]
        options: dict[str, Any] = {"dest": f.name, "help": docs.get(f.name, "")}
        if f.default is dataclasses.MISSING:
            options["required"] = True
        else:
            options["default"] = f.default
            if f.default is not None and kind is not bool:
                shown = f.default.value if isinstance(f.default, enum.Enum) else f.default
                options["help"] += f" (default: {shown})"
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if kind is bool:
            options["action"] = "store_true"
        elif args == [bool]:  # a tri-state (unset means "as the agent says"): a word, never bool("false") == True
            options["type"], options["metavar"] = parse_bool, "{true,false}"
        elif typing.get_origin(kind) is typing.Literal:
            options["type"], options["choices"] = str, args
        elif len(args) == 1 and typing.get_origin(args[0]) is typing.Literal:  # Literal[...] | None: one of them
            options["type"], options["choices"] = str, typing.get_args(args[0])
        else:
            first = args[0] if args else kind
            is_enum = isinstance(first, type) and issubclass(first, enum.Enum)
            options["type"] = str if is_enum else OPTION_TYPES.get(first, first)
        options.update(overrides.get(f.name, {}))
        parser.add_argument("--" + f.name.replace("_", "-"), **options)


def from_options(cls: type[T], args: argparse.Namespace) -> T:
    """The dataclass ``cls`` made from arguments parsed by ``add_dataclass_options`` (skipped fields: defaults)."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)})
