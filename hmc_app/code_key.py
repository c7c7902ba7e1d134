"""Keys of the code a stored result came from.

A stored result (an episode row of `hmc matrix`, a step of `hmc experiment run`) is reused
only while the code that made it is unchanged. Both keys hash modules by their syntax
trees without docstrings, so that editing a comment or a docstring keeps the stored
results, and any change to what runs does not: `code_key` the modules of some of the
package's folders, `modules_key` the modules that some entry points import, directly or
through others (a module they never import, however near, does not change it).
"""

from __future__ import annotations

import ast
import hashlib
import re
from collections.abc import Iterable
from pathlib import Path

__all__ = ["code_key", "code_only", "imported_modules", "modules_key"]

_PACKAGE = Path(__file__).resolve().parent


def code_key(folders: Iterable[str], exclude: Iterable[str] = ()) -> str:
    """16 hex digits of the SHA-256 over the modules (``*.py``, not recursive) of each of
    `folders` (paths inside the package, "" for its top level), in that order, file by file
    in name order: each module's package-relative path and its `code_only` text. Modules in
    `exclude` (package-relative paths such as "demos/cli.py") are left out."""
    skip = frozenset(exclude)
    h = hashlib.sha256()
    for folder in folders:
        for path in sorted((_PACKAGE / folder).glob("*.py")):
            rel = path.relative_to(_PACKAGE).as_posix()
            if rel in skip:
                continue
            h.update(rel.encode())
            h.update(code_only(path.read_text()).encode())
    return h.hexdigest()[:16]


def code_only(source: str) -> str:
    """`source`'s syntax tree, dumped, with every module, class and function docstring removed."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, annotate_fields=False)


#: A module named in a string: "hmc_app.a.b" or "hmc_app.a.b:Name".
_NAMED_MODULE = re.compile(r"hmc_app(\.[A-Za-z_]\w*)+(:[A-Za-z_]\w*)?")


def imported_modules(roots: Iterable[str]) -> list[str]:
    """The hmc_app modules that `roots` (dotted names) use: the roots and every hmc_app
    module they import, directly or through others (imports inside functions too), sorted.
    A package's ``__init__`` counts where a module imports the package itself; the
    re-exports of the packages a root merely lives in do not decide what it does. A module
    named in a string ("hmc_app.sim.tasks.open_drawer:OpenDrawer" in a registry imported by
    name, "hmc_app.record._writer_process" run as a process) counts as imported."""
    seen: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _path_of(name)
        if path is None:
            continue
        seen.add(name)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                todo += [a.name for a in node.names if a.name.startswith("hmc_app")]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("hmc_app"):
                module = node.module or ""
                todo.append(module)
                todo += [f"{module}.{a.name}" for a in node.names if _path_of(f"{module}.{a.name}") is not None]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _NAMED_MODULE.fullmatch(node.value):
                todo.append(node.value.split(":")[0])
    return sorted(seen)


def modules_key(roots: Iterable[str]) -> str:
    """16 hex digits of the SHA-256 over `imported_modules(roots)`: each module's name and
    its `code_only` text. A module the roots never import does not change it."""
    h = hashlib.sha256()
    for name in imported_modules(roots):
        path = _path_of(name)
        assert path is not None
        h.update(name.encode())
        h.update(code_only(path.read_text()).encode())
    return h.hexdigest()[:16]


def _path_of(module: str) -> Path | None:
    parts = module.split(".")
    if parts[0] != "hmc_app":
        return None
    base = _PACKAGE.joinpath(*parts[1:])
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None
