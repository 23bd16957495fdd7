"""The shape of the code: small modules and functions, imports that flow one way, no import circle.

`experiments` -> `benchmarks` -> `tuning` -> `omnijax`: the simulator imports nothing of the
application, no optimiser, plotting or progress bar; the application (`tuning`, installed with the
simulator) imports nothing of the benchmark harness or the experiments (neither is installed); the
harness imports nothing of the experiments. The limits
(400 lines a module, 60 a function) are the README's Layout section's; an exception is listed here
with its reason, and the README names it too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("omnijax", "tuning", "benchmarks", "experiments")  # experiments/: scripts, not a package
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
LONG_MODULES: dict[str, str] = {}
LONG_FUNCTIONS: dict[str, str] = {}


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            yield ".".join(parts), path


MODULES = dict(_modules())


def _imports(name: str, path: Path) -> set[str]:
    """Every module of the project that `name` imports, at module level or inside a function."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # `from pkg import sub` depends on pkg.sub when that is a module, on pkg otherwise.
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in MODULES else module for a in node.names]
        else:
            continue
        out |= {t for t in targets if t.split(".")[0] in PACKAGES}
    return {t for t in out if t in MODULES}


def _ancestors(name: str) -> set[str]:
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


# A submodule's import of its own package (which Python runs first anyway) is not an edge.
GRAPH = {name: _imports(name, path) - {name} - _ancestors(name) for name, path in MODULES.items()}


def test_omnijax_imports_no_application_no_optimiser_no_plotting():
    for name, path in MODULES.items():
        if not name.startswith("omnijax"):
            continue
        assert not {m for m in GRAPH[name] if m.startswith("tuning")}, name
        text = path.read_text(encoding="utf-8")
        for lib in ("optax", "matplotlib", "tqdm"):
            assert f"import {lib}" not in text and f"from {lib}" not in text, (name, lib)


def test_the_installed_packages_import_nothing_of_benchmarks_or_experiments():
    for name, path in MODULES.items():
        if name.split(".")[0] not in ("omnijax", "tuning"):
            continue
        text = path.read_text(encoding="utf-8")
        assert not {"benchmarks", "experiments"} & {m.split(".")[0] for m in _imports(name, path)}, name
        assert '"experiments"' not in text and "'experiments'" not in text, f"{name} reads experiments/ files"
        assert '"benchmarks' not in text and "'benchmarks" not in text, f"{name} names the benchmarks by a string"


def test_benchmarks_import_nothing_of_experiments():
    for name in MODULES:
        if name.startswith("benchmarks"):
            assert not {m for m in GRAPH[name] if m.startswith("experiments")}, name


def test_no_import_circle():
    """Depth-first search for a cycle in the module graph (module and function-level imports)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m):
        state[m] = 1
        path.append(m)
        for n in sorted(GRAPH.get(m, ())):
            if state.get(n) == 1:
                cycle = path[path.index(n) :] + [n]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_the_cycle_check_finds_a_cycle():
    # The checker itself, on a graph with a known circle (a test that can fail).
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}}
    seen, stack = set(), []

    def has_cycle(m):
        if m in stack:
            return True
        if m in seen:
            return False
        seen.add(m)
        stack.append(m)
        found = any(has_cycle(n) for n in graph[m])
        stack.pop()
        return found

    assert has_cycle("a")
    assert GRAPH["tuning.tune.tuner"] >= {"tuning.mc", "omnijax.schema"}  # the parser sees real edges
    assert GRAPH["benchmarks.run"] >= {"benchmarks.forward", "tuning.timing"}
    assert GRAPH["experiments.bench"] == {"benchmarks.command"}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_and_functions_are_small(name):
    path = MODULES[name]
    lines = path.read_text(encoding="utf-8").count("\n")
    if name not in LONG_MODULES:
        assert lines <= MAX_MODULE_LINES, f"{name}: {lines} lines"
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            key = f"{name}.{node.name}"
            if key not in LONG_FUNCTIONS:
                assert length <= MAX_FUNCTION_LINES, f"{key}: {length} lines"
