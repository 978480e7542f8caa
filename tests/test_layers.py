"""The package's layering as a contract: cli -> pipeline -> components -> data -> (classes, config) -> geometry ->
(errors, files).

A module may import its own package, and packages of its own layer or lower ones, never a higher layer; no two
modules import each other in a circle, directly or through others (type-only imports and imports inside functions
count: a circle is a circle whenever it is taken).
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "hqov3d"
LAYERS = {
    "cli": 0,
    "pipeline": 1,
    **{c: 2 for c in ("seeker", "localizer", "selector", "baseline", "denoiser", "evaluation", "viz", "synth",
                      "tracker", "review")},
    "data": 3,
    "classes": 4, "config": 4,
    "geometry": 5,
    "errors": 6, "files": 6,
}


def _module_name(path: Path) -> str:
    parts = ("hqov3d",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path) -> list[str]:
    """The hqov3d modules a file imports (``from hqov3d.x import y`` is module ``hqov3d.x.y`` where that is a
    module, else ``hqov3d.x``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.append(sub if sub in MODULES else node.module)
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names]
    return [m for m in out if m.split(".")[0] == "hqov3d" and m in MODULES]


GRAPH = {name: set(_imports(path)) - {name} for name, path in MODULES.items()}


def _top(module: str) -> str:
    return module.split(".")[1] if module.count(".") else ""


def test_every_package_has_a_layer():
    tops = {_top(m) for m in MODULES} - {""}
    assert tops <= set(LAYERS), f"give these a layer: {sorted(tops - set(LAYERS))}"


def test_no_import_reaches_up_a_layer():
    assert any(_top(b) == "pipeline" for b in GRAPH["hqov3d.cli.run_commands"])  # imports in functions count
    upward = [f"{a} imports {b}" for a, deps in GRAPH.items() for b in deps
              if _top(a) and _top(b) and LAYERS[_top(b)] < LAYERS[_top(a)]]
    assert not upward, "imports from a higher layer:\n" + "\n".join(sorted(upward))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_two_modules_import_each_other_in_a_circle():
    # a package's __init__ re-exports its modules; its modules must import each other, not the package
    assert len(GRAPH) > 100 and sum(len(d) for d in GRAPH.values()) > 300  # the graph is read at all
    cycles = _cycles(GRAPH)
    assert not cycles, "modules in an import circle:\n" + "\n".join(" <-> ".join(c) for c in cycles)
