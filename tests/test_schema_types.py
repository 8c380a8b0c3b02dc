"""The typed schema (TypedDicts in eval/schema.py) and the JSON Schema (results.schema.json) say the same thing."""

import types
import typing

import pytest

from skena_bench.eval import schema

JSON_TYPES = {str: "string", int: "integer", float: "number", bool: "boolean", type(None): "null"}


def is_typeddict(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, dict) and hasattr(tp, "__required_keys__")


def resolve(node: dict) -> dict:
    """``node`` with its ``$ref`` followed and its ``allOf`` parts merged in (properties merged key by key)."""
    while "$ref" in node:
        node = schema.json_schema()["$defs"][node["$ref"].rsplit("/", 1)[1]]
    merged = {k: v for k, v in node.items() if k != "allOf"}
    for part in map(resolve, node.get("allOf", ())):
        properties = {**part.get("properties", {})}
        for key, extra in merged.get("properties", {}).items():
            properties[key] = {**properties.get(key, {}), **extra}
        merged = {**part, **merged, "properties": properties}
    return merged


def json_types(tp) -> set[str]:
    """The JSON types a Python annotation allows."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return set().union(*(json_types(a) for a in typing.get_args(tp)))
    origin = typing.get_origin(tp) or tp
    if is_typeddict(origin) or origin is dict:
        return {"object"}
    if origin is list:
        return {"array"}
    return {JSON_TYPES[origin]}


def declared_types(node: dict) -> set[str]:
    if "const" in node:
        return {JSON_TYPES[type(node["const"])]}
    if "enum" in node and "type" not in node:  # e.g. success in {0, 1}: JSON numbers, as a float field holds
        return {"number"}
    declared = node["type"]
    return {declared} if isinstance(declared, str) else set(declared)


def agree(td, node: dict, where: str) -> None:
    node = resolve(node)
    hints = typing.get_type_hints(td)
    assert set(node["properties"]) == set(hints), f"{where}: keys differ"
    assert set(node.get("required", ())) == set(td.__required_keys__), f"{where}: required keys differ"
    for key, tp in hints.items():
        sub = resolve(node["properties"][key])
        if tp is typing.Any:  # free-form content (the task config, the environment)
            continue
        expected = json_types(tp)
        assert declared_types(sub) == expected, f"{where}.{key}: {declared_types(sub)} vs {expected}"
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if is_typeddict(tp):
            agree(tp, sub, f"{where}.{key}")
        elif origin is dict and is_typeddict(args[1]):
            agree(args[1], sub["additionalProperties"], f"{where}.{key}[*]")
        elif origin is dict and args[1] is not typing.Any:
            assert declared_types(resolve(sub["additionalProperties"])) == json_types(args[1]), f"{where}.{key}[*]"
        elif origin is list and is_typeddict(args[0]):
            agree(args[0], sub["items"], f"{where}.{key}[*]")
        elif origin is list:
            assert declared_types(resolve(sub["items"])) == json_types(args[0]), f"{where}.{key}[*]"


def test_the_typeddicts_and_the_json_schema_agree():
    agree(schema.ResultsFile, schema.json_schema(), "results")


def test_the_check_catches_a_disagreement(monkeypatch):
    class Broken(typing.TypedDict):
        mean: float
        ci95: str  # the JSON Schema says number or null

    with pytest.raises(AssertionError, match="ci95"):
        agree(Broken, schema.json_schema()["$defs"]["stat"], "stat")
