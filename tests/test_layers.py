"""The import graph of skena_bench: one layer order, no circles, no reaching into another module's privates.

Every ``import`` counts, also one inside a function (it is still a dependency), except those
under ``if TYPE_CHECKING:``, which exist for annotations only. ``from skena_bench.web import play`` is an import of
the module ``web.play``; ``from skena_bench.scenes import Scene`` one of the package ``scenes`` (its ``__init__``).
The import of a module's parent packages, which Python makes first, is not counted: it is the same for every module.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "skena_bench"

LAYERS = [
    {"__init__", "errors", "config", "core", "metrics", "plotting", "cluster", "options", "torch_layers"},
    {"scenes"},
    {"nav", "sim"},
    {"sketch"},
    {"dataset"},
    {"dataset.build", "env", "env_spec", "sources", "worlds", "agents", "vector", "sb3"},
    {"eval", "demos"},
    {"bench", "cli", "web"},
]
"""Bottom to top. A module may import its own layer and the ones below; the most specific name wins.
The package's ``__init__`` (the version, the gymnasium registration) is imported first by every module anyway."""


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" and len(parts) > 1 else parts)


def layer_of(module: str) -> int:
    best, best_len = None, -1
    for i, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best_len:
                best, best_len = i, len(name)
    assert best is not None, f"skena_bench.{module} is in no layer; add it to LAYERS"
    return best


def _type_checking_only(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _is_module(module: str) -> bool:
    """Whether ``skena_bench.<module>`` is a file or a package of the source tree."""
    path = PACKAGE.joinpath(*module.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imports_of(path: Path, source: str | None = None) -> set[tuple[str, str]]:
    """(skena_bench module imported, name imported from it or '') for every import in the file (or in ``source``,
    read as if it were that file)."""
    tree = ast.parse(path.read_text() if source is None else source)
    skipped = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and _type_checking_only(node)
               for child in node.body for n in ast.walk(child)}  # fmt: skip
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name == "skena_bench" or a.name.startswith("skena_bench.")]
            found |= {("__init__" if n == "skena_bench" else n.removeprefix("skena_bench."), "") for n in names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                target = ".".join([*base, *([node.module] if node.module else [])])
            elif node.module and node.module.startswith("skena_bench"):
                target = node.module.removeprefix("skena_bench").lstrip(".")
            else:
                continue
            for alias in node.names:  # "from skena_bench.web import play" names a module; "from .x import Y" a thing
                submodule = f"{target}.{alias.name}" if target else alias.name
                found.add((submodule, "") if _is_module(submodule) else (target, alias.name))
    return found


def graph() -> dict[str, set[tuple[str, str]]]:
    return {module_name(p): imports_of(p) for p in sorted(PACKAGE.rglob("*.py"))}


def test_no_module_imports_a_layer_above_it():
    upward = [
        f"skena_bench.{src} (layer {layer_of(src)}) imports skena_bench.{dst} (layer {layer_of(dst)})"
        for src, targets in graph().items()
        for dst, _ in targets
        if dst and layer_of(dst) > layer_of(src)
    ]
    assert not upward, "\n".join(upward)


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One circle through each group of nodes that reach each other (a strongly connected component of two or
    more), as a path that starts and ends at its smallest node: ``["a", "b", "a"]``; sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[set[str]] = []

    def visit(node: str) -> None:  # Tarjan's algorithm; the graph is a few dozen files, recursion is fine
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = set()
            while True:
                member = stack.pop()
                group.add(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(group)

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return sorted(_path_around(edges, group) for group in groups)


def _path_around(edges: dict[str, set[str]], group: set[str]) -> list[str]:
    """A shortest path from the smallest node of ``group`` back to it, inside the group."""
    start = min(group)
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for nxt in sorted(edges.get(node, set()) & group):
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [*reversed(path), start]
                if nxt not in came_from:
                    came_from[nxt] = node
                    following.append(nxt)
        frontier = following
    raise AssertionError(f"{sorted(group)} is no circle")


def file_edges() -> dict[str, set[str]]:
    """skena_bench module -> the skena_bench modules it imports (itself left out)."""
    g = graph()
    return {src: {dst for dst, _ in targets if dst in g and dst != src} for src, targets in g.items()}


def test_no_module_imports_one_that_imports_it_back():
    """Between any two files, in one package or across packages, directly or through others."""
    found = [" -> ".join(f"skena_bench.{m}" for m in circle) for circle in circles(file_edges())]
    assert not found, "import circles:\n" + "\n".join(found)


def test_no_package_imports_one_that_imports_it_back():
    files = file_edges()
    top = {name.partition(".")[0] for name in files}
    packages = {
        p: {dst.partition(".")[0] for src in files if src.partition(".")[0] == p for dst in files[src]} - {p}
        for p in top
    }
    found = [" -> ".join(circle) for circle in circles(packages)]
    assert not found, "import circles between packages:\n" + "\n".join(found)


def test_no_module_imports_another_modules_private_names():
    def private_module_outside(src: str, dst: str) -> bool:  # e.g. sim._bullet, imported from outside sim
        parts = dst.split(".")
        hidden = any(p.startswith("_") and not p.startswith("__") for p in parts)
        return hidden and not src.startswith(".".join(parts[:-1]) + ".")

    private = [
        f"skena_bench.{src} imports {name or dst} from skena_bench.{dst}"
        for src, targets in graph().items()
        for dst, name in targets
        if (name.startswith("_") and dst != src) or private_module_outside(src, dst)
    ]
    assert not private, "\n".join(private)


def test_the_checks_see_a_circle_and_an_upward_import():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert circles({"a": {"b", "c"}, "b": {"a"}, "c": {"d"}, "d": {"c", "e"}}) == [["a", "b", "a"], ["c", "d", "c"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert layer_of("scenes.types") < layer_of("env") < layer_of("eval.runner")
    assert ("dataset.store", "Dataset") in imports_of(PACKAGE / "eval" / "runner.py")
    source = """
from typing import TYPE_CHECKING
from skena_bench.web import play
from . import draw
from skena_bench.scenes import Scene
if TYPE_CHECKING:
    from skena_bench.env import SkeNaEnv
def later():
    from skena_bench.eval.runner import run_eval
"""
    assert imports_of(PACKAGE / "web" / "server.py", source) == {
        ("web.play", ""), ("web.draw", ""), ("scenes", "Scene"), ("eval.runner", "run_eval")}  # fmt: skip


OPTIONAL = {"ray": {"cluster"}}
"""Third-party packages of an optional extra -> the only skena_bench modules that may import them."""


def third_party_imports(path: Path) -> set[str]:
    """Top-level names of the modules the file imports, anywhere in it (also inside functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name.partition(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.add(node.module.partition(".")[0])
    return found


def test_an_optional_extra_is_imported_by_its_one_module_only():
    stray = [
        f"skena_bench.{module_name(p)} imports {name}, which only skena_bench.{'/'.join(sorted(allowed))} may import"
        for p in sorted(PACKAGE.rglob("*.py"))
        for name, allowed in OPTIONAL.items()
        if name in third_party_imports(p) and module_name(p) not in allowed
    ]
    assert not stray, "\n".join(stray)
    assert "ray" in third_party_imports(PACKAGE / "cluster.py")
