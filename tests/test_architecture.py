"""The layout's rules, read from the source with `ast` (every import, at module level or inside a function):
no import circle between the toolkit's modules, and the dependency direction of DESIGN.md Sec. 2."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safefilters", "slide", "comparisons")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every module `path` imports, absolute, resolving relative imports against its package."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            found.add(stem)
            found.update(f"{stem}.{a.name}" for a in node.names)  # `from pkg import module`
    return found


def toolkit_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def graph() -> dict[str, set[str]]:
    """Module -> the toolkit modules it imports (a package's __init__ is its own node)."""
    mods = toolkit_modules()
    # a module's own parent packages are imported before it whatever it says: not an edge
    return {
        m: {i for i in imports_of(p) if i in mods and i != m and not m.startswith(i + ".")} for m, p in mods.items()
    }


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import circle (as a path that returns to its start), or None; depth-first search."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        colour[m] = 1
        stack.append(m)
        for n in sorted(edges.get(m, ())):
            if colour.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in colour and (c := visit(n)):
                return c
        stack.pop()
        colour[m] = 2
        return None

    for m in sorted(edges):
        if m not in colour and (c := visit(m)):
            return c
    return None


def test_the_cycle_finder_finds_a_planted_circle_and_accepts_a_chain():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_relative_imports_resolve_to_absolute_names():
    found = imports_of(
        ROOT / "slide" / "deploy.py"
    )  # `from .scene import ...`, `from safefilters.interface import ...`
    assert {"slide.scene", "safefilters.interface"} <= found


def test_no_import_circle_in_the_toolkit():
    cycle = find_cycle(graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)


@pytest.mark.parametrize(
    "package, forbidden",
    [
        ("safefilters", ("slide", "comparisons", "experiments")),
        ("slide", ("comparisons", "experiments")),
        ("comparisons", ("experiments",)),
    ],
)
def test_dependency_direction(package, forbidden):
    wrong = sorted(
        f"{module_name(p)} imports {i}"
        for p in (ROOT / package).rglob("*.py")
        for i in imports_of(p)
        if i.split(".")[0] in forbidden
    )
    assert not wrong, "; ".join(wrong)


def test_experiments_import_the_package_and_nothing_imports_them():
    uses = {i.split(".")[0] for p in (ROOT / "experiments").rglob("*.py") for i in imports_of(p)}
    assert uses & set(PACKAGES), "experiments/ should exercise the toolkit"


def test_loading_a_policy_or_a_predictor_does_not_import_a_trainer():
    edges = graph()

    def reach(m: str) -> set[str]:
        seen, todo = set(), [m]
        while todo:
            for n in edges.get(todo.pop(), ()):
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        return seen

    for loader in ("slide.policy_io", "slide.predictor_io", "slide.deploy", "slide.belief_games"):
        if loader in edges:
            trainers = sorted(t for t in reach(loader) if t in ("slide.train_policy", "slide.train_predictor"))
            assert not trainers, f"{loader} imports {trainers}"


# comparisons/ in layers, each importing only those below it: the engine (top-level modules: methods,
# evaluation, verification, the sweep folder's files), then the reports and the benchmarks, then the
# orchestration (reproduce, retrain, sweep), then the command line, which nothing imports
COMPARISONS_LAYERS = {
    "engine": ("comparisons.reports", "comparisons.bench", "comparisons.orchestration", "comparisons.cli"),
    "comparisons.reports": ("comparisons.bench", "comparisons.orchestration", "comparisons.cli"),
    "comparisons.bench": ("comparisons.orchestration", "comparisons.cli"),
    "comparisons.orchestration": ("comparisons.cli",),
}


def _layer(module: str) -> str:
    for layer in COMPARISONS_LAYERS:
        if module == layer or module.startswith(layer + "."):
            return layer
    return "comparisons.cli" if module.startswith("comparisons.cli") else "engine"


def test_comparisons_layers_import_only_downwards():
    wrong = sorted(
        f"{m} imports {i}"
        for m, p in toolkit_modules().items()
        if m.startswith("comparisons.") and _layer(m) != "comparisons.cli"
        for i in imports_of(p)
        if any(i == f or i.startswith(f + ".") for f in COMPARISONS_LAYERS[_layer(m)])
    )
    assert not wrong, "; ".join(wrong)


def test_every_package_declares_its_exports_and_each_resolves():
    """Each product package's __init__ has an `__all__`, and every name in it loads (the lazy ones too)."""
    import importlib

    packages = sorted(module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py"))
    missing = []
    for name in packages:
        module = importlib.import_module(name)
        exports = getattr(module, "__all__", None)
        if not exports:
            missing.append(name)
            continue
        for export in exports:
            assert getattr(module, export) is not None, f"{name}.{export}"
            # a name loaded on first use that is also a submodule's would be the module or the object by
            # import order (`from pkg import name`)
            lazy = export in getattr(module, "_LAZY", {})
            assert not (lazy and (ROOT / name.replace(".", "/") / f"{export}.py").is_file()), f"{name}.{export}"
    assert not missing, f"packages without __all__: {missing}"
    assert all(isinstance(importlib.import_module(p).__version__, str) for p in PACKAGES)
