"""The imports point one way: ``posenet`` and ``datasets`` use ``cga``, ``experiments`` uses all three and
nothing imports ``experiments``; inside ``experiments`` each role's folder imports only its own layer or
lower ones; the project's modules are imported at module top there (a function-level import is for an
optional heavy third-party package only), and nowhere does a function-level import close a cycle.

The imports are read from the source (``ast``), not executed."""

from __future__ import annotations

import ast
import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("cga", "posenet", "datasets", "experiments", "configs")
# Which packages each may import (besides itself).
MAY_IMPORT = {"cga": set(), "posenet": {"cga"}, "datasets": {"cga"}, "configs": {"cga", "datasets"},
              "experiments": {"cga", "posenet", "datasets", "configs"}}
# The layers of experiments/: a module imports from its own layer or lower ones. Entry points
# (experiments/<command>.py) are the top; experiments/__init__.py exports load_run (inference).
LAYERS = {"core": 0, "refinement": 0, "training": 1, "inference": 1, "evaluation": 2, "own_scene": 3, "studies": 4}
ENTRY_LAYER = 5
# Function-level imports allowed in experiments/: optional extras and heavy packages off the common path.
OPTIONAL_HEAVY = {"pycolmap", "av", "pillow_heif", "tensorflow", "jax.experimental.jax2tf"}


def _modules() -> dict[str, str]:
    """``{dotted module name: path}`` of every module of the project's packages."""
    out = {}
    for package in PACKAGES:
        for base, _, files in os.walk(os.path.join(REPO, package)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(base, f)
                    name = os.path.relpath(path, REPO)[:-3].replace(os.sep, ".")
                    out[name.removesuffix(".__init__")] = path
    return out


MODULES = _modules()


def _imports(path: str) -> list[tuple[str, bool, int]]:
    """``(imported module, inside a function, line)`` of a file: ``from a.b import c`` gives ``a.b`` when
    ``a.b.c`` is a name inside the project's module ``a.b``, else ``a.b.c``."""
    tree = ast.parse(open(path, encoding="utf-8").read())
    inside = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside |= {id(sub) for sub in ast.walk(node) if sub is not node}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in inside, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                project_name = node.module.split(".")[0] in PACKAGES and full not in MODULES
                out.append((node.module if project_name else full, id(node) in inside, node.lineno))
    return out


IMPORTS = {name: _imports(path) for name, path in MODULES.items()}


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "experiments" or len(parts) == 1:
        return None
    return LAYERS.get(parts[1], ENTRY_LAYER)


def test_packages_import_only_the_packages_below_them():
    wrong = []
    for module, imports in IMPORTS.items():
        own = module.split(".")[0]
        for target, _, line in imports:
            top = target.split(".")[0]
            if top in PACKAGES and top != own and top not in MAY_IMPORT[own]:
                wrong.append(f"{MODULES[module]}:{line}: {own} imports {target}")
    assert wrong == []


def test_experiments_roles_import_only_their_layer_or_lower_ones():
    upward = []
    for module, imports in IMPORTS.items():
        mine = _layer(module)
        if mine is None:
            continue
        for target, _, line in imports:
            theirs = _layer(target)
            if theirs is not None and theirs > mine:
                upward.append(f"{MODULES[module]}:{line}: {module} (layer {mine}) imports {target} (layer {theirs})")
    assert upward == []


def test_nothing_imports_an_entry_point():
    entries = {m for m in MODULES if _layer(m) == ENTRY_LAYER}
    found = [f"{MODULES[m]}:{line}: imports {t}" for m, imports in IMPORTS.items() for t, _, line in imports
             if t in entries and m != t]
    assert found == []


def test_experiments_import_the_projects_modules_at_module_top():
    inside = [f"{MODULES[m]}:{line}: {t}" for m, imports in IMPORTS.items() if m.startswith("experiments")
              for t, in_function, line in imports
              if in_function and not any(t == o or t.startswith(o + ".") for o in OPTIONAL_HEAVY)]
    assert inside == []


def _reaches(start: str, goal: str) -> bool:
    """Whether ``start``'s module-top imports reach ``goal`` (through the project's modules)."""
    seen, todo = set(), [start]
    while todo:
        module = todo.pop()
        if module == goal:
            return True
        if module in seen or module not in IMPORTS:
            continue
        seen.add(module)
        todo += [t for t, in_function, _ in IMPORTS[module] if not in_function]
        todo += [t.rsplit(".", 1)[0] for t, in_function, _ in IMPORTS[module] if not in_function and "." in t]
    return False


def test_no_function_level_import_dodges_a_cycle():
    dodges = [f"{MODULES[m]}:{line}: {t} imports {m} back at module top"
              for m, imports in IMPORTS.items() for t, in_function, line in imports
              if in_function and t in MODULES and _reaches(t, m)]
    assert dodges == []


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _layer(m) == ENTRY_LAYER))
def test_an_entry_point_is_thin(module):
    """An entry point parses flags and calls its library: no class, and at most a few short functions."""
    tree = ast.parse(open(MODULES[module], encoding="utf-8").read())
    assert not [n for n in tree.body if isinstance(n, ast.ClassDef)], module
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert len(functions) <= 3, [f.name for f in functions]
    assert all(f.end_lineno - f.lineno < 45 for f in functions), [(f.name, f.end_lineno - f.lineno) for f in functions]
