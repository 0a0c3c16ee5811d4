"""The results folder of a sweep: a Parquet dataset of rows, a manifest, trajectories.

Layout of ``DIR``::

    sweep.json              the manifest: the sweep file's text, axes, every run's key
    rows/part-*.parquet     rows, one file per completed chunk, each written atomically
    rows/all-*.parquet      parts merged at the end of a sweep (then the parts removed)
    trajectories/KEY.npz    decimated trajectories (optional)

Every file is written to a temporary name and renamed, so an interrupted or killed client
leaves only complete files. A row can be stored twice (a crash between a merge and the
removal of its parts, or an error retried): :meth:`SweepStore.read` keeps one row per run
key, a successful one before an error, the latest first.

``rows/`` belongs to the store: a ``*.parquet`` file there that the store did not write
(another name, or a table without the row columns) is refused with its path, as a
foreign manifest is, before anything is read, merged or removed; other files (not
``*.parquet``) are left alone.
"""

from __future__ import annotations

import io
import json
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from ..atomic import write_atomic
from ..errors import OptionError, ResultError
from ..settings import QPOptions
from .metrics import METRICS
from .sweepfile import Plan

FORMAT = "capswarm-qp-sweep/1"
MANIFEST = "sweep.json"
ROWS = "rows"
TRAJECTORIES = "trajectories"

_FIXED: dict[str, pa.DataType] = {
    "run_key": pa.string(), "index": pa.int64(), "replicate": pa.int64(),
    "backend": pa.string(), "duration": pa.float64(), "dt": pa.float64(),
    "status": pa.string(), "error": pa.string(), "warnings": pa.string(),
    "wall_time": pa.float64(), "cpu_time": pa.float64(), "host": pa.string(), "worker": pa.string(),
    "pid": pa.int64(), "version": pa.string(), "started_at": pa.float64(),
    "finished_at": pa.float64()}
_TYPES = {"double": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
          "list<double>": pa.list_(pa.float64())}
#: Names of the row files the store writes: parts (time_ns, pid, sequence), merged files.
ROW_FILE = re.compile(r"(?:part-[0-9]+-[0-9]+-[0-9]+|all-[0-9]+)\.parquet")
#: Temporary names of row files being written (:func:`~capswarm_qp.atomic.write_atomic`).
_TEMPORARY = re.compile(r"\.(?:part-[0-9]+-[0-9]+-[0-9]+|all-[0-9]+)\.parquet"
                        r"\.[0-9a-f]{12}\.tmp")
#: Columns every row file the store writes holds, with the kind of their type.
_ROW_COLUMNS: dict[str, tuple[str, Any]] = {
    "run_key": ("a string", lambda t: pa.types.is_string(t) or pa.types.is_large_string(t)),
    "index": ("an integer", pa.types.is_integer),
    "status": ("a string", lambda t: pa.types.is_string(t) or pa.types.is_large_string(t)),
    "error": ("a string", lambda t: pa.types.is_string(t) or pa.types.is_large_string(t)),
    "finished_at": ("a number", pa.types.is_floating)}


def _value_type(values: list[Any]) -> pa.DataType:
    present = [v for v in values if v is not None]
    if not present:
        return pa.string()
    if all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.float64()
    if all(isinstance(v, (list, tuple)) for v in present):
        return pa.list_(pa.string())
    return pa.string()


def row_schema(plan: Plan) -> pa.Schema:
    """Parameter columns (typed by their values), then the metrics and run columns."""
    qp_types = {n: k for n, _, k, _ in QPOptions.declarations()}
    names: dict[str, list[Any]] = {}
    for spec in plan.runs:
        for k, v in spec.params.items():
            names.setdefault(k, []).append(v)
    first = ("run_key", "index", "replicate")
    fields = [pa.field(n, _FIXED[n]) for n in first]
    for name, values in names.items():
        if name in first:
            continue
        if name in _FIXED:
            typ = _FIXED[name]
        elif qp_types.get(name) is bool:
            typ = pa.bool_()
        else:
            typ = _value_type(values)
        fields.append(pa.field(name, typ))
    seen = {f.name for f in fields}
    fields += [pa.field(n, _FIXED[n]) for n in ("status", "error", "warnings")]
    fields += [pa.field(n, _TYPES[t]) for n, t in METRICS.items()]
    fields += [pa.field(n, t) for n, t in _FIXED.items()
               if n not in seen and n not in ("status", "error", "warnings")]
    return pa.schema(fields)


class SweepStore:
    """Reads and writes one sweep's results folder."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.rows_dir = self.out / ROWS
        self.traj_dir = self.out / TRAJECTORIES
        self._seq = 0

    # ------------------------------------------------------------------ folder
    def check_folder(self, flag: str = "--out") -> None:
        """Refuse, before anything runs or is written, a results folder that cannot be
        one: ``out`` (or the nearest of its parents that exists) is a file or anything
        else but a folder, or ``rows/`` or ``trajectories/`` in it is not a folder.

        Raises:
            OptionError: naming ``flag``, ``out`` and the path in the way.
        """
        for path in (self.out, *self.out.parents):
            if path.exists() or path.is_symlink():
                break
        if not path.is_dir():
            where = "" if path == self.out else f" {path}"
            raise OptionError(f"{flag} {self.out}:{where} exists and is not a folder "
                              f"(expected a results folder, or a path where one can be "
                              f"created)")
        for sub in (self.rows_dir, self.traj_dir):
            if (sub.exists() or sub.is_symlink()) and not sub.is_dir():
                raise OptionError(f"{flag} {self.out}: {sub} exists and is not a folder "
                                  f"(the store writes its files there)")

    # ------------------------------------------------------------------ manifest
    def manifest(self) -> dict[str, Any] | None:
        """The stored manifest, or None for a new folder.

        Raises:
            ResultError: a manifest that is not a sweep's.
        """
        path = self.out / MANIFEST
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ResultError(f"{path}: not a capswarm-qp sweep manifest ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ResultError(f"{path}: not a capswarm-qp sweep manifest")
        return data

    def prepare(self, plan: Plan) -> None:
        """Create the folder and write the manifest of ``plan``.

        Raises:
            OptionError: the folder holds another sweep's results or cannot be created.
        """
        old = self.manifest() if self.out.exists() else None
        if old is not None and old.get("name") != plan.sweep.name:
            raise OptionError(f"--out {self.out}: holds the results of sweep "
                              f"{old.get('name')!r}, not {plan.sweep.name!r}; use another "
                              f"folder")
        try:
            self.rows_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OptionError(f"--out {self.out}: cannot create the folder "
                              f"({exc.strerror})") from None
        sw = plan.sweep
        manifest = {
            "format": FORMAT, "name": sw.name, "description": sw.description,
            "source": sw.source, "text": sw.text, "report": sw.report,
            "axes": [{"key": a.key, "values": list(a.values), "scale": a.scale,
                      "group": a.group, "log": a.log} for a in sw.axes],
            "replicates": sw.replicates, "expected": len(plan.runs),
            "runs": [spec.key for spec in plan.runs],
        }
        text = json.dumps(manifest, indent=1, default=str)
        write_atomic(self.out / MANIFEST, lambda fh: fh.write(text), binary=False)
        for stale in self.rows_dir.glob(".*.tmp"):  # left by a killed client
            if _TEMPORARY.fullmatch(stale.name):  # only the store's own
                stale.unlink(missing_ok=True)

    # ------------------------------------------------------------------ rows
    def write_rows(self, rows: list[dict[str, Any]], schema: pa.Schema) -> Path:
        """Write ``rows`` as one new part file (atomically)."""
        table = pa.Table.from_pylist(rows, schema=schema)
        self._seq += 1
        path = self.rows_dir / f"part-{time.time_ns()}-{os.getpid()}-{self._seq}.parquet"
        write_atomic(path, lambda fh: pq.write_table(table, fh))
        return path

    def parts(self) -> list[Path]:
        """The row files in ``rows/`` (``part-*.parquet``, ``all-*.parquet``), sorted.

        Raises:
            ResultError: a ``*.parquet`` entry the store did not write (not a regular
                file, or another name); nothing is read or removed.
        """
        if not self.rows_dir.is_dir():
            return []
        found = sorted(p for p in self.rows_dir.glob("*.parquet") if not p.name.startswith("."))
        for p in found:
            if not p.is_file():
                raise ResultError(_foreign(p, "not a regular file"))
            if not ROW_FILE.fullmatch(p.name):
                raise ResultError(_foreign(p, "its name is not one the store writes: "
                                              "part-*.parquet or all-*.parquet"))
        return found

    def read(self, files: list[Path] | None = None) -> pa.Table:
        """Every stored row, one per run key (ok before error, latest first).

        Raises:
            ResultError: an unreadable row file, or one that is not the store's (a name
                or a table the store does not write: :meth:`parts`, :func:`check_rows`).
        """
        tables = []
        for p in files if files is not None else self.parts():
            try:
                table = pq.read_table(p)
            except (OSError, pa.ArrowException) as exc:
                raise ResultError(f"{p}: unreadable row file ({exc})") from None
            check_rows(p, table)
            tables.append(table)
        if not tables:
            return pa.table({"run_key": pa.array([], pa.string())})
        table = pa.concat_tables(tables, promote_options="permissive")
        return dedupe(table)

    def completed_keys(self, include_errors: bool = True) -> set[str]:
        """Run keys already stored (with ``include_errors=False``: successful ones)."""
        table = self.read()
        if table.num_rows == 0:
            return set()
        keys = table.column("run_key").to_pylist()
        if include_errors:
            return set(keys)
        status = table.column("status").to_pylist()
        return {k for k, s in zip(keys, status, strict=True) if s == "ok"}

    def compact(self) -> Path | None:
        """Merge the part files into one (atomically), then remove the parts."""
        files = self.parts()
        if len(files) < 2:
            return None
        table = self.read(files)
        path = self.rows_dir / f"all-{time.time_ns()}.parquet"
        write_atomic(path, lambda fh: pq.write_table(table, fh))
        for p in files:
            p.unlink(missing_ok=True)
        return path

    # ------------------------------------------------------------------ trajectories
    def write_trajectory(self, key: str, arrays: dict[str, NDArray[Any]]) -> Path:
        """Write a decimated trajectory to ``trajectories/KEY.npz`` (atomically)."""
        self.traj_dir.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        data: dict[str, Any] = dict(arrays)
        np.savez_compressed(buf, **data)
        path = self.traj_dir / f"{key}.npz"
        write_atomic(path, lambda fh: fh.write(buf.getvalue()))
        return path


def _foreign(path: Path, why: str) -> str:
    return (f"{path}: not a row file of this sweep ({why}); the store reads and merges "
            f"every *.parquet file in {path.parent}: move it elsewhere")


def check_rows(path: Path, table: pa.Table) -> None:
    """Refuse a table that the store did not write: one without the row columns
    ``run_key``, ``index``, ``status``, ``error``, ``finished_at`` (of the store's
    types), or with a row without a run key.

    Raises:
        ResultError: naming ``path`` and the column at fault.
    """
    for name, (kind, test) in _ROW_COLUMNS.items():
        if name not in table.column_names:
            raise ResultError(_foreign(path, f"no {name} column"))
        typ = table.schema.field(name).type
        if not test(typ):
            raise ResultError(_foreign(path, f"column {name} is {typ}, expected {kind}"))
    if table.column("run_key").null_count:
        raise ResultError(_foreign(path, "rows without a run_key"))


def dedupe(table: pa.Table) -> pa.Table:
    """One row per ``run_key``: a successful row before an error row, then the latest."""
    if table.num_rows == 0:
        return table
    failed = np.array([s != "ok" for s in table.column("status").to_pylist()])
    finished = np.array([np.nan if v is None else v
                         for v in table.column("finished_at").to_pylist()], dtype=float)
    keys = np.array(table.column("run_key").to_pylist(), dtype=str)
    order = np.lexsort((-np.nan_to_num(finished, nan=-np.inf), failed, keys))
    keys = keys[order]
    first = np.ones(len(keys), dtype=bool)
    first[1:] = keys[1:] != keys[:-1]
    return table.take(pa.array(order[first])).sort_by("index")
