"""Files read and written (issue 16, items 7, 8, 12, 13): the result pair is atomic, files
follow the umask, every malformed result folder is a ResultError, and special files
(FIFOs, devices) are refused instead of blocking."""

from __future__ import annotations

import io
import json
import os
import resource
import stat
import subprocess
import sys
import threading
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from cases import VALID

import capswarm_qp as cq
from capswarm_qp.interfaces.bench import write_outputs
from capswarm_qp.interfaces.plots import save_figures


@pytest.fixture(scope="module")
def runs() -> tuple[cq.Scenario, cq.Result, cq.Result]:
    sc = cq.random_scenario(4, 2, 1, seed=5)
    return sc, cq.simulate(sc, duration=0.05), cq.simulate(sc, duration=0.1)


# ------------------------------------------------------------------ item 7: the pair is atomic
def _fail_on_replace(monkeypatch: pytest.MonkeyPatch, which: int) -> None:
    real, calls = os.replace, {"n": 0}

    def replace(src: str | Path, dst: str | Path) -> None:
        calls["n"] += 1
        if calls["n"] == which:
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize("failing_write", [1, 2])
def test_a_save_that_fails_midway_never_pairs_arrays_with_other_metadata(
        runs: tuple[cq.Scenario, cq.Result, cq.Result], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, failing_write: int) -> None:
    _, old, new = runs
    old.save(tmp_path)
    _fail_on_replace(monkeypatch, failing_write)
    with pytest.raises(OSError):
        new.save(tmp_path)
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cq.CapswarmWarning)
        back = cq.Result.load(tmp_path)
    expected = old if failing_write == 1 else new  # before or after the commit point
    assert back.n_steps == expected.n_steps
    assert back.meta["steps"] == back.n_steps and back.meta["duration"] == expected.meta[
        "duration"]
    np.testing.assert_array_equal(back.positions, expected.positions)
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_stale_meta_json_is_reported(runs: tuple[cq.Scenario, cq.Result, cq.Result],
                                       tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _, old, new = runs
    old.save(tmp_path)
    _fail_on_replace(monkeypatch, 2)
    with pytest.raises(OSError):
        new.save(tmp_path)
    monkeypatch.undo()
    with pytest.warns(cq.CapswarmWarning, match="from another save"):
        cq.Result.load(tmp_path)


# ------------------------------------------------------------------ item 8: the umask
@pytest.fixture(params=[0o022, 0o002, 0o077], ids=["022", "002", "077"])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


@pytest.mark.filterwarnings("ignore:No artists with labels")  # an empty benchmark's legend
def test_written_files_follow_the_umask(runs: tuple[cq.Scenario, cq.Result, cq.Result],
                                        tmp_path: Path, umask: int) -> None:
    sc, res, _ = runs
    res.save(tmp_path / "r")
    save_figures(res, sc, tmp_path / "r")
    bench = {"date": "today", "machine": {"platform": "p", "cpus": 2, "blas": "b"},
             "settings": {"steps": 1, "warmup": 0, "seed": 0}, "runs": []}
    write_outputs(bench, tmp_path / "b")
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) >= 8
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask, p.name


# ------------------------------------------------------------------ item 12: malformed folders
def _npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _valid_arrays(res: cq.Result) -> dict[str, np.ndarray]:
    return {"t": res.t, "positions": res.positions, "velocities": res.velocities,
            "coverage": res.coverage, "desired": res.desired}


def _corruptions(res: cq.Result) -> list[tuple[str, Callable[[Path], None]]]:
    good = _valid_arrays(res)
    meta1 = json.dumps({"format": "capswarm-qp-result/1"})

    def npz(**change: object) -> Callable[[Path], None]:
        arrays = {k: v for k, v in {**good, **change}.items() if v is not None}

        def apply(d: Path) -> None:
            (d / "result.npz").write_bytes(_npz(**arrays))  # type: ignore[arg-type]
            (d / "meta.json").write_text(meta1)
        return apply

    def write(name: str, data: bytes | str) -> Callable[[Path], None]:
        def apply(d: Path) -> None:
            target = d / name
            target.write_bytes(data if isinstance(data, bytes) else data.encode())
        return apply

    def truncate(fraction: float) -> Callable[[Path], None]:
        def apply(d: Path) -> None:
            data = (d / "result.npz").read_bytes()
            (d / "result.npz").write_bytes(data[: int(len(data) * fraction)])
        return apply

    def flip(d: Path) -> None:  # corrupt the compressed data, keep the zip directory
        data = bytearray((d / "result.npz").read_bytes())
        for k in range(200, min(len(data) - 400, 2000)):
            data[k] ^= 0x5A
        (d / "result.npz").write_bytes(bytes(data))

    def folder(name: str) -> Callable[[Path], None]:
        def apply(d: Path) -> None:
            (d / name).unlink()
            (d / name).mkdir()
        return apply

    def remove(name: str) -> Callable[[Path], None]:
        return lambda d: (d / name).unlink()

    return [
        ("meta not json", write("meta.json", "{not json")),
        ("meta a list", write("meta.json", "[1, 2]")),
        ("meta null", write("meta.json", "null")),
        ("meta deeply nested", write("meta.json", "[" * 100000 + "]" * 100000)),
        ("meta not utf-8", write("meta.json", b"\xff\xfe\x00\x01")),
        ("meta a folder", folder("meta.json")),
        ("npz a folder", folder("result.npz")),
        ("npz missing", remove("result.npz")),
        ("npz empty", write("result.npz", b"")),
        ("npz a .npy", write("result.npz", (lambda b: (np.save(b, np.ones(3)), b.getvalue())[1])(
            io.BytesIO()))),
        *[(f"npz truncated {f}", truncate(f)) for f in (0.1, 0.5, 0.9, 0.99)],
        ("npz corrupted", flip),
        ("npz object array", npz(positions=np.array([object()] * 3, dtype=object))),
        ("npz text array", npz(t=np.array(["a", "b"]))),
        ("npz positions 2-d", npz(positions=good["positions"][:, :, 0])),
        ("npz velocities too long", npz(velocities=good["positions"])),
        ("npz coverage of other length", npz(coverage=good["coverage"][:-1])),
        ("npz desired other m", npz(desired=good["desired"][:, :1])),
        ("npz t 2-d", npz(t=good["t"][:, None])),
        ("npz t empty", npz(t=np.zeros(0))),
        ("npz without t", npz(t=None)),
        ("npz diagnostic of wrong length", npz(diag_stage=np.zeros(3))),
        ("format 2 meta, old archive", lambda d: (d / "result.npz").write_bytes(_npz(**good))),
        ("meta of format 1 missing", lambda d: ((d / "result.npz").write_bytes(_npz(**good)),
                                                (d / "meta.json").unlink())),
    ]


def test_every_malformed_result_folder_is_a_result_error(
        runs: tuple[cq.Scenario, cq.Result, cq.Result], tmp_path: Path) -> None:
    _, res, _ = runs
    crashed = []
    for k, (name, corrupt) in enumerate(_corruptions(res)):
        d = tmp_path / f"c{k}"
        res.save(d)
        corrupt(d)
        try:
            cq.Result.load(d)
        except cq.ResultError as exc:
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001 - what the test is about
            crashed.append(f"{name}: {type(exc).__name__}: {str(exc)[:60]}")
        else:
            crashed.append(f"{name}: accepted")
    (tmp_path / "afile").write_text("")
    for bad in (tmp_path / "afile", tmp_path / "nowhere"):
        with pytest.raises(cq.ResultError):
            cq.Result.load(bad)
    assert not crashed, crashed


def _returns_within(seconds: float, call: Callable[[], object], unblock: Path) -> object:
    out: list[object] = []
    th = threading.Thread(target=lambda: out.append(_catch(call)), daemon=True)
    th.start()
    th.join(seconds)
    if th.is_alive():  # release the reader so the thread can end, then fail
        fd = os.open(unblock, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        th.join(5)
        pytest.fail("blocked on a FIFO")
    return out[0]


def _catch(call: Callable[[], object]) -> object:
    try:
        return call()
    except Exception as exc:  # noqa: BLE001
        return exc


@pytest.mark.parametrize("name", ["meta.json", "result.npz"])
def test_result_files_that_are_fifos_are_refused(
        runs: tuple[cq.Scenario, cq.Result, cq.Result], tmp_path: Path, name: str) -> None:
    _, res, _ = runs
    res.save(tmp_path)
    (tmp_path / name).unlink()
    os.mkfifo(tmp_path / name)
    got = _returns_within(10.0, lambda: cq.Result.load(tmp_path), tmp_path / name)
    assert isinstance(got, cq.ResultError) and "FIFO" in str(got)


# ------------------------------------------------------------------ item 13: special inputs
def _limit_memory() -> None:  # a reader of /dev/zero must not take the machine down
    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))


@pytest.mark.parametrize("where", ["scenario", "swarm.positions", "swarm.max_speed"])
@pytest.mark.parametrize("special", ["fifo", "/dev/zero"])
def test_special_files_are_refused_at_once(tmp_path: Path, where: str, special: str) -> None:
    path = tmp_path / "special"
    if special == "fifo":
        os.mkfifo(path)
    else:
        path = Path(special)
    swarm = VALID.replace("[[units]]\nposition = [1.0, 4.0, 1.0]\nmax_speed = 1.0\n", "")
    np.save(tmp_path / "p.npy", np.array([[1.0, 4.0, 1.0], [2.0, 5.0, 2.0]]))
    swarm = swarm.replace("[[units]]\nposition = [2.0, 5.0, 2.0]\nmax_speed = 1.0\n",
                          '[swarm]\npositions = "p.npy"\n')
    scenario = tmp_path / "s.toml"
    if where == "scenario":
        scenario = path
    elif where == "swarm.positions":
        scenario.write_text(swarm.replace('"p.npy"', f'"{path}"'))
    else:
        scenario.write_text(swarm.replace('"p.npy"\n', f'"p.npy"\nmax_speed = "{path}"\n'))
    try:
        p = subprocess.run([sys.executable, "-m", "capswarm_qp", "check", str(scenario)],
                           capture_output=True, text=True, timeout=30,
                           preexec_fn=_limit_memory)
    except subprocess.TimeoutExpired:
        pytest.fail(f"capswarm check blocked on {special} as {where}")
    kind = "FIFO" if special == "fifo" else "character device"
    assert p.returncode == 2 and kind in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    if where != "scenario":
        assert where in p.stderr
