"""Command line: ``capswarm run SCENARIO`` and ``capswarm check SCENARIO``.

Bad input prints one line naming the file and the key, and exits with code 2 (no
traceback). A run stopped by Ctrl-C, SIGTERM or SIGHUP saves the partial result (a second
signal while it is written is held back) and exits with 128 + the signal number (130, 143,
129).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..atomic import probe_folder
from ..backends import BACKENDS
from ..backends.qp.formulations import FORMULATIONS
from ..errors import CapswarmError, OptionError, one_line
from ..interrupts import deferred_signals, exit_code, signal_name, signals_as_interrupts
from ..scenario.loader import load_scenario
from ..scenario.names import default_folder
from ..sim.plants import plant_names
from ..sim.result import Result

EXIT_INPUT = 2
EXIT_INTERRUPTED = 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="capswarm", description="Capability-driven swarm control.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario, print a summary, write results")
    run.add_argument("scenario", help="scenario TOML file")
    run.add_argument("--backend", default="pinv", choices=list(BACKENDS), help="default: pinv")
    run.add_argument("--solver", default=None,
                     help="qp backend: dual-newton (default, clarabel behind it), clarabel, "
                          "cvxpy, or a qpsolvers solver "
                          "(osqp, daqp, ...); see 'capswarm solvers'")
    run.add_argument("--formulation", default=None, choices=list(FORMULATIONS),
                     help="qp backend: default strict")
    run.add_argument("--no-distance-constraints", action="store_true",
                     help="qp backend: leave out the distance rows")
    run.add_argument("--out", default=None,
                     help="output folder (default: runs/<scenario name>)")
    run.add_argument("--duration", type=float, default=None, help="override [sim].duration [s]")
    run.add_argument("--dt", type=float, default=None, help="override [sim].dt [s]")
    run.add_argument("--no-figures", action="store_true", help="do not write the figures")
    run.add_argument("--shadows", default="auto", choices=("auto", "on", "off"),
                     help="draw the shadow edges in the figures (auto: when there are at "
                     "most 80)")
    run.add_argument("--animate", nargs="?", const="animation.gif", default=None,
                     metavar="FILE", help="also write an animation (.gif, or .mp4 with "
                     "ffmpeg); a bare name goes into the output folder (default: "
                     "animation.gif)")
    run.add_argument("--plant", default=None, choices=plant_names(),
                     help="unit dynamics (default: the scenario's [dynamics] model); "
                          "crazyflow needs the 'quadrotor' extra")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sub.add_parser("solvers", help="list the solvers usable with --backend qp")
    sub.add_parser("settings", help="print every setting: default, unit, bounds, meaning")
    b = sub.add_parser("bench", help="benchmark backends and solvers across swarm sizes")
    b.add_argument("--sizes", default="4x2,20x4,100x10,500x20,1000x50",
                   help="comma-separated NxM (units x objectives)")
    b.add_argument("--backends", default="pinv,qp", help="comma-separated: pinv, qp")
    b.add_argument("--solvers", default=None,
                   help="comma-separated qp solvers (see 'capswarm solvers'; default: "
                        "dual-newton; not with --batch)")
    b.add_argument("--formulations", default=None,
                   help="comma-separated: strict, weighted (default: strict; not with "
                        "--batch)")
    b.add_argument("--steps", type=int, default=50, help="measured steps per run")
    b.add_argument("--warmup", type=int, default=None,
                   help="warm-up steps, not measured (default: 5; not with --batch)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--no-gap", action="store_true",
                   help="skip the pinv optimality gap (one exact solve per pinv step)")
    b.add_argument("--out", default="bench", help="output folder (default: bench)")
    b.add_argument("--steady-after", type=float, default=None,
                   help="seconds of closed loop before the steady window (default: 1; "
                        "0: none; not with --batch)")
    b.add_argument("--scenarios", default="", help="comma-separated scenario files to run "
                   "instead of the random scenarios of --sizes")
    b.add_argument("--batch", default=None, metavar="B1,B2,...",
                   help="batched stepping instead: cost per run-step of simulate_batch "
                        "(each of --backends) for these batch sizes, e.g. "
                        "1,4,16,64,256,1024")
    b.add_argument("--law", default=None, choices=("smooth", "paper"),
                   help="with --batch: the controller law (default: the scenarios')")
    b.add_argument("--max-iterations", type=int, default=None,
                   help="with --batch: cap of the speed correction (default: the "
                        "scenarios')")
    b.add_argument("--no-progress", action="store_true")
    chk = sub.add_parser("check", help="validate a scenario file and print what it holds")
    chk.add_argument("scenario", help="scenario TOML file")
    from ..study.cli import add_parsers

    add_parsers(sub)  # sweep, sweep-report
    return p


def _error(message: str) -> int:
    print(f"capswarm: error: {one_line(message)}", file=sys.stderr)
    return EXIT_INPUT


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: object = None, line: str | None = None) -> None:
    print(f"capswarm: warning: {one_line(str(message))}", file=sys.stderr)


def _output_folder(path: Path, flag: str) -> Path:
    """Create ``path`` and prove it writable before any work is done.

    Raises:
        OptionError: naming ``flag`` and the reason.
    """
    try:
        probe_folder(path)
    except OSError as exc:
        raise OptionError(f"{flag} {path}: cannot write there ({exc.strerror or exc})"
                          ) from None
    return path


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    warnings.showwarning = _show_warning  # one line, no source location
    # the library's INFO records, one line each on stderr, while this command runs
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("capswarm: %(message)s"))
    logger = logging.getLogger("capswarm_qp")
    logger.addHandler(handler)
    level, propagate = logger.level, logger.propagate
    logger.propagate = False  # shown once, not again by an application's root handlers
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        with signals_as_interrupts():  # SIGTERM/SIGHUP unwind like Ctrl-C: no litter
            return _dispatch(args)
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"capswarm: interrupted by {signal_name(signum)}", file=sys.stderr)
        return exit_code(signum)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def _dispatch(args: argparse.Namespace) -> int:
    try:
        if args.command == "check":
            return _check(args)
        if args.command == "bench":
            return _bench(args)
        if args.command in ("sweep", "sweep-report"):
            from ..study.cli import main as study_main

            return study_main(args)
        if args.command == "settings":
            from ..settings import FILE_GROUPS, QPOptions, markdown_table

            print("Scenario files:\n\n" + markdown_table(FILE_GROUPS)
                  + "\nRun options of the qp backend:\n\n" + markdown_table((QPOptions,)))
            return 0
        if args.command == "solvers":
            from ..backends.qp.solvers import available_solvers

            print("\n".join(available_solvers()))
            return 0
        return _run(args)
    except CapswarmError as exc:
        return _error(str(exc))
    except MemoryError:
        return _error("out of memory (use a shorter run, a larger dt or fewer units)")
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. head)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


def _check(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    print(f"{args.scenario}: ok: {sc.name}: {sc.n_units} units, {sc.n_objectives} objectives, "
          f"{sc.obstacles.count} obstacles ({sc.obstacles.describe()}), dt {sc.dt} s, "
          f"duration {sc.duration} s")
    if sc.modalities is not None:
        mdl = sc.modalities.model
        carried = ", ".join(f"{name} ({int(mdl.carries[mu].sum())} units)"
                            for mu, name in enumerate(sc.modalities.names))
        print(f"  modalities: {carried}; {mdl.n_pairs} asked (objective, modality) pairs")
    return 0


def _bench(args: argparse.Namespace) -> int:
    """``capswarm bench``: every argument is checked (sizes, counts, memory, names, files)
    before anything is written or run."""
    from tqdm import tqdm

    from .bench import markdown_table, run_bench, steady_seconds, write_outputs
    from .bench_args import check_bench, parse_sizes

    sizes = parse_sizes(args.sizes)
    if args.batch is not None:
        return _bench_batch(args, sizes)
    for flag, value in (("--law", args.law), ("--max-iterations", args.max_iterations)):
        if value is not None:
            raise OptionError(f"{flag}: only with --batch")
    backends = [b for b in args.backends.split(",") if b]
    solvers = [s for s in ("dual-newton" if args.solvers is None else args.solvers
                           ).split(",") if s]
    forms = [f for f in ("strict" if args.formulations is None else args.formulations
                         ).split(",") if f]
    warmup = 5 if args.warmup is None else args.warmup
    given = ([load_scenario(f) for f in args.scenarios.split(",") if f]
             if args.scenarios else None)  # bad files fail before anything runs
    check_bench(sizes, backends, solvers, forms, args.steps, warmup, args.seed,
                given or None)
    steady_after = steady_seconds(1.0 if args.steady_after is None else args.steady_after)
    if given:
        sizes = [(sc.n_units, sc.n_objectives) for sc in given]
    out = _output_folder(Path(args.out), "--out")  # before the benchmark, not after it
    n_cfg = len(sizes) * (("pinv" in backends) + ("qp" in backends) * len(solvers) * len(forms))
    bar = tqdm(total=n_cfg, disable=args.no_progress, unit="run", leave=False)

    def progress(label: str) -> None:
        bar.set_description(label)
        bar.update(1)

    try:
        results = run_bench(sizes, backends, solvers, forms, args.steps, warmup,
                            args.seed, gap=not args.no_gap, progress=progress,
                            scenarios=given or None, steady_after=steady_after)
    finally:
        bar.close()
    paths = write_outputs(results, out)
    print(markdown_table(results))
    print("written: " + ", ".join(str(p) for p in paths))
    return 0


def _bench_batch(args: argparse.Namespace, sizes: list[tuple[int, int]]) -> int:
    from ..values import count
    from .bench_batch import (
        batch_markdown,
        check_batch_bench,
        parse_batches,
        run_batch_bench,
        write_batch_outputs,
    )

    batches = parse_batches(args.batch)
    if args.scenarios:
        raise OptionError("--scenarios: not with --batch (the batches are random "
                          "scenarios of --sizes)")
    for flag, value in (("--solvers", args.solvers), ("--formulations", args.formulations),
                        ("--warmup", args.warmup), ("--no-gap", args.no_gap or None),
                        ("--steady-after", args.steady_after)):
        if value is not None:
            raise OptionError(f"{flag}: not with --batch (the batched benchmark times "
                              "whole runs of simulate_batch, best of its repeats, with "
                              "each backend's default options)")
    options: dict[str, object] = {}
    if args.law is not None:
        options["law"] = args.law
    if args.max_iterations is not None:
        options["max_iterations"] = count(args.max_iterations, "--max-iterations", 0)
    backends = [b for b in args.backends.split(",") if b]
    check_batch_bench(sizes, batches, args.steps, args.seed, options=options,
                      backends=backends)
    out = _output_folder(Path(args.out), "--out")
    results = run_batch_bench(sizes, batches, args.steps, args.seed, options=options,
                              progress=None if args.no_progress else print,
                              backends=backends)
    paths = write_batch_outputs(results, out)
    print(batch_markdown(results))
    print("written: " + ", ".join(str(p) for p in paths))
    return 0


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..sim.simulate import SimulationInterrupted, run_length, simulate
    from .plots import save_figures
    from .report import format_summary, summarize

    sc = load_scenario(args.scenario)
    options: dict[str, Any] = {}
    qp_flags = {"solver": args.solver, "formulation": args.formulation}
    if args.no_distance_constraints:
        qp_flags["distance_constraints"] = False
    given = {k: v for k, v in qp_flags.items() if v is not None}
    if given and args.backend != "qp":
        raise OptionError(f"--{'/--'.join(k.replace('_', '-') for k in given)} "
                          f"need --backend qp")
    options.update(given)
    from ..sim.controller import Controller
    from ..sim.plants import plant_model

    # bad options, run lengths and sizes, and a dt or plant with which the distance rows
    # cannot hold fail before anything is written
    dt, _, _ = run_length(sc, args.duration, args.dt)
    Controller(sc, args.backend, dt=dt, plant=plant_model(args.plant, sc, dt), **options)
    out = _output_folder(Path(args.out) if args.out else default_folder(sc.name), "--out")
    movie = _animation_target(args.animate, out)
    bar = tqdm(total=1, disable=args.no_progress, unit="step", desc=sc.name, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        result = simulate(sc, args.backend, duration=args.duration, dt=args.dt,
                          progress=progress, plant=args.plant, **options)
    except SimulationInterrupted as exc:
        # saved first: closing the bar can fail on a closed terminal (SIGHUP); a second
        # Ctrl-C during the save is held back
        _save(exc.result, out)
        what = "result" if exc.result.meta.get("complete") else "partial result"
        _quietly(bar.close)
        _quietly(print, f"capswarm: interrupted by {signal_name(exc.signum)} at t = "
                 f"{exc.result.t[-1]:.3f} s; {what} ({exc.result.n_steps} steps) saved to "
                 f"{out}", file=sys.stderr)
        return exit_code(exc.signum)
    finally:
        _quietly(bar.close)
    late = _save(result, out)
    if late is not None:
        print(f"capswarm: interrupted by {signal_name(late)}; result saved to {out}, "
              f"figures not written", file=sys.stderr)
        return exit_code(late)
    try:
        shadows = {"auto": None, "on": True, "off": False}[args.shadows]
        figures = [] if args.no_figures else save_figures(result, sc, out, shadows=shadows)
        if movie is not None:
            figures.append(result.animate(movie, sc))
    except OSError as exc:
        raise OptionError(f"--out {out}: cannot write the figures ({exc.strerror})") from None
    print(f"{sc.name}: {result.n_steps} steps of {result.meta['dt']} s with backend "
          f"{args.backend} on plant {result.meta['plant']}")
    print(format_summary(summarize(result, sc)))
    print(f"\nresult written to {out}/ (result.npz, meta.json"
          + (", " + ", ".join(str(p.relative_to(out)) if p.parent == out else str(p)
                              for p in figures) if figures else "") + ")")
    return 0


def _animation_target(value: str | None, out: Path) -> Path | None:
    """Where ``--animate`` writes (checked before the run): a bare name in ``out``."""
    if value is None:
        return None
    from .animation import check_target

    path = Path(value)
    path = out / path if path.parent == Path(".") else path
    check_target(path)
    if path.parent != out:
        _output_folder(path.parent, "--animate")
    return path


def _quietly(call: Any, *args: Any, **kwargs: Any) -> None:
    """Call ``call``, ignoring an OS error (output to a terminal that was closed: SIGHUP)."""
    try:
        call(*args, **kwargs)
    except OSError:
        pass


def _save(result: Result, out: Path) -> int | None:
    """Save ``result`` with stop signals held back; the signal that arrived meanwhile."""
    with deferred_signals() as late:
        try:
            result.save(out)
        except OSError as exc:
            raise OptionError(f"--out {out}: cannot write the result ({exc.strerror})"
                              ) from None
    return late.signum


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
