"""One run -> one metrics row: :func:`run_chunk` is what a Dask worker executes.

Pure and picklable: a :class:`RunSpec` carries everything a run needs (the validated
scenario document, backend, options, duration and time step), so a worker needs nothing
of the client but the installed package. The worker-side unit of work is a *list* of
specs: the runs of a chunk that share backend, options, duration and time step go
through :func:`capswarm_qp.simulate_batch` together (which steps the runs of one shape
as one batch and the others one by one; rows equal those of single runs, with the
group's wall and CPU time shared evenly); with a custom ``simulate_fn`` each spec is one
call. A run that raises becomes a row with ``status = "error"`` and the message; it never
loses the chunk (a group whose batched run raises is rerun spec by spec).
"""

from __future__ import annotations

import json
import os
import socket
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from ..scenario.loader import scenario_from_dict
from ..sim.simulate import simulate
from .metrics import METRICS, run_metrics

#: ``simulate(scenario, backend, duration=..., dt=..., **options) -> Result``.
SimulateFn = Callable[..., Any]


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs; ``key`` identifies it across sweeps and reruns.

    Attributes:
        key: Hash of the validated document, backend, options, duration, dt, replicate.
        index: Position in the sweep's expansion.
        replicate: Replicate number (0 ...).
        params: The row's parameter columns (axis keys and effective run options).
        document: The scenario document (loader schema), already validated.
        backend / options: As for :func:`capswarm_qp.simulate`.
        duration / dt: Run length and time step [s].
        trajectory_every: Keep every N-th sample of the trajectory (0: none).
        source: The sweep file and the run's axis values (for messages).
    """

    key: str
    index: int
    replicate: int
    params: dict[str, Any]
    document: dict[str, Any]
    backend: str
    options: dict[str, Any] = field(default_factory=dict)
    duration: float = 1.0
    dt: float = 0.01
    trajectory_every: int = 0
    source: str = "<sweep>"


@dataclass
class RunOutput:
    """A row (``row``) and, when asked for, the decimated trajectory arrays."""

    row: dict[str, Any]
    trajectory: dict[str, NDArray[Any]] | None = None


def _version() -> str:
    try:
        return metadata.version("capswarm-qp")
    except metadata.PackageNotFoundError:  # pragma: no cover - always installed
        return "unknown"


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"


def decimate(result: Any, every: int) -> dict[str, NDArray[Any]]:
    """Every ``every``-th sample of t, positions, coverage, desired (the last always),
    and the velocities commanded at those samples."""
    T1 = result.t.shape[0]
    idx = np.unique(np.append(np.arange(0, T1, every), T1 - 1))
    vidx = idx[idx < result.velocities.shape[0]]
    return {"t": result.t[idx], "positions": result.positions[idx],
            "coverage": result.coverage[idx], "desired": result.desired[idx],
            "velocity_t": result.t[vidx], "velocities": result.velocities[vidx]}


def run_one(spec: RunSpec, simulate_fn: SimulateFn | None = None) -> RunOutput:
    """Run one spec and measure it; any exception becomes an error row."""
    started = time.time()
    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"run_key": spec.key, "index": spec.index, **spec.params,
                           "status": "ok", "error": None, "warnings": None}
    traj = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sc = scenario_from_dict(dict(spec.document), source=spec.source)
            result = (simulate_fn or simulate)(sc, spec.backend, duration=spec.duration,
                                               dt=spec.dt, **spec.options)
            row.update(run_metrics(result, sc))
            if spec.trajectory_every:
                traj = decimate(result, spec.trajectory_every)
        notes = sorted({str(w.message) for w in caught})
        row["warnings"] = "; ".join(notes) if notes else None
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never a lost sweep
        last = traceback.extract_tb(exc.__traceback__)[-1:] or None
        where = f" (at {os.path.basename(last[0].filename)}:{last[0].lineno})" if last else ""
        message = " ".join(str(exc).split()) or "no message"
        row.update({name: None for name in METRICS})
        row.update(status="error", error=f"{type(exc).__name__}: {message}{where}")
    row.update(wall_time=time.perf_counter() - t0, cpu_time=time.process_time() - c0,
               host=socket.gethostname(),
               worker=_worker_address(), pid=os.getpid(), version=_version(),
               started_at=started, finished_at=time.time())
    return RunOutput(row, traj)


def warm_up(spec: RunSpec) -> str:
    """Import what a run needs and run one step of ``spec`` (the first run of a fresh
    worker process would otherwise pay its imports); returns the library version."""
    with threadpool_limits(limits=1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        simulate(scenario_from_dict(dict(spec.document)), spec.backend, duration=spec.dt,
                 dt=spec.dt, **spec.options)
    return _version()


def run_chunk(specs: Sequence[RunSpec], simulate_fn: SimulateFn | None = None
              ) -> list[RunOutput]:
    """Run a chunk of specs on one core (BLAS pinned to one thread); outputs in order.
    Without ``simulate_fn``, the specs that can share a :func:`simulate_batch` call do."""
    with threadpool_limits(limits=1):
        if simulate_fn is not None or len(specs) < 2:
            return [run_one(spec, simulate_fn) for spec in specs]
        groups: dict[str, list[int]] = {}
        for i, spec in enumerate(specs):
            groups.setdefault(group_key(spec), []).append(i)
        out: list[RunOutput | None] = [None] * len(specs)
        for members in groups.values():
            for i, o in zip(members, run_group([specs[i] for i in members]), strict=True):
                out[i] = o
        return [o for o in out if o is not None]


def group_key(spec: RunSpec) -> str:
    return json.dumps([spec.backend, spec.options, spec.duration, spec.dt], sort_keys=True,
                      default=str)


def shape_order(spec: RunSpec) -> tuple[str, int, int, int]:
    """A sort key that puts runs of one batchable shape next to each other (the engine
    chunks the runs in this order when chunks hold several runs)."""
    doc = spec.document
    return (group_key(spec), len(doc.get("units", ())), len(doc.get("objectives", ())),
            len(doc.get("obstacles", ())))


def run_group(specs: Sequence[RunSpec]) -> list[RunOutput]:
    """Specs of one backend, options, duration and dt through one
    :func:`simulate_batch` call (spec by spec when it raises, or when only one loads)."""
    from ..sim.batch import simulate_batch

    started = time.time()
    t0, c0 = time.perf_counter(), time.process_time()
    loaded, notes = [], []
    for spec in specs:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                loaded.append(scenario_from_dict(dict(spec.document), source=spec.source))
            except Exception:  # noqa: BLE001 - the spec-by-spec rerun reports it
                return [run_one(s) for s in specs]
        notes.append({str(w.message) for w in caught})
    first = specs[0]
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            results = simulate_batch(loaded, first.backend, duration=first.duration,
                                     dt=first.dt, **first.options)
            rows = [run_metrics(r, sc) for r, sc in zip(results, loaded, strict=True)]
    except Exception:  # noqa: BLE001 - every spec gets its own row, or its own error
        return [run_one(s) for s in specs]
    shared = {str(w.message) for w in caught}
    wall = (time.perf_counter() - t0) / len(specs)
    cpu = (time.process_time() - c0) / len(specs)
    outputs = []
    for spec, metrics, result, note in zip(specs, rows, results, notes, strict=True):
        row: dict[str, Any] = {"run_key": spec.key, "index": spec.index, **spec.params,
                               "status": "ok", "error": None, "warnings": None}
        row.update(metrics)
        everything = sorted(note | shared)
        row["warnings"] = "; ".join(everything) if everything else None
        row.update(wall_time=wall, cpu_time=cpu, host=socket.gethostname(),
                   worker=_worker_address(), pid=os.getpid(), version=_version(),
                   started_at=started, finished_at=time.time())
        traj = decimate(result, spec.trajectory_every) if spec.trajectory_every else None
        outputs.append(RunOutput(row, traj))
    return outputs
