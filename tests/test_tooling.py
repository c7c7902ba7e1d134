"""What CI enforces besides behaviour: `ruff check`, `ruff format --check` and `pyright` (the
configuration in pyproject.toml) over the package, the tests, the examples and the tools; and
the lazily importing packages' `__all__` agreeing with what they import on first use."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The checked folders that exist (examples/ and tools/ may not).
PATHS = [p for p in ("hmc_app", "tests", "examples", "tools") if (ROOT / p).is_dir()]
#: Packages whose names load on first use (a module-level __getattr__ over a name -> module table).
LAZY_PACKAGES = ("hmc_app.dataset", "hmc_app.demos", "hmc_app.policy", "hmc_app.record", "hmc_app.teleop")


def _run(tool: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """`tool` from the environment running the tests (the test extra installs it), in the repository root."""
    exe = Path(sys.executable).parent / tool
    if not exe.exists():
        pytest.fail(f"{exe} is missing: install the test extra (pip install -e '.[test]')")
    # pyright's Python wrapper would otherwise ask PyPI for a newer release on every run
    env = {**os.environ, "PYRIGHT_PYTHON_IGNORE_WARNINGS": "1"}
    return subprocess.run([str(exe), *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def _passes(proc: subprocess.CompletedProcess[str], hint: str, *, keep: int = 300) -> None:
    """Fail with the tool's output (its first `keep` lines and its last 50) unless it exited 0."""
    if proc.returncode == 0:
        return
    lines = (proc.stdout + proc.stderr).splitlines()
    if len(lines) > keep + 50:
        lines = [*lines[:keep], f"... {len(lines) - keep - 50} lines left out ...", *lines[-50:]]
    pytest.fail(f"{hint} (exit status {proc.returncode})\n\n" + "\n".join(lines), pytrace=False)


def test_ruff_finds_no_lint_errors():
    proc = _run("ruff", "check", "--no-cache", "--output-format", "concise", *PATHS)
    _passes(proc, "ruff check found problems (`.venv/bin/ruff check --fix` fixes those marked [*])")


def test_ruff_format_would_change_nothing():
    proc = _run("ruff", "format", "--no-cache", "--check", *PATHS)
    _passes(proc, "ruff format would change files (run `.venv/bin/ruff format`)")


def test_pyright_finds_no_type_errors_or_warnings():
    # --pythonpath: resolve imports in the environment running the tests; --warnings: fail on warnings too.
    proc = _run("pyright", "--pythonpath", sys.executable, "--warnings", timeout=600)
    _passes(proc, "pyright found problems")


@pytest.mark.parametrize("package", LAZY_PACKAGES)
def test_a_lazy_packages_all_names_what_it_loads_on_first_use(package):
    mod = importlib.import_module(package)
    table = getattr(mod, "_EXPORTS", None) or mod._WHERE
    names = list(mod.__all__)
    assert len(names) == len(set(names)), f"{package}.__all__ names a name twice"
    assert set(table) <= set(names), f"{package}.__all__ misses {sorted(set(table) - set(names))}"
    for name in names:
        assert getattr(mod, name) is not None, f"{package}.{name}"
