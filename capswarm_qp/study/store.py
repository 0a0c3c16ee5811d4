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
"""

from __future__ import annotations

import io
import json
import os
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
        if not self.rows_dir.exists():
            return []
        return sorted(p for p in self.rows_dir.glob("*.parquet") if not p.name.startswith("."))

    def read(self, files: list[Path] | None = None) -> pa.Table:
        """Every stored row, one per run key (ok before error, latest first)."""
        tables = []
        for p in files if files is not None else self.parts():
            try:
                tables.append(pq.read_table(p))
            except (OSError, pa.ArrowException) as exc:
                raise ResultError(f"{p}: unreadable row file ({exc})") from None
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
