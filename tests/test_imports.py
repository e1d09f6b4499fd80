"""Imports run one way: every import in sjrl and sjrl.physics, those inside functions too,
goes to the importing module's own layer or below, and no modules import each other in a
cycle (docs/architecture.md section 1)."""

from __future__ import annotations

import ast
from fnmatch import fnmatch
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Bottom to top; a pattern names modules (fnmatch).
LAYERS: list[tuple[str, ...]] = [
    ("sjrl", "sjrl.errors", "sjrl.maps", "sjrl.models", "sjrl.physics"),
    ("sjrl.grid", "sjrl.kinematics", "sjrl.trace", "sjrl.physics.params"),
    ("sjrl.registry",),
    ("sjrl.tasks", "sjrl.validate"),
    ("sjrl.world",),
    ("sjrl.guidance", "sjrl.metrics", "sjrl.timecourse"),
    ("sjrl.planners", "sjrl.planners.*"),
    ("sjrl.episode", "sjrl.pool", "sjrl.results", "sjrl.scenario", "sjrl.lorr"),
    ("sjrl.learn", "sjrl.learn.*", "sjrl.headroom", "sjrl.physics.*", "sjrl.env"),
    ("sjrl.runner", "sjrl.gate", "sjrl.execute"),
    ("sjrl.bench", "sjrl.compare", "sjrl.evaluate"),
    ("sjrl.cli", "sjrl.__main__"),
]


def module_files() -> dict[str, Path]:
    """Module name -> file, for sjrl/ and physics/ (installed as sjrl.physics)."""
    files = {}
    for folder, package in ((ROOT / "sjrl", "sjrl"), (ROOT / "physics", "sjrl.physics")):
        for path in folder.rglob("*.py"):
            parts = [package, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


MODULES = module_files()


def layer(module: str) -> int:
    # The most specific pattern wins: "sjrl.physics.params" before "sjrl.physics.*".
    matches = [
        (len(pattern), i)
        for i, patterns in enumerate(LAYERS)
        for pattern in patterns
        if fnmatch(module, pattern)
    ]
    assert matches, f"{module} is in no layer of tests/test_imports.py"
    return max(matches)[1]


def imports(module: str) -> set[str]:
    """The sjrl modules ``module`` imports anywhere in its file."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            # `from sjrl import grid` imports the module sjrl.grid.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                     for a in node.names]  # fmt: skip
        else:
            continue
        found.update(name for name in names if name in MODULES)
    found.discard(module)
    return found


GRAPH = {module: imports(module) for module in MODULES}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_upward_import(module: str) -> None:
    upward = sorted(m for m in GRAPH[module] if layer(m) > layer(module))
    assert not upward, f"{module} (layer {layer(module)}) imports upward: {upward}"


def test_no_import_cycle() -> None:
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError(f"import cycle: {' -> '.join(path[path.index(module) :])}")
        if module in done:
            return
        for other in sorted(GRAPH[module]):
            visit(other, [*path, module])
        done.add(module)

    for module in sorted(GRAPH):
        visit(module, [])


def test_the_walk_sees_imports_inside_functions() -> None:
    # The runner reaches physics and learning only lazily, inside functions.
    assert {"sjrl.physics.executor", "sjrl.learn.policy"} <= GRAPH["sjrl.runner"]


def test_a_cycle_is_caught() -> None:
    GRAPH["sjrl.grid"].add("sjrl.world")
    try:
        with pytest.raises(AssertionError, match="import cycle"):
            test_no_import_cycle()
    finally:
        GRAPH["sjrl.grid"].discard("sjrl.world")
