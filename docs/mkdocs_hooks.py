"""mkdocs hooks that build the documentation site from the repository as it is.

The pages are the repository's own Markdown files at their own paths (README.md is the
front page, so every relative link between them holds), the figures and scenario files
they link to, and one API reference page per module of `capswarm_qp`, rendered from the
docstrings by mkdocstrings. Nothing is copied into `docs/`: a page cannot go stale.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent
# what the pages link to besides other pages
ASSETS = (".png", ".gif", ".toml", ".svg")
# folders whose Markdown is the project's own (tests/data and the like are not pages)
PAGES = ("README.md", "CHANGELOG.md", "formulations/", "scenarios/", "sweeps/", "bench/",
         "docs/figures/", "notebooks/")


def _tracked() -> list[str]:
    """The repository's tracked files (git ls-files), as paths relative to the root."""
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout
    return out.splitlines()


def _module_pages() -> dict[str, str]:
    """src_uri -> Markdown of one API page per module of capswarm_qp."""
    pages = {}
    for path in sorted((ROOT / "capswarm_qp").rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__main__":
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
            uri = "reference/" + "/".join(parts) + "/index.md"
        else:
            uri = "reference/" + "/".join(parts) + ".md"
        name = ".".join(parts)
        pages[uri] = f"# `{name}`\n\n::: {name}\n"
    return pages


def on_files(files: Files, config: Any) -> Files:
    for rel in _tracked():
        if rel.startswith(PAGES) and (rel.endswith(".md") or rel.endswith(ASSETS)):
            files.append(File.generated(config, rel, abs_src_path=str(ROOT / rel)))
    for uri, text in _module_pages().items():
        files.append(File.generated(config, uri, content=text))
    return files
