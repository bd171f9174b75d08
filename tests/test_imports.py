"""The import structure of ``wgps``, read from the source with ``ast`` (nothing is imported, so no Warp):
no import cycle between its modules, arrows point down the declared layers only, and a function-level
import says why it is deferred.

The layers (DESIGN.md, "the shape today"): cli -> train/evaluate -> algorithm -> workers -> rollout ->
world/grasp/dynamics/policy/... -> scene -> config/errors/files. A helper two commands need lives below
both, never in a command module.
"""

from __future__ import annotations

import ast
from pathlib import Path

from wgps.config import PROJECT_ROOT

PACKAGE = PROJECT_ROOT / "wgps"

#: Module prefix -> layer; a module takes its longest prefix's layer. An import may go to its own layer
#: or below, never above. Every module must be covered: a new one is placed here on purpose.
LAYERS = {
    # entry points: ``wgps <command>``, ``python -m wgps``, ``python -m wgps.evaluate``; the lazy public API
    "wgps": 7,
    "wgps.__main__": 7,
    "wgps.cli": 7,
    "wgps.evaluate.__main__": 7,
    # what the commands run
    "wgps.train": 6,
    "wgps.evaluate": 6,
    "wgps.demo": 6,
    # the learner
    "wgps.algorithm": 5,
    "wgps.mdgps": 5,
    # where jobs run
    "wgps.workers": 4,
    # a controller on worlds: trials, what the C-step needs from a condition's samples
    "wgps.rollout": 3,
    # the policy's gradient through the episode: what a refinement job computes from its samples
    "wgps.refine": 3,
    # the simulator and what acts in it
    "wgps.world": 2,
    "wgps.grasp": 2,
    "wgps.dynamics": 2,
    "wgps.policy": 2,
    "wgps.ik": 2,
    "wgps.sampling": 2,
    "wgps.recording": 2,
    "wgps.cost": 2,
    "wgps.trajopt": 2,
    "wgps.controller": 2,
    "wgps.samples": 2,
    # the task's files: the USD stage, the robot, the objects and parts
    "wgps.scene": 1,
    # the ground floor
    "wgps.config": 0,
    "wgps.errors": 0,
    "wgps.files": 0,
    "wgps.cores": 0,
    "wgps.transforms": 0,
    "wgps.seeds": 0,
}

DEFERRED = "# deferred:"


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the package (a package by its ``__init__``)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PROJECT_ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The package module ``name`` lives in (itself, or its nearest enclosing one); None outside wgps."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _targets(node: ast.Import | ast.ImportFrom, module: str) -> set[str]:
    """The wgps modules an import statement of ``module`` loads."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative: from the package that holds ``module``
            is_package = MODULES[module].name == "__init__.py"
            package = module.split(".")[: len(module.split(".")) - node.level + is_package]
            base = ".".join(package + ([base] if base else []))
        # ``from pkg import sub`` loads the submodule where there is one
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    return {t for t in map(_resolve, names) if t is not None and t != module}


def _is_main_guard(node: ast.stmt) -> bool:
    """``if __name__ == "__main__":``: a module run as a script (an entry point's alias), not a dependency."""
    test = node.test if isinstance(node, ast.If) else None
    return (
        isinstance(test, ast.Compare)
        and isinstance(test.left, ast.Name)
        and test.left.id == "__name__"
        and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in test.comparators)
    )


def _imports(module: str) -> tuple[list[tuple[int, set[str]]], list[ast.stmt]]:
    """(module-level imports as (line, targets), function-level import statements) of ``module``.

    Module level includes ``if``/``try`` blocks (``TYPE_CHECKING``, optional imports), not a main guard."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    top, nested = [], []

    def visit(body, in_function):
        for node in body:
            if _is_main_guard(node):
                continue
            if isinstance(node, ast.Import | ast.ImportFrom):
                (nested if in_function else top).append(node)
                continue
            inner = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            for field in ("body", "orelse", "finalbody", "handlers"):
                for child in getattr(node, field, []) or []:
                    visit([child], inner)
            for case in getattr(node, "cases", []) or []:
                visit(case.body, inner)

    visit(tree.body, False)
    return [(n.lineno, _targets(n, module)) for n in top], nested


IMPORTS = {m: _imports(m) for m in MODULES}


def _layer(module: str) -> int | None:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        layer = LAYERS.get(".".join(parts[:k]))
        if layer is not None:
            return layer
    return None


def _where(module: str, line: int) -> str:
    return f"{MODULES[module].relative_to(PROJECT_ROOT)}:{line}"


def test_every_module_has_a_layer():
    assert [m for m in MODULES if _layer(m) is None] == []


def test_module_level_imports_have_no_cycle():
    graph = {m: sorted({t for _, ts in IMPORTS[m][0] for t in ts}) for m in MODULES}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(m, path):
        state[m] = 1
        for t in graph[m]:
            if state.get(t) == 1:
                cycles.append(" -> ".join(path[path.index(t) :] + [t]))
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_imports_point_down_the_layers():
    """Module-level and deferred imports alike: a deferred import up a layer is how a cycle hides."""
    upward = []
    for m, (top, nested) in IMPORTS.items():
        for line, targets in top + [(n.lineno, _targets(n, m)) for n in nested]:
            upward += [
                f"{_where(m, line)}: {m} ({_layer(m)}) imports {t} ({_layer(t)})"
                for t in sorted(targets)
                if _layer(t) > _layer(m)
            ]
    assert upward == []


def _bound_names(module: str) -> set[str] | None:
    """The names ``module`` binds at module level (None: it answers any name, a ``__getattr__``)."""
    names = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names |= {(a.asname or a.name).partition(".")[0] for a in node.names}
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return None if "__getattr__" in names else names


def test_imported_names_exist():
    """``from wgps.x import name``: ``x`` defines ``name`` (or has the submodule): a moved name leaves no
    stale import behind, in the package, the tests or the tools."""
    bound = {m: _bound_names(m) for m in MODULES}
    stale = []
    files = [*PACKAGE.rglob("*.py"), *(PROJECT_ROOT / "tests").glob("*.py"), *(PROJECT_ROOT / "tools").glob("*.py")]
    for path in sorted(files):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").startswith("wgps"):
                where = f"{path.relative_to(PROJECT_ROOT)}:{node.lineno}"
                if node.module not in MODULES:
                    stale.append(f"{where}: no module {node.module}")
                    continue
                names = bound[node.module]
                stale += [
                    f"{where}: {node.module} has no {a.name}"
                    for a in node.names
                    if names is not None and a.name not in names and f"{node.module}.{a.name}" not in MODULES
                ]
            elif isinstance(node, ast.Import):
                stale += [
                    f"{path.relative_to(PROJECT_ROOT)}:{node.lineno}: no module {a.name}"
                    for a in node.names
                    if a.name.startswith("wgps") and a.name not in MODULES
                ]
    assert stale == []


def _deferred_reason(lines: list[str], node: ast.stmt) -> bool:
    """Whether the import says why it is deferred: ``# deferred: <reason>`` on its own lines, or on the
    comment line above it (or above the run of imports it belongs to)."""
    if any(DEFERRED in lines[i] for i in range(node.lineno - 1, node.end_lineno)):
        return True
    i = node.lineno - 2
    while i >= 0 and lines[i].strip().startswith(("import ", "from ")):
        i -= 1
    return i >= 0 and lines[i].strip().startswith(DEFERRED)


def test_function_level_imports_say_why_they_are_deferred():
    missing = []
    for m, (_, nested) in IMPORTS.items():
        lines = MODULES[m].read_text().splitlines()
        missing += [_where(m, n.lineno) for n in nested if not _deferred_reason(lines, n)]
    assert missing == [], f"move these imports to the module's top, or say why not ({DEFERRED} <reason>)"
