"""The shape of the code: small modules and functions, imports that flow one way, no import circle,
and lists of the code that are whole and true (package indexes, the README's Layout table, the
options the docs name).

`experiments` -> `benchmarks` -> `tuning` -> `omnijax`: the simulator imports nothing of the
application, no optimiser, plotting or progress bar; the application (`tuning`, installed with the
simulator) imports nothing of the benchmark harness or the experiments (neither is installed); the
harness imports nothing of the experiments. The limits
(400 lines a module, 60 a function) are the README's Layout section's; an exception is listed here
with its reason, and the README names it too.
"""

from __future__ import annotations

import ast
import re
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


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of `graph` (node -> the nodes it imports) as [a, b, ..., a], or None: depth-first search."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return path[path.index(n) :] + [n]
            if n not in state and (cycle := visit(n)):
                return cycle
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_no_import_circle():
    """No cycle in the module graph (module and function-level imports)."""
    cycle = find_cycle(GRAPH)
    assert cycle is None, "import circle: " + " -> ".join(cycle or [])


def test_the_cycle_check_finds_a_cycle():
    # The checker itself, on graphs with and without a known circle (a test that can fail).
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"x": {"y"}, "y": {"z", "z2"}, "z": set(), "z2": {"y"}}) == ["y", "z2", "y"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None  # a diamond is no circle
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


# ----------------------------------------------------------------------------------------------------
# Indexes: every module a package's docstring or the README's Layout table lists exists, and every
# module is listed. A package's docstring ends with its index: a line `Modules:`, then one entry per
# module (and subpackage) of the package, two spaces, its name, two spaces or more, what it is; a
# description runs on over lines indented deeper than the name:
#
#     Modules:
#
#       config      the built-in study, `[study]`, the configs of its parts
#       runner      the resumable run, the report's files,
#                   the README block
#
# The README's Layout table has a row per package, `| `pkg/sub/` | ... |`, naming its modules (not its
# subpackages, which have rows of their own) in backticks; what a parenthesis holds is description.

INDEX_ENTRY = re.compile(r"^  ([A-Za-z_]\w*)  +\S")
# A package not indexed yet, with its reason.
UNINDEXED: dict[str, str] = {}  # a package whose docstring has no index, with the reason


def packages(root: Path, tops) -> list[str]:
    """Every package under the top-level packages `tops` (folders with an __init__.py), dotted."""
    found = []
    for top in tops:
        for init in sorted((root / top).rglob("__init__.py")):
            found.append(".".join(init.parent.relative_to(root).parts))
    return found


def package_modules(root: Path, package: str, subpackages: bool = True) -> set[str]:
    """The names of a package's modules (its .py files but __init__), and of its subpackages."""
    folder = root.joinpath(*package.split("."))
    names = {p.stem for p in folder.glob("*.py") if p.name != "__init__.py"}
    if subpackages:
        names |= {p.parent.name for p in folder.glob("*/__init__.py")}
    return names


def docstring_index(source: str) -> set[str] | None:
    """The names a package's docstring indexes (after its `Modules:` line), None without an index."""
    doc = ast.get_docstring(ast.parse(source)) or ""
    lines = doc.splitlines()
    if "Modules:" not in lines:
        return None
    return {m.group(1) for line in lines[lines.index("Modules:") + 1 :] if (m := INDEX_ENTRY.match(line))}


def index_problems(root: Path, tops, unindexed=()) -> list[str]:
    """What the packages' docstring indexes get wrong: no index, a listed module that does not
    exist, a module that is not listed."""
    out = []
    for pkg in packages(root, tops):
        if pkg in unindexed:
            continue
        listed = docstring_index(root.joinpath(*pkg.split("."), "__init__.py").read_text(encoding="utf-8"))
        actual = package_modules(root, pkg)
        if listed is None:
            out.append(f"{pkg}: its docstring has no `Modules:` index")
            continue
        out += [f"{pkg}: the index lists {m}, which does not exist" for m in sorted(listed - actual)]
        out += [f"{pkg}: the index leaves out {m}" for m in sorted(actual - listed)]
    return out


def layout_rows(readme: str) -> dict[str, set[str]]:
    """Path -> the names a row of the README's Layout table lists (backticked identifiers outside
    parentheses)."""
    section = readme.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        if m := re.match(r"^\| `([^`]+)/` \| (.*) \|$", line):
            text = m.group(2)
            while (shorter := re.sub(r"\([^()]*\)", "", text)) != text:
                text = shorter
            rows[m.group(1)] = set(re.findall(r"`([A-Za-z_]\w*)`", text))
    return rows


def layout_problems(root: Path, readme: str, tops) -> list[str]:
    """What the README's Layout table gets wrong: a package without a row, a listed module that does
    not exist, a module that is not listed. Rows of other folders (docs/, tests/) are not checked."""
    rows = layout_rows(readme)
    out = [
        f"{pkg}: no row in the README's Layout table"
        for pkg in packages(root, tops)
        if pkg.replace(".", "/") not in rows
    ]
    for path, listed in rows.items():
        if path.split("/")[0] not in tops or not (root / path / "__init__.py").exists():
            continue
        actual = package_modules(root, path.replace("/", "."), subpackages=False)
        out += [f"{path}/: the Layout table lists {m}, which does not exist" for m in sorted(listed - actual)]
        out += [f"{path}/: the Layout table leaves out {m}" for m in sorted(actual - listed)]
    return out


def test_every_package_docstring_indexes_exactly_its_modules():
    assert index_problems(ROOT, PACKAGES, UNINDEXED) == []


def test_the_readme_layout_table_lists_exactly_the_modules():
    assert layout_problems(ROOT, (ROOT / "README.md").read_text(encoding="utf-8"), PACKAGES) == []


def _made_up_tree(root: Path) -> str:
    """A package `pkg` with modules a, b and a subpackage sub with module c, indexed; its README."""
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "__init__.py").write_text(
        '"""A package.\n\nModules:\n\n  a    the a\n  b    the b,\n       on two lines\n  sub  the sub\n"""\n'
    )
    (root / "pkg" / "sub" / "__init__.py").write_text('"""Sub.\n\nModules:\n\n  c  the c\n"""\n')
    for name in ("pkg/a.py", "pkg/b.py", "pkg/sub/c.py"):
        (root / name).write_text("")
    rows = [
        "| path | what |",
        "|---|---|",
        "| `pkg/` | `a` (the `A`, `x`), `b` |",
        "| `pkg/sub/` | `c` |",
        "| `docs/` | `notes` |",
    ]
    return "# x\n\n## Layout\n\n" + "\n".join(rows) + "\n\n## Next\n"


def test_the_index_checkers_find_a_module_left_out_or_gone(tmp_path):
    readme = _made_up_tree(tmp_path)
    assert index_problems(tmp_path, ("pkg",)) == [] and layout_problems(tmp_path, readme, ("pkg",)) == []
    (tmp_path / "pkg" / "d.py").write_text("")  # a module added without being listed
    assert index_problems(tmp_path, ("pkg",)) == ["pkg: the index leaves out d"]
    assert layout_problems(tmp_path, readme, ("pkg",)) == ["pkg/: the Layout table leaves out d"]
    assert index_problems(tmp_path, ("pkg",), {"pkg"}) == []  # an exception, with its reason
    (tmp_path / "pkg" / "d.py").unlink()
    (tmp_path / "pkg" / "sub" / "c.py").unlink()  # a listed module removed
    assert index_problems(tmp_path, ("pkg",)) == ["pkg.sub: the index lists c, which does not exist"]
    assert layout_problems(tmp_path, readme, ("pkg",)) == ["pkg/sub/: the Layout table lists c, which does not exist"]
    (tmp_path / "pkg" / "sub" / "__init__.py").write_text('"""Sub, without an index."""\n')
    assert index_problems(tmp_path, ("pkg",)) == ["pkg.sub: its docstring has no `Modules:` index"]
    assert layout_problems(tmp_path, readme.replace("| `pkg/sub/` | `c` |\n", ""), ("pkg",)) == [
        "pkg.sub: no row in the README's Layout table"
    ]


# ----------------------------------------------------------------------------------------------------
# Options: every `--option` the docs name exists in a parser: the `omnijax` command's (every
# subparser) or a script's (`add_argument("--x", ...)` in experiments/ and the top-level benchmarks/).
# An XLA flag (`--xla_...`, with underscores) is no option; a line naming another tool, whose
# options these are, is skipped.

DOCS = ("README.md", "experiments/README.md", "docs/*.md")
SCRIPTS = ("experiments/*.py", "benchmarks/**/*.py")
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:-[a-z0-9]+)*(?![\w])")
OTHER_TOOLS = ("srun", "mpirun", "ruff", "pip ", "pytest")


def documented_options(text: str) -> dict[str, int]:
    """Every `--option` a Markdown text names -> the first line naming it."""
    found: dict[str, int] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if any(tool in line for tool in OTHER_TOOLS):
            continue
        for m in OPTION.finditer(line):
            found.setdefault(m.group(0), number)
    return found


def script_options(source: str) -> set[str]:
    """The option strings a script's `add_argument` calls declare."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            out |= {a.value for a in node.args if isinstance(a, ast.Constant) and str(a.value).startswith("-")}
    return out


def option_problems(root: Path, parsers_options: set[str]) -> list[str]:
    """Each option the docs under `root` name that no parser declares, with where."""
    known = set(parsers_options)
    for pattern in SCRIPTS:
        for path in sorted(root.glob(pattern)):
            known |= script_options(path.read_text(encoding="utf-8"))
    out = []
    for pattern in DOCS:
        for path in sorted(root.glob(pattern)):
            for option, line in documented_options(path.read_text(encoding="utf-8")).items():
                if option not in known:
                    out.append(f"{path.relative_to(root)}:{line}: {option} is no option of any parser")
    return out


def test_every_documented_option_exists():
    from tuning import cli

    assert option_problems(ROOT, cli.option_strings(cli.parser())) == []


def test_the_option_checker_finds_a_removed_option(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "experiments").mkdir()
    (tmp_path / "README.md").write_text("Run `omnijax mc --n 10 --chunk-size 5`; XLA_FLAGS=--xla_cpu_x=1.\n")
    (tmp_path / "docs" / "a.md").write_text("`srun --nodes=4 omnijax mc`;\nthen `--render JSON`.\n")
    (tmp_path / "experiments" / "script.py").write_text('p.add_argument("--render", metavar="JSON")\n')
    assert option_problems(tmp_path, {"--n", "--chunk-size"}) == []
    assert option_problems(tmp_path, {"--n"}) == ["README.md:1: --chunk-size is no option of any parser"]
    (tmp_path / "experiments" / "script.py").write_text("")
    assert option_problems(tmp_path, {"--n", "--chunk-size"}) == ["docs/a.md:2: --render is no option of any parser"]
