"""The package type-checks (mypy, configured in pyproject.toml) and lints clean (ruff)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_mypy_finds_no_error() -> None:
    p = run("mypy")
    assert p.returncode == 0 and "Success: no issues found" in p.stdout, p.stdout + p.stderr


def test_ruff_finds_nothing() -> None:
    p = run("ruff", "check", "capswarm_qp", "tests")
    assert p.returncode == 0, p.stdout + p.stderr


def test_no_module_over_400_lines() -> None:
    long = {str(f.relative_to(ROOT)): n for f in (ROOT / "capswarm_qp").rglob("*.py")
            if (n := len(f.read_text().splitlines())) > 400}
    assert not long, long


def test_no_test_module_imports_another() -> None:
    offenders = []
    for f in (ROOT / "tests").glob("*.py"):
        for line in f.read_text().splitlines():
            words = line.split()
            if line.startswith(("from ", "import ")) and len(words) > 1 and (
                    words[1].startswith("test_") or words[1] == "conftest"):
                offenders.append(f"{f.name}: {line}")
    assert not offenders, offenders
