"""The test suite's own layout as a contract: shared helpers live in tests/support, no test module imports another
test module or a conftest.py, and a conftest.py holds fixtures only."""
from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            out.append((node.lineno, "." * node.level + (node.module or "")))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def test_tests_import_helpers_from_tests_support_only():
    bad = []
    for path in sorted(TESTS.rglob("*.py")):
        for line, name in _imports(ast.parse(path.read_text())):
            in_tests = name == "tests" or name.startswith("tests.")
            if name.startswith(".") or (in_tests and name != "tests.support" and not name.startswith("tests.support.")):
                bad.append(f"{path.relative_to(TESTS.parent)}:{line}: {name}")
    assert not bad, "import shared helpers from tests.support:\n" + "\n".join(bad)


def test_conftest_files_hold_fixtures_only():
    bad = []
    for path in sorted(TESTS.rglob("conftest.py")):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not any(
                    "fixture" in ast.unparse(d) for d in getattr(node, "decorator_list", [])):
                bad.append(f"{path.relative_to(TESTS.parent)}:{node.lineno}: {node.name}")
            elif isinstance(node, (ast.Assign, ast.AnnAssign)):
                bad.append(f"{path.relative_to(TESTS.parent)}:{node.lineno}: {ast.unparse(node)[:60]}")
    assert not bad, "move these helpers to tests/support:\n" + "\n".join(bad)
