"""Keys of the code a stored result came from.

A stored result (an episode row of `hmc matrix`, a step of `hmc experiment run`) is reused
only while the code that made it is unchanged. `code_key` hashes the modules of some of
the package's folders by their syntax trees without docstrings, so that editing a comment
or a docstring keeps the stored results, and any change to what runs does not.
"""

from __future__ import annotations

import ast
import hashlib
from collections.abc import Iterable
from pathlib import Path

__all__ = ["code_key", "code_only"]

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
