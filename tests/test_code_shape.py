"""Functions in the product packages stay small: at most 60 lines and 8 parameters (self and cls not
counted), read from the source with `ast`. `KNOWN` lists the functions that were over a limit when the
rule was set, at their size then: each may only shrink, and a new function over a limit fails."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safefilters", "slide", "comparisons")
MAX_LINES, MAX_PARAMS = 60, 8

# "path::name": (lines, parameters) at most; to be split up, never to grow
KNOWN = {}


def function_sizes() -> dict[str, tuple[int, int]]:
    """'path::name' -> (lines, parameters) of every function over a limit (the largest of a name's definitions)."""
    found: dict[str, tuple[int, int]] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                a = node.args
                params = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None)
                params += (a.kwarg is not None) - bool(a.args and a.args[0].arg in ("self", "cls"))
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES or params > MAX_PARAMS:
                    key = f"{path.relative_to(ROOT).as_posix()}::{node.name}"
                    old = found.get(key, (0, 0))
                    found[key] = (max(old[0], lines), max(old[1], params))
    return found


def test_no_function_is_over_the_limits_or_grows_past_its_known_size():
    over = []
    for key, (lines, params) in function_sizes().items():
        max_lines, max_params = KNOWN.get(key, (MAX_LINES, MAX_PARAMS))
        if lines > max_lines or params > max_params:
            over.append(f"{key}: {lines} lines, {params} parameters (at most {max_lines}, {max_params})")
    assert not over, "split these functions up:\n" + "\n".join(over)


def test_the_known_list_names_only_functions_still_over_a_limit():
    stale = sorted(set(KNOWN) - set(function_sizes()))
    assert not stale, f"these are within the limits now; drop them from KNOWN: {stale}"
