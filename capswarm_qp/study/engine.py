"""Running a sweep on Dask: the cluster, chunked submission, collection as completed.

Without a scheduler address an embedded ``dask.distributed.LocalCluster`` runs one
single-threaded worker process per core (the nanny pins BLAS to one thread, and
:func:`~capswarm_qp.study.runner.run_chunk` pins it again, for workers started by hand);
with one, the sweep goes to an existing cluster (``dask scheduler`` + ``dask worker``).
Chunks of runs (:mod:`~capswarm_qp.study.chunks`: by default same-shape pinv runs in
batched chunks, every other run alone) are submitted a window at a time and collected
with ``as_completed``;
each completed chunk's rows are written at once (:class:`~capswarm_qp.study.store.SweepStore`).
A worker that dies is replaced by Dask and its chunk recomputed elsewhere; a chunk that
kills its workers every time becomes error rows.
"""

from __future__ import annotations

import importlib.util
import itertools
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dask
from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from ..errors import CapswarmError, OptionError
from ..interrupts import signal_name
from .chunks import plan_chunks
from .runner import RunOutput, RunSpec, SimulateFn, run_chunk, warm_up
from .store import SweepStore, row_schema
from .sweepfile import Plan, Sweep, expand, load_sweep


@dataclass
class SweepSummary:
    """What a call of :func:`run_sweep` did.

    Attributes:
        name / out: The sweep and its results folder.
        total: Runs of the sweep; skipped: already stored; ran: run now (errors
            included); errors: runs of this call that failed.
        interrupted: A stop signal (Ctrl-C, SIGTERM, SIGHUP) stopped the sweep (every
            completed row is stored); signum: which one (None: none).
        dashboard: The Dask dashboard address, or why there is none.
        wall_time: Seconds from the first submission to the last row [s].
        startup_time: Seconds to start or reach the cluster [s].
    """

    name: str
    out: Path
    total: int
    skipped: int
    ran: int = 0
    errors: int = 0
    interrupted: bool = False
    signum: int | None = None
    dashboard: str = ""
    wall_time: float = 0.0
    startup_time: float = 0.0
    duplicates: int = 0


class SweepInterrupted(CapswarmError):
    """A stop signal during a sweep (Ctrl-C, SIGTERM, SIGHUP: ``.signum``); ``.summary``
    says how far it got (rows so far are stored)."""

    def __init__(self, summary: SweepSummary) -> None:
        self.summary = summary
        self.signum = int(summary.signum if summary.signum is not None else signal.SIGINT)
        super().__init__(f"interrupted by {signal_name(self.signum)}: "
                         f"{summary.skipped + summary.ran} of {summary.total} runs stored "
                         f"in {summary.out}; rerun the same command to resume")


#: the sweep engine's logger (the command line shows its INFO records on stderr)
log = logging.getLogger(__name__)


def _say(verbose: bool, text: str) -> None:
    """Log a line of the sweep's plan: INFO when ``verbose``, else DEBUG."""
    log.log(logging.INFO if verbose else logging.DEBUG, text)


class LeaveCtrlCToTheClient(WorkerPlugin):
    """Workers of the embedded LocalCluster ignore SIGINT: Ctrl-C in a terminal reaches
    the whole process group, and the client stops the sweep and closes its cluster."""

    name = "capswarm-leave-ctrl-c-to-the-client"

    def setup(self, worker: Any) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


#: What a worker logs, with a traceback, when its heartbeat meets the scheduler closing.
HEARTBEAT_FAILURE = "Failed to communicate with scheduler during heartbeat."


def _not_a_heartbeat_failure(record: logging.LogRecord) -> bool:
    return record.getMessage() != HEARTBEAT_FAILURE


class QuietShutdown(WorkerPlugin):
    """Workers of the embedded LocalCluster drop the log of a heartbeat that fails
    (:data:`HEARTBEAT_FAILURE`): the scheduler runs in the client's process, so the
    heartbeat fails only while the client closes the cluster (at the end, after Ctrl-C or
    SIGTERM), and distributed would print its traceback beside the one-line message."""

    name = "capswarm-quiet-shutdown"

    def setup(self, worker: Any) -> None:
        logging.getLogger("distributed.worker").addFilter(_not_a_heartbeat_failure)


#: Dask settings of the embedded LocalCluster. Measured on 2 cores (40 runs of 0.14 s,
#: bench/sweep_throughput.md): the worker's statistical profiler (a stack sample every
#: 10 ms), its event-loop and system monitors and glibc's aggressive memory trimming
#: (``MALLOC_TRIM_THRESHOLD_=65536``) made each run take 12-20 % more CPU on a worker than
#: in a plain process. The profiler stays on with ``dashboard=True`` (it feeds the
#: dashboard's profile page).
LOCAL_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


def connect(scheduler: str | None, workers: int | None, timeout: float,
            dashboard: bool = False) -> tuple[Any, Any, str]:
    """A ``distributed.Client`` (and the LocalCluster it owns, or None) and the dashboard
    address (or why there is none). The LocalCluster runs a dashboard only when asked.

    Raises:
        OptionError: an unreachable or malformed scheduler address, bad worker count.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise OptionError(f"--workers must be an integer >= 1, got {workers!r}")
    has_bokeh = importlib.util.find_spec("bokeh") is not None
    if scheduler:
        if workers is not None:
            raise OptionError("--workers sizes the embedded LocalCluster; with --scheduler "
                              "start the workers with 'dask worker'")
        try:
            client = Client(scheduler, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise OptionError(f"--scheduler {scheduler}: cannot connect within {timeout:g} s "
                              f"({reason})") from None
        try:
            link = client.dashboard_link or "unavailable"
        except (KeyError, AttributeError):
            link = "unavailable (the scheduler runs no dashboard)"
        return client, None, link
    config = dict(LOCAL_CONFIG)
    if dashboard:
        config.pop("distributed.worker.profile.enabled")
    with dask.config.set(config):  # the nannies hand their config to the workers
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                               threads_per_worker=1, processes=True,
                               dashboard_address="127.0.0.1:0",  # HTTP: a free port
                               scheduler_kwargs={"dashboard": dashboard},
                               silence_logs=logging.ERROR)
    client = Client(cluster, set_as_default=False)
    client.register_plugin(LeaveCtrlCToTheClient())
    client.register_plugin(QuietShutdown())
    if not dashboard:
        link = "off (--dashboard starts it)"
    else:
        link = cluster.dashboard_link if has_bokeh else "unavailable (bokeh is not installed)"
    return client, cluster, link


def _warm(client: Any, spec: RunSpec, scheduler: str | None) -> None:
    """Run one step on every worker present (imports paid before the clock starts); a
    worker without this package fails here, with one line, before any run."""
    try:
        client.run(warm_up, spec)
    except Exception as exc:  # noqa: BLE001 - whatever the workers raise
        where = f"--scheduler {scheduler}" if scheduler else "LocalCluster"
        raise OptionError(f"{where}: the workers cannot run capswarm-qp "
                          f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None


def failed_outputs(chunk: Sequence[RunSpec], exc: BaseException) -> list[RunOutput]:
    """Error rows for a chunk whose task itself failed (e.g. it killed its workers)."""
    message = " ".join(str(exc).split()) or "no message"
    rows = []
    for spec in chunk:
        row: dict[str, Any] = {"run_key": spec.key, "index": spec.index, **spec.params,
                               "status": "error", "finished_at": time.time(),
                               "error": f"{type(exc).__name__}: {message}"}
        rows.append(RunOutput(row))
    return rows


def run_sweep(
    sweep: str | Path | Sweep | Plan,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    chunk_size: int | None = None,
    retry_errors: bool = False,
    dashboard: bool = False,
    simulate_fn: SimulateFn | None = None,
    connect_timeout: float = 10.0,
    progress: bool = True,
    verbose: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SweepSummary:
    """Run every run of a sweep not yet stored in ``out``; see :func:`capswarm_qp.sweep`."""
    from tqdm import tqdm

    plan = sweep if isinstance(sweep, Plan) else expand(
        sweep if isinstance(sweep, Sweep) else load_sweep(sweep))
    if chunk_size is not None and (isinstance(chunk_size, bool)
                                   or not isinstance(chunk_size, int) or chunk_size < 1):
        raise OptionError(f"--chunk-size must be an integer >= 1 or auto, got "
                          f"{chunk_size!r}")
    store = SweepStore(out)
    store.check_folder()  # a file in the way: one line, before any cluster starts
    old = store.manifest() if store.out.exists() else None
    if old is not None and old.get("name") != plan.sweep.name:
        store.prepare(plan)  # raises: another sweep's folder
    done = store.completed_keys(include_errors=not retry_errors)
    todo = [spec for spec in plan.runs if spec.key not in done]
    summary = SweepSummary(plan.sweep.name, store.out, len(plan.runs),
                           len(plan.runs) - len(todo), duplicates=plan.duplicates)
    if not todo:
        store.prepare(plan)
        _say(verbose, f"sweep {plan.sweep.name}: all {summary.total} runs already in "
                      f"{store.out}; nothing to run")
        return summary
    t0 = time.perf_counter()
    client = cluster = bar = None
    try:
        client, cluster, summary.dashboard = connect(scheduler, workers, connect_timeout,
                                                     dashboard)
        _warm(client, todo[0], scheduler)
        summary.startup_time = time.perf_counter() - t0
        store.prepare(plan)  # after the cluster is reached: a bad address writes nothing
        schema = row_schema(plan)
        threads = sum(client.nthreads().values()) or 1
        where = (f"cluster {scheduler}" if scheduler else f"LocalCluster of {threads} "
                 f"worker{'s' * (threads > 1)}")
        _say(verbose, f"sweep {plan.sweep.name}: {summary.total} runs, {summary.skipped} "
                      f"already in {store.out}, {len(todo)} to run on {where}; dashboard: "
                      f"{summary.dashboard}")
        bar = tqdm(total=summary.total, initial=summary.skipped, unit="run",
                   desc=plan.sweep.name, disable=not progress, dynamic_ncols=True,
                   smoothing=0.1)
        # runs of one shape share a chunk: one batched simulation (chunks.py)
        chunks = iter(plan_chunks(todo, threads, chunk_size, batchable=simulate_fn is None))
        specs: dict[str, list[RunSpec]] = {}

        def submit(chunk: list[RunSpec]) -> Any:
            key = f"capswarm-run-{chunk[0].key}-{len(chunk)}-{uuid.uuid4().hex[:8]}"
            specs[key] = chunk
            return client.submit(run_chunk, chunk, simulate_fn, key=key)

        window = max(4, 2 * threads)
        pending = as_completed([submit(c) for c in itertools.islice(chunks, window)],
                               loop=client.loop)
        t_start = time.perf_counter()
        for fut in pending:
            chunk = specs.pop(fut.key)
            try:
                outputs = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: error rows
                outputs = failed_outputs(chunk, exc)
            fut.release()
            nxt = next(chunks, None)
            if nxt is not None:
                pending.add(submit(nxt))
            _store(store, schema, outputs)
            summary.ran += len(outputs)
            summary.errors += sum(o.row["status"] != "ok" for o in outputs)
            bar.update(len(outputs))
            if on_row is not None:
                for o in outputs:
                    on_row(o.row)
        summary.wall_time = time.perf_counter() - t_start
        _store(store, schema, [], compact=True)
    except KeyboardInterrupt as exc:  # Interrupted (signals_as_interrupts) names its signal
        summary.interrupted = True
        summary.signum = int(getattr(exc, "signum", signal.SIGINT))
        raise SweepInterrupted(summary) from None
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return summary


def _store(store: SweepStore, schema: Any, outputs: list[RunOutput], compact: bool = False
           ) -> None:
    """Write the rows (and trajectories) of one completed chunk, or merge the parts."""
    try:
        if compact:
            store.compact()
            return
        for o in outputs:
            if o.trajectory is not None:
                store.write_trajectory(o.row["run_key"], o.trajectory)
        store.write_rows([o.row for o in outputs], schema)
    except OSError as exc:
        raise OptionError(f"--out {store.out}: cannot write the rows ({exc})") from None
