"""Command line of the studies: ``capswarm sweep`` and ``capswarm sweep-report``.

:func:`add_parsers` adds the two subcommands to the main parser; :func:`main` runs one.
Bad input raises a :class:`~capswarm_qp.errors.CapswarmError`, which the main command
line prints as one line and exits 2 with; a stop signal exits 128 + its number (Ctrl-C
130, SIGTERM 143, SIGHUP 129) with every completed row stored.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from ..interrupts import exit_code
from ..scenario.names import default_folder

#: Schemes of Dask's communication layers that --scheduler may name.
SCHEMES = ("tcp", "tls", "ws", "wss", "inproc", "ucx")
#: LocalCluster workers per core, at most (more processes only compete for the cores).
WORKERS_PER_CORE = 4


def _scheduler(text: str) -> str:
    """``SCHEME://HOST:PORT`` (or ``HOST:PORT``, Dask's tcp) with a known scheme."""
    url = urlsplit(text if "://" in text else f"tcp://{text}")
    try:
        port = url.port
    except ValueError:
        port = None
    if url.scheme not in SCHEMES or not url.hostname or (port is None
                                                          and url.scheme != "inproc"):
        raise argparse.ArgumentTypeError(
            f"expected SCHEME://HOST:PORT with SCHEME one of {', '.join(SCHEMES)}, got "
            f"{text!r}")
    return text


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or not 0.0 < value <= 3600.0:
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 3600], got {text!r}")
    return value


def _workers(text: str) -> int:
    top = WORKERS_PER_CORE * (os.cpu_count() or 1)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= top:
        raise argparse.ArgumentTypeError(
            f"expected an integer from 1 to {top} ({WORKERS_PER_CORE} per core of this "
            f"machine), got {text!r}")
    return value


def _chunk_size(text: str) -> int | None:
    if text.strip().lower() == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1 or auto, got {text!r}")
    return value


def add_parsers(sub: Any) -> None:
    """Add ``sweep`` and ``sweep-report`` to the subparsers ``sub``."""
    s = sub.add_parser("sweep", help="run a parameter study (sweep file) on Dask")
    s.add_argument("sweep", help="sweep TOML file (see sweeps/README.md)")
    s.add_argument("--out", default=None, help="results folder (default: runs/<sweep name>)")
    s.add_argument("--scheduler", type=_scheduler, default=None,
                   help="address of a running 'dask scheduler' (tcp://HOST:8786); default: "
                        "an embedded LocalCluster")
    s.add_argument("--workers", type=_workers, default=None,
                   help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--chunk-size", type=_chunk_size, default=None, metavar="N|auto",
                   help="runs per Dask task; runs of one shape in a task are stepped as "
                        "one batch (simulate_batch). Default auto: runs that can be "
                        "batched (pinv runs of one shape; qp runs with the default strict "
                        "dual-newton) go in chunks of about runs / "
                        "(4 x workers), at most 32; every other run is a task of its own")
    s.add_argument("--dashboard", action="store_true",
                   help="start the LocalCluster's Dask dashboard (needs bokeh) and the "
                        "workers' profiler (off by default: they cost the runs CPU)")
    s.add_argument("--dry-run", action="store_true", help="list the runs, run nothing")
    s.add_argument("--retry-errors", action="store_true",
                   help="run again the runs stored with an error")
    s.add_argument("--connect-timeout", type=_timeout, default=10.0,
                   help="seconds to reach --scheduler (default 10)")
    s.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    r = sub.add_parser("sweep-report", help="figures and a markdown summary of a sweep")
    r.add_argument("results", help="results folder of 'capswarm sweep'")
    r.add_argument("--out", default=None, help="report folder (default: RESULTS/report)")
    r.add_argument("--metric", default=None, help="metric column (default: [report].metric "
                                                  "of the sweep, else settling_time_max)")
    r.add_argument("--x", default=None, help="axis of the line figure")
    r.add_argument("--heatmap", default=None, help="two axes, comma-separated")


def main(args: argparse.Namespace) -> int:
    if args.command == "sweep-report":
        from .report import write_report

        heat = tuple(args.heatmap.split(",")) if args.heatmap else None
        written = write_report(args.results, args.out, metric=args.metric, x=args.x,
                               heatmap=heat)
        print("written: " + ", ".join(str(p) for p in written))
        return 0
    from .sweepfile import expand, load_sweep

    plan = expand(load_sweep(args.sweep))
    for text, count in plan.warnings.items():
        print(f"capswarm: warning: {count} run{'s' * (count > 1)}: {text}", file=sys.stderr)
    if args.dry_run:
        print(f"{plan.sweep.name}: {len(plan.runs)} runs"
              + (f" ({plan.duplicates} identical combinations kept once)"
                 if plan.duplicates else ""))
        for spec in plan.runs:
            params = ", ".join(f"{k} = {v!r}" for k, v in spec.params.items()
                               if v is not None)
            print(f"{spec.index:>6d}  {spec.key}  {params}")
        return 0
    from .engine import SweepInterrupted, run_sweep

    out = Path(args.out) if args.out else default_folder(plan.sweep.name)  # in runs/
    try:
        s = run_sweep(plan, out, scheduler=args.scheduler, workers=args.workers,
                      chunk_size=args.chunk_size, retry_errors=args.retry_errors,
                      dashboard=args.dashboard,
                      connect_timeout=args.connect_timeout, progress=not args.no_progress)
    except SweepInterrupted as exc:
        print(f"capswarm: {exc}", file=sys.stderr)
        return exit_code(exc.signum)
    print(f"{s.name}: {s.total} runs: {s.skipped} already stored, {s.ran} run now "
          f"({s.errors} failed) in {s.wall_time:.1f} s; rows in {s.out}/rows"
          + (f"; report: capswarm sweep-report {s.out}" if s.ran or s.skipped else ""))
    return 0
