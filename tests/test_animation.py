"""Animations of a run (issue 16, item 19): ``Result.animate`` and ``capswarm run
--animate`` write a GIF (Pillow) or an MP4 (ffmpeg from imageio-ffmpeg) of the swarm beside
the coverage bars, atomically."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.animation import PillowWriter
from PIL import Image, ImageChops

import capswarm_qp as cq
from capswarm_qp.interfaces.animation import frame_indices


@pytest.fixture(scope="module")
def run_3a() -> tuple[cq.Scenario, cq.Result]:
    sc = cq.load_scenario(Path(__file__).resolve().parent.parent / "scenarios" /
                          "example_3a.toml")
    return sc, cq.simulate(sc, duration=3.0)


def frames_of(path: Path) -> list[Image.Image]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(im.convert("RGB"))
        return out


@pytest.mark.parametrize("view", ["top", "3d"])
def test_a_gif_of_the_run(run_3a: tuple[cq.Scenario, cq.Result], tmp_path: Path,
                          view: str) -> None:
    sc, res = run_3a
    path = res.animate(tmp_path / "run.gif", view=view, frames=12, dpi=50)  # scenario from meta
    frames = frames_of(path)
    assert len(frames) == 12 and frames[0].size == (500, 225)
    assert ImageChops.difference(frames[0], frames[-1]).getbbox() is not None  # it moves
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]  # no temporary left


def test_an_mp4_of_the_run(run_3a: tuple[cq.Scenario, cq.Result], tmp_path: Path) -> None:
    sc, res = run_3a
    path = res.animate(tmp_path / "run.mp4", sc, frames=8, dpi=50)
    head = path.read_bytes()[:12]
    assert head[4:8] == b"ftyp" and path.stat().st_size > 1000


def test_frames_are_spread_over_the_run() -> None:
    for samples, frames in ((6001, 120), (5, 120), (2, 2), (1, 30), (301, 7)):
        idx = frame_indices(samples, frames)
        assert idx[0] == 0 and idx[-1] == samples - 1 and np.all(np.diff(idx) > 0)
        assert len(idx) == min(max(frames, 2), samples) if samples > 1 else len(idx) == 1


def test_a_failed_write_keeps_the_previous_file(run_3a: tuple[cq.Scenario, cq.Result],
                                                tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    sc, res = run_3a
    path = res.animate(tmp_path / "run.gif", sc, frames=4, dpi=40)
    before = path.read_bytes()

    def broken(self: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(PillowWriter, "finish", broken)
    with pytest.raises(OSError):
        res.animate(path, sc, frames=6, dpi=40)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "run.gif"]


@pytest.mark.parametrize(("name", "message"), [("movie.avi", ".gif or .mp4"),
                                               ("movie", ".gif or .mp4")])
def test_bad_animation_names_are_refused(run_3a: tuple[cq.Scenario, cq.Result], tmp_path: Path,
                                         name: str, message: str) -> None:
    sc, res = run_3a
    with pytest.raises(cq.OptionError, match=message):
        res.animate(tmp_path / name, sc)
    with pytest.raises(cq.OptionError, match="view"):
        res.animate(tmp_path / "a.gif", sc, view="side")


def test_capswarm_run_animate(scenarios_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "capswarm_qp", "run",
                        str(scenarios_dir / "example_1.toml"), "--duration", "0.5", "--out",
                        str(out), "--no-progress", "--no-figures", "--animate"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert len(frames_of(out / "animation.gif")) == 51 and "animation.gif" in p.stdout
    bad = subprocess.run([sys.executable, "-m", "capswarm_qp", "run",
                          str(scenarios_dir / "example_1.toml"), "--out", str(tmp_path / "b"),
                          "--no-progress", "--animate", "movie.avi"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and ".gif or .mp4" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "b" / "result.npz").exists()  # refused before the run
