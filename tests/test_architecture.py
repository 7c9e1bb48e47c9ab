"""The shape of the code, read from its source with the standard library's ``ast``: no import cycle
anywhere (imports inside functions and under ``TYPE_CHECKING`` count), arrows between the three
floors only downward (experiments → controllers → mjx_vehicle; controllers never see a plant),
modules and functions a reader holds in mind, and ``experiments/`` in the wings that
``docs/architecture.md`` names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mjx_vehicle", "controllers", "experiments")
MAX_FUNCTION_LINES = 60  # def line through last line (decorators not counted)
MAX_TOP_LEVEL_EXPERIMENTS = 6  # modules of experiments/ beside its wings (``__init__`` not counted)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name → file, for every module of the project's packages under ``root``."""
    found = {}
    for package in PACKAGES:
        for file in sorted((root / package).rglob("*.py")):
            parts = list(file.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = file
    return found


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the project modules it imports, wherever the import statement stands. ``from a
    import b`` counts as an import of ``a.b`` when that is a module, else of ``a``. (Importing a
    submodule also runs its package's ``__init__``; that implicit step is not an edge: every
    package ``__init__`` that re-exports its modules would otherwise be a cycle.)"""

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in mods:
                return ".".join(parts[:i])
        return None

    graph = {}
    for name, file in mods.items():
        package = name if file.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if isinstance(node, ast.Import):
                deps.update(filter(None, (resolve(a.name) for a in node.names)))
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                for alias in node.names:
                    target = resolve(f"{base}.{alias.name}")
                    target = target if target and target != resolve(base) and target in mods else resolve(base)
                    if target:
                        deps.add(target)
        deps.discard(name)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module, or a module importing itself
    (Tarjan's algorithm, iterative)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import(tmp_path):
    """The check itself: a two-module cycle made by an import inside a function (and one under
    TYPE_CHECKING) is found; the same modules without the back edge are not a cycle."""
    package = tmp_path / "controllers"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from controllers.b import thing\n")
    (package / "b.py").write_text("def thing():\n    from controllers import a\n    return a\n")
    (package / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from controllers.d import X\n"
    )
    (package / "d.py").write_text("from . import c\n")
    found = cycles(import_graph(modules(tmp_path)))
    assert found == [["controllers.a", "controllers.b"], ["controllers.c", "controllers.d"]]
    (package / "b.py").write_text("def thing():\n    return 1\n")
    (package / "d.py").write_text("X = 1\n")
    assert cycles(import_graph(modules(tmp_path))) == []


def test_no_import_cycle_anywhere_in_the_project():
    graph = import_graph(modules())
    assert len(graph) > 50  # the walk saw the project
    found = cycles(graph)
    assert not found, "import cycles: " + "; ".join(" ↔ ".join(c) for c in found)


def test_imports_point_down_the_floors():
    """mjx_vehicle imports neither controllers nor experiments; controllers never imports
    experiments, nor a plant, nor MuJoCo (a controller sees a state, a time and a path)."""
    graph = import_graph(modules())
    wrong = []
    for name, deps in graph.items():
        for dep in deps:
            floor, dep_floor = name.split(".")[0], dep.split(".")[0]
            if floor == "mjx_vehicle" and dep_floor != "mjx_vehicle":
                wrong.append(f"{name} → {dep}")
            if floor == "controllers" and (dep_floor == "experiments" or dep.startswith("mjx_vehicle.plants")):
                wrong.append(f"{name} → {dep}")
    for name, file in modules().items():
        if name.startswith("controllers"):
            tree = ast.parse(file.read_text())
            names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
            names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
            wrong += [f"{name} → {m}" for m in names if m.split(".")[0] == "mujoco"]
    assert not wrong, "imports against the floors: " + ", ".join(sorted(wrong))


def test_no_module_is_longer_than_a_few_hundred_lines():
    """STYLE.md: files of a few hundred lines at most, each one idea (the study package's rule: ~350)."""
    long = {name: n for name, f in modules().items() if (n := len(f.read_text().splitlines())) > 390}
    assert not long, f"modules over 390 lines: {long}"


def long_functions(mods: dict[str, Path], limit: int = MAX_FUNCTION_LINES) -> dict[str, int]:
    """``module:Qualified.name`` → its length in lines (``end_lineno − lineno + 1``: the def line
    through its last line, docstring included, decorators not) for every function and method,
    nested ones included, longer than ``limit``."""
    found = {}
    for name, file in mods.items():

        def visit(node: ast.AST, prefix: str, module: str = name) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    qualname = f"{prefix}{child.name}"
                    if not isinstance(child, ast.ClassDef):
                        length = child.end_lineno - child.lineno + 1
                        if length > limit:
                            found[f"{module}:{qualname}"] = length
                    visit(child, f"{qualname}.", module)
                else:
                    visit(child, prefix, module)

        visit(ast.parse(file.read_text(), str(file)), "")
    return found


def test_the_function_length_check_finds_a_long_function_nested_or_not(tmp_path):
    """The check itself: a 61-line method, a 61-line nested function and the function that holds it
    are found, each by its qualified name; a 60-line function under two decorators is not."""
    package = tmp_path / "experiments"
    package.mkdir()
    (package / "__init__.py").write_text("")

    def body(n: int, indent: str) -> str:
        return "".join(f"{indent}x = {i}\n" for i in range(n))

    (package / "a.py").write_text(
        "class C:\n    def long(self):\n" + body(60, "        ")  # 61 lines with its def
        + "\n\n@staticmethod\n@staticmethod\ndef fits():\n" + body(59, "    ")  # 60
    )  # fmt: skip
    (package / "b.py").write_text("def outer():\n    def inner():\n" + body(60, "        ") + "    return inner\n")
    assert long_functions(modules(tmp_path)) == {
        "experiments.a:C.long": 61,
        "experiments.b:outer": 63,
        "experiments.b:outer.inner": 61,
    }


def test_no_function_is_longer_than_sixty_lines():
    """STYLE.md: functions a reader holds in mind (MJPC's planners keep each phase short)."""
    long = long_functions(modules())
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: " + ", ".join(
        f"{k} ({n})" for k, n in sorted(long.items())
    )


def wings(root: Path = ROOT) -> set[str]:
    """The packages directly under ``experiments/`` (folders with an ``__init__.py``)."""
    return {d.name for d in (root / "experiments").iterdir() if (d / "__init__.py").is_file()}


def documented_wings(doc: Path) -> set[str]:
    """The wings that ``doc`` names: the first cells of its Markdown table rows that are a folder
    of ``experiments/`` (`` `experiments/NAME/` ``)."""
    cell = re.compile(r"^\|\s*`experiments/([A-Za-z_][A-Za-z0-9_]*)/`\s*\|")
    return {m.group(1) for line in doc.read_text().splitlines() if (m := cell.match(line))}


def test_experiments_has_few_top_level_modules_beside_its_wings():
    """``experiments/`` is its wings plus a few modules that compose them (the CLI, the runner)."""
    top = sorted(f.name for f in (ROOT / "experiments").glob("*.py") if f.name != "__init__.py")
    assert len(top) <= MAX_TOP_LEVEL_EXPERIMENTS, f"experiments/ has {len(top)} top-level modules: {top}"


def test_the_wings_in_the_architecture_doc_are_the_packages_of_experiments():
    """docs/architecture.md's table of wings and the folders under experiments/ name the same set."""
    doc = ROOT / "docs" / "architecture.md"
    documented, present = documented_wings(doc), wings()
    assert present, "no wing packages found under experiments/"
    assert documented == present, (
        f"wings only in {doc.name}: {sorted(documented - present)}; "
        f"only in experiments/: {sorted(present - documented)}"
    )
