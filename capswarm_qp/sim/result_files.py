"""Reading saved results: every malformed folder is a :class:`ResultError`.

``result.npz`` holds the arrays and (format 2) the metadata as JSON with a ``run_id``;
``meta.json`` is a readable copy. The checks: both are regular files (a FIFO or a device
would block or read without end), the archive decodes, the metadata is a JSON object of a
known format, every array is present with a real dtype and shapes that agree with each
other (T+1 samples, T steps, n units, m objectives, K modalities when the metadata lists
them; ``plant_velocities`` (T+1, n, 3) is optional).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..errors import CapswarmWarning, ResultError
from ..files import MAX_INPUT_BYTES, open_regular, read_regular

FORMAT = "capswarm-qp-result/2"
#: Formats that :func:`load_result` reads (1: ``meta.json`` only, no run id).
FORMATS = ("capswarm-qp-result/1", FORMAT)
#: The arrays of a result, and the archive member holding the metadata.
ARRAYS = ("t", "positions", "velocities", "coverage", "desired")
META_MEMBER = "meta_json"

R = TypeVar("R")


def _parse_meta(text: bytes | str, where: Path) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ResultError(f"{where}: not a capswarm-qp result ({type(exc).__name__}: "
                          f"{str(exc)[:80]})") from None
    if not isinstance(meta, dict) or meta.get("format") not in FORMATS:
        shown = meta.get("format") if isinstance(meta, dict) else None
        raise ResultError(f"{where}: not a capswarm-qp result (format {shown!r}, expected "
                          f"{FORMAT!r})")
    return meta


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    try:
        fh = open_regular(path, limit=None)
    except FileNotFoundError:
        raise ResultError(f"{path}: file not found") from None
    except OSError as exc:
        raise ResultError(str(exc)) from None
    try:
        with fh, np.load(fh, allow_pickle=False) as data:
            return {k: np.asarray(data[k]) for k in data.files}
    except Exception as exc:  # zipfile, zlib, numpy's format reader: many kinds of error
        raise ResultError(f"{path}: truncated or not a result archive ({type(exc).__name__}: "
                          f"{str(exc)[:80]})") from None


def _meta_file(path: Path) -> dict[str, Any] | None:
    """``meta.json`` parsed, or None when it is missing."""
    try:
        return _parse_meta(read_regular(path, MAX_INPUT_BYTES), path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ResultError(str(exc)) from None


def _check_shapes(arrays: dict[str, np.ndarray], where: Path, K: int) -> None:
    """Dtypes and shapes; ``K`` is the number of modalities (0: coverage is ``(T+1, m)``)."""
    for name, a in arrays.items():
        if name != META_MEMBER and a.dtype.kind not in "biuf":
            raise ResultError(f"{where}: array {name!r} has dtype {a.dtype}, expected numbers")
    t, pos, cov = arrays["t"], arrays["positions"], arrays["coverage"]
    if t.ndim != 1 or t.shape[0] < 1:
        raise ResultError(f"{where}: t has shape {t.shape}, expected (T+1,)")
    T1 = t.shape[0]
    n = pos.shape[1] if pos.ndim == 3 else -1
    if cov.ndim != (3 if K else 2):
        expected_text = f"(T+1, m, {K}) for the {K} modalities" if K else "(T+1, m)"
        raise ResultError(f"{where}: coverage has shape {cov.shape}, expected {expected_text} "
                          f"of the metadata")
    m = cov.shape[1]
    per_obj: tuple[int, ...] = (T1, m, K) if K else (T1, m)
    expected = {"positions": (T1, n, 3), "velocities": (T1 - 1, n, 3), "coverage": per_obj,
                "desired": per_obj}
    if "plant_velocities" in arrays:
        expected["plant_velocities"] = (T1, n, 3)
    for name, shape in expected.items():
        if arrays[name].shape != shape or min(shape) < 0:
            raise ResultError(f"{where}: {name} has shape {arrays[name].shape}, expected "
                              f"{shape} (from t {t.shape}, positions {pos.shape}, coverage "
                              f"{cov.shape}, {K} modalities in the metadata)")
    for name, a in arrays.items():
        if name.startswith("diag_") and a.shape != (T1 - 1,):
            raise ResultError(f"{where}: diagnostic {name[5:]!r} has shape {a.shape}, "
                              f"expected ({T1 - 1},)")


def load_result(cls: type[R], directory: Path) -> R:
    """Read the result in ``directory`` as ``cls(t=..., ..., diagnostics=..., meta=...)``.

    Raises:
        ResultError: see the module docstring.
    """
    npz_path, meta_path = directory / "result.npz", directory / "meta.json"
    if not directory.is_dir():
        what = "not found" if not directory.exists() else "not a folder"
        raise ResultError(f"{directory}: {what}")
    copy = _meta_file(meta_path)
    arrays = _read_archive(npz_path)
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise ResultError(f"{npz_path}: missing arrays {missing}")
    if META_MEMBER in arrays:
        meta = _parse_meta(str(arrays.pop(META_MEMBER)), npz_path)
        if copy is not None and copy.get("run_id") != meta.get("run_id"):
            warnings.warn(f"{meta_path} is from another save than {npz_path.name} (run id "
                          f"{copy.get('run_id')!r}, not {meta.get('run_id')!r}): using the "
                          f"metadata stored in {npz_path.name}", CapswarmWarning,
                          stacklevel=3)
    elif copy is None:
        raise ResultError(f"{meta_path}: file not found")
    elif copy.get("format") != FORMATS[0]:
        raise ResultError(f"{npz_path}: no metadata inside, but {meta_path.name} says format "
                          f"{copy.get('format')!r}: the files are from different saves")
    else:
        meta = copy
    modalities = meta.get("modalities", [])
    if not isinstance(modalities, list):
        raise ResultError(f"{npz_path}: metadata 'modalities' is {type(modalities).__name__}, "
                          f"expected a list of names")
    _check_shapes(arrays, npz_path, len(modalities))
    diags = {k[5:]: v for k, v in arrays.items() if k.startswith("diag_")}
    return cls(t=arrays["t"], positions=arrays["positions"],  # type: ignore[call-arg]
               velocities=arrays["velocities"], coverage=arrays["coverage"],
               desired=arrays["desired"], diagnostics=diags, meta=meta,
               plant_velocities=arrays.get("plant_velocities"))
