"""Writing an output folder atomically (datasets, LeRobot exports).

The output is built in a staging folder next to `out` and renamed into place, so a failed
build or export leaves nothing under the real name; an existing output of the same kind is
replaced only with `overwrite` (stepped aside, swapped, then removed).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from hmc_app.errors import DatasetError

__all__ = ["check_out", "staging_folder", "move_into_place"]


def check_out(out: Path, overwrite: bool, *, holds: Callable[[Path], bool], kind: str, other: str) -> None:
    """Refuse `out` unless it is absent, empty, or (with `overwrite`) holds an output of this
    kind (`holds(out)`); `kind`/`other` name it in the messages ("a dataset", "an hmc dataset")."""
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise DatasetError(f"{out}: exists and is not a directory; choose another --out")
        if holds(out):
            if not overwrite:
                raise DatasetError(f"{out}: already holds {kind}; pass --overwrite to replace it")
        elif any(out.iterdir()):
            raise DatasetError(f"{out}: exists, is not empty and is not {other}; refusing to write into it")


def staging_folder(out: Path) -> Path:
    """A new empty folder beside `out` with ordinary permissions (mkdtemp makes it private)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0o022)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    return tmp


def move_into_place(new: Path, out: Path, *, holds: Callable[[Path], bool]) -> None:
    """Rename `new` to `out`; an old output there (checked by `check_out`) is stepped aside
    first and removed after the swap, an empty folder simply replaced."""
    if out.exists():
        if holds(out):
            old = Path(tempfile.mkdtemp(prefix=f"{out.name}.old-", dir=out.parent))
            os.replace(out, old / "previous")
            os.replace(new, out)
            shutil.rmtree(old, ignore_errors=True)
            return
        out.rmdir()
    os.replace(new, out)
