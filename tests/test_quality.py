"""Rules of the code base that neither linter nor type checker states: module length,
independent test modules and layers that only point down. (ruff and mypy run as steps of
their own in `.ci/run`.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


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


def test_the_version_is_written_once() -> None:
    """pyproject.toml reads it from capswarm_qp.__version__; CITATION.cff repeats it."""
    import tomllib

    import capswarm_qp

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and project["dynamic"] == ["version"]
    cff = [line for line in (ROOT / "CITATION.cff").read_text().splitlines()
           if line.startswith("version:")]
    assert cff == [f'version: "{capswarm_qp.__version__}"']


def test_layers_only_point_down() -> None:
    """import-linter's layers contract (``[tool.importlinter]`` in pyproject.toml), lazy
    imports included."""
    exe = Path(sys.executable).parent / "lint-imports"
    out = subprocess.run([str(exe), "--no-cache"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout, out.stdout
