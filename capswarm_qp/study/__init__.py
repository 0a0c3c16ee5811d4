"""Parameter studies: sweep files, their expansion, the Dask engine, results and reports.

``sweepfile`` parses and expands sweep files (``sweeps/README.md``) into validated
:class:`~capswarm_qp.study.runner.RunSpec` objects; ``runner`` turns specs into metrics rows
(what a Dask worker executes); ``engine`` runs them on a ``dask.distributed`` cluster;
``store`` keeps the Parquet rows; ``report`` draws the figures and the summary. Dask and
pyarrow are imported only when a sweep runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .axes import SweepError
from .sweepfile import Plan, Sweep, expand, load_sweep

if TYPE_CHECKING:
    from .engine import SweepSummary


def sweep(sweep: str | Path | Sweep | Plan, out: str | Path, *, scheduler: str | None = None,
          workers: int | None = None, chunk_size: int | None = None,
          retry_errors: bool = False, dashboard: bool = False,
          progress: bool = True, **kwargs: Any) -> SweepSummary:
    """Run a parameter study on Dask and store one metrics row per run under ``out``.

    Args:
        sweep: A sweep file (``sweeps/README.md``), a parsed :class:`Sweep` or an expanded
            :class:`Plan`.
        out: Results folder (``rows/*.parquet``, ``sweep.json``, ``trajectories/``).
            Runs already stored there are skipped (a rerun resumes).
        scheduler: Address of a running ``dask scheduler`` (``tcp://host:8786``); None
            starts an embedded ``LocalCluster`` of ``workers`` single-threaded processes
            (default: one per core).
        chunk_size: Runs per Dask task; the runs of one shape in a task are stepped as
            one batch (:func:`capswarm_qp.simulate_batch`). None (default): the runs
            that can be batched are grouped by shape into chunks of about
            runs / (4 x workers), at most 32; every other run is a task of its own
            (:mod:`capswarm_qp.study.chunks`).
        dashboard: Start the LocalCluster's Dask dashboard (and the workers' profiler).
        retry_errors: Run again the runs stored with an error.
        progress: Show a progress bar (runs, rate, ETA).
        **kwargs: ``connect_timeout`` [s], ``verbose`` (the plan's lines at INFO on the
            ``capswarm_qp`` logger, else DEBUG), ``on_row`` (called with each
            row as it is stored), ``simulate_fn`` (replaces :func:`capswarm_qp.simulate`;
            must be importable on the workers).

    Returns:
        A :class:`~capswarm_qp.study.engine.SweepSummary`.

    Raises:
        SweepError: a bad sweep file (before any run starts).
        OptionError: an unreachable scheduler, an unusable ``out``.
        SweepInterrupted: Ctrl-C (rows of completed runs are stored; rerun to resume).
    """
    from .engine import run_sweep

    return run_sweep(sweep, out, scheduler=scheduler, workers=workers, chunk_size=chunk_size,
                     retry_errors=retry_errors, dashboard=dashboard, progress=progress, **kwargs)


def read_rows(out: str | Path) -> Any:
    """The stored rows of a results folder as a ``pyarrow.Table`` (one per run key)."""
    from .store import SweepStore

    return SweepStore(out).read()


__all__ = ["Plan", "Sweep", "SweepError", "expand", "load_sweep", "read_rows", "sweep"]
