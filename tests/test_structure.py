"""The code's size limits, checked on its syntax tree: in the controller's and the loop's
wings (hvfc_viewer/control, hvfc_viewer/sim) no function longer than MAX_FUNCTION_LINES
lines or with more than MAX_PARAMETERS parameters (`self` counted; the compiled kernels
included: numba's dispatch and a reader's memory both pay for each one), and in the
whole package no module longer than MAX_MODULE_LINES lines.

The functions and modules that still exceed a limit are listed in KNOWN, each with why it
is not fixed here; a new one fails the test."""

from __future__ import annotations

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "hvfc_viewer"
LIMITED_WINGS = ("control", "sim")
MAX_FUNCTION_LINES = 60
MAX_PARAMETERS = 12
MAX_MODULE_LINES = 400

# path relative to the package (":function" for a function) -> why it is over its limit
KNOWN: dict[str, str] = {}


def parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = node.args
    return (len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None)
            + (a.kwarg is not None))


def violations() -> dict[str, str]:
    """Each function or module over a limit -> what it measures."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        source = path.read_text()
        lines = len(source.splitlines())
        if lines > MAX_MODULE_LINES:
            found[rel] = f"{lines} lines"
        if rel.split("/")[0] not in LIMITED_WINGS:
            continue
        for node in ast.walk(ast.parse(source, filename=rel)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                n = parameters(node)
                if length > MAX_FUNCTION_LINES or n > MAX_PARAMETERS:
                    found[f"{rel}:{node.name}"] = f"{length} lines, {n} parameters"
    return found


def test_functions_and_modules_keep_to_their_limits():
    new = {k: v for k, v in violations().items() if k not in KNOWN}
    assert not new, f"over the limits ({MAX_FUNCTION_LINES} lines, {MAX_PARAMETERS} " \
                    f"parameters a function, {MAX_MODULE_LINES} lines a module): {new}"


def test_the_checker_counts_lines_and_parameters():
    tree = ast.parse("def f(self, a, b=1, *c, d, **e):\n    x = 1\n    return x\n")
    node = tree.body[0]
    assert parameters(node) == 6 and node.end_lineno - node.lineno + 1 == 3
