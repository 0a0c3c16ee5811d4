"""README.md: exactly two set-up blocks, CI runs the test block verbatim, and every Python
block runs as written."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, re.S)


def test_two_setup_blocks_and_ci_runs_the_test_block() -> None:
    shell = re.findall(r"```(?:bash|sh|shell|console)\n(.*?)```", README, re.S)
    assert len(shell) == 2
    assert "capswarm run scenarios/" in shell[0] and "pip install" in shell[0]
    ci = (ROOT / ".ci" / "run").read_text()
    for line in shell[1].strip().splitlines():
        assert line in ci.splitlines(), f"CI does not run README's {line!r}"


def test_python_blocks_run(tmp_path: Path) -> None:
    code = blocks("python")
    assert code
    for i, block in enumerate(code):
        script = tmp_path / f"block_{i}.py"
        script.write_text(block)
        p = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True,
                           text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
        assert p.returncode == 0, p.stderr


def test_command_line_reference_is_true() -> None:
    p = subprocess.run([sys.executable, "-m", "capswarm_qp", "--help"], capture_output=True,
                       text=True, timeout=60)
    for command in ("run", "check", "bench", "solvers"):
        assert f"`capswarm {command}" in README and command in p.stdout
