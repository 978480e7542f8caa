"""The package's layering as a contract: cli -> pipeline -> components -> data -> (classes, config) -> geometry ->
(errors, files).

A module may import its own package, and packages of its own layer or lower ones, never a higher layer; packages of
one layer never import each other in a circle. Imports inside functions count.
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


def _edges() -> list[tuple[str, str, str]]:
    """(file, importing package, imported package) for every import of another hqov3d package."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).parts
        top = parts[0].removesuffix(".py")
        if top == "__init__":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                bits = name.split(".")
                if bits[0] == "hqov3d" and len(bits) > 1 and bits[1] != top:
                    out.append((str(path.relative_to(PACKAGE.parent)), top, bits[1]))
    return out


def test_every_package_has_a_layer():
    tops = {p.name.removesuffix(".py") for p in PACKAGE.iterdir() if p.suffix == ".py" or (p / "__init__.py").is_file()}
    assert tops - {"__init__"} <= set(LAYERS), f"give these a layer: {sorted(tops - {'__init__'} - set(LAYERS))}"


def test_no_import_reaches_up_a_layer():
    assert any(a == "cli" and b == "pipeline" for _, a, b in _edges())  # the graph is read at all
    upward = [f"{f}: {a} imports {b}" for f, a, b in _edges() if LAYERS[b] < LAYERS[a]]
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)


def test_packages_of_one_layer_import_no_circle():
    graph: dict[str, set[str]] = {}
    for _, a, b in _edges():
        graph.setdefault(a, set()).add(b)

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        for nxt in graph.get(start, ()):
            if nxt == goal or (nxt not in seen and reaches(nxt, goal, seen | {nxt})):
                return True
        return False

    circles = sorted(a for a in graph if reaches(a, a, {a}))
    assert not circles, f"packages in an import circle: {circles}"
