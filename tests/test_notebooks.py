"""The notebooks run, each within 60 s, show every figure as an image, and are committed
without outputs."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def test_three_notebooks() -> None:
    assert [p.name for p in NOTEBOOKS] == ["01_paper_examples.ipynb", "02_pinv_vs_qp.ipynb",
                                           "03_scaling.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_without_outputs(path: Path) -> None:
    nb = json.loads(path.read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert cell.get("outputs", []) == [] and cell.get("execution_count") is None, (
                f"{path.name} has committed outputs: clear them before committing")


@pytest.mark.acceptance  # every notebook run end to end: about a minute
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_within_60_s(path: Path) -> None:
    import nbformat  # the test extra installs it: never skipped
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError if a cell (an assertion) fails
    elapsed = time.perf_counter() - t0
    assert elapsed < 60.0, f"{path.name} took {elapsed:.1f} s"
    assert_figures_are_images(nb, path.name)


#: A call that puts a figure on the page: display(figure_3d(...)), display(plot(...)),
#: display(fig).
FIGURE_CALL = re.compile(r"display\((figure_\w+|plot|fig)\b")


def assert_figures_are_images(nb: Any, name: str) -> None:
    """Every cell that displays figures shows each one as an image/png output, and no
    output is a figure's text stand-in (``<Figure size 700x600 with 1 Axes>``)."""
    shown = 0
    for k, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        images = [o for o in cell.outputs if "image/png" in o.get("data", {})]
        for o in cell.outputs:
            text = o.get("data", {}).get("text/plain", "")
            assert "image/png" in o.get("data", {}) or not text.startswith("<Figure size"), (
                f"{name} cell {k} shows a figure as text: {text}")
        calls = len(FIGURE_CALL.findall(cell.source))
        assert len(images) >= calls, f"{name} cell {k}: {calls} figures, {len(images)} images"
        shown += calls
    assert shown > 0, f"{name} displays no figure"
