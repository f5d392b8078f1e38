"""The codebase's shape, for the next maintainer: short functions, no private names across modules.

A function's length is its signature and code, without its docstring (a long docstring with units
and references is wanted; a long body is several functions in one). Both rules are checked on the
package's source with the standard library's parser.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "evopt"
MAX_LINES = 80


def _functions():
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield path, node


def _code_lines(node) -> int:
    body = node.body
    doc = body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
        and isinstance(body[0].value.value, str)
    if doc:
        return (body[0].lineno - node.lineno) + (node.end_lineno - body[0].end_lineno)
    return node.end_lineno - node.lineno + 1


def test_no_function_is_longer_than_80_lines():
    long = [f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({_code_lines(node)} lines)"
            for path, node in _functions() if _code_lines(node) > MAX_LINES]
    assert not long, f"functions over {MAX_LINES} lines (without their docstrings): {long}"


def test_the_length_rule_counts_code_not_docstrings():
    # a 3-line body under a 100-line docstring is short; 90 lines of code are not
    doc = '"""' + "\n".join(["x"] * 100) + '"""'
    short = ast.parse(f"def f():\n    {doc}\n    a = 1\n    return a\n").body[0]
    body = "\n".join(f"    a{i} = {i}" for i in range(90))
    long = ast.parse(f"def g():\n{body}\n").body[0]
    assert _code_lines(short) == 3 and _code_lines(long) == 91


def test_no_private_name_is_imported_across_modules():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level > 0:
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private:
                    found.append(f"{path.relative_to(SRC)}:{node.lineno} {private} from {'.' * node.level}"
                                 f"{node.module or ''}")
    assert not found, f"private names imported from another module: {found}"
