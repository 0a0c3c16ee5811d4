"""Sweep files (TOML, ``sweeps/README.md``): parse, expand into runs, validate every run.

A sweep is a base scenario (a scenario file relative to the sweep file, or an inline
``[scenario]`` document, e.g. with ``[scenario.generate]``), axes over key paths of the
scenario document or run options, fixed run options (``[run]``) and replicates.
:func:`expand` turns it into :class:`~capswarm_qp.study.runner.RunSpec` objects, each
validated by the scenario loader and the controller before any run starts, once the run
count (:func:`run_count`, at most :data:`~capswarm_qp.study.axes.MAX_RUNS`) is known to
fit; an error names the sweep file and the axis.
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import CapswarmError, OptionError, ScenarioError
from ..scenario.loader import load_scenario, scenario_from_dict
from ..scenario.names import name_problem, safe_name
from ..settings import QPOptions
from ..sim.controller import Controller
from . import keypath
from .axes import (
    BACKEND_OPTIONS,
    RUN_OPTIONS,
    SIM_OPTIONS,
    Axis,
    SweepError,
    check_run_count,
    dimensions,
    grid_size,
    parse_axis,
    points,
)
from .metrics import REPORT_METRICS
from .runner import RunSpec

_TOP_KEYS = {"name", "description", "scenario", "axes", "run", "replicates",
             "replicate_key", "trajectories", "report"}
_REPORT_KEYS = {"metric", "x", "heatmap", "group"}
#: Parameter columns every row holds besides the axis keys and the ``[run]`` options.
_ROW_PARAMETERS = ("backend", "duration", "dt", "solver", "formulation",
                   "distance_constraints", "replicate")


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file (not yet expanded).

    Attributes:
        source: The sweep file (for messages).
        name / description: From the file. The name is a plain folder name (results go
            to ``runs/<name>``; the rule of scenario names,
            :func:`~capswarm_qp.scenario.names.name_problem`); default: the file's stem.
        base: The base scenario document (loader schema; may hold ``[generate]``).
        base_dir: Folder that relative paths of an inline document resolve against.
        axes: The axes, in file order (the first varies slowest).
        run: Fixed run options (``backend``, ``duration``, ``dt``, qp options).
        replicates / replicate_key: Each point runs ``replicates`` times; replicate r adds
            r to the integer at ``replicate_key`` (default ``generate.seed`` for a
            ``[generate]`` base, none otherwise: identical replicates).
        trajectories: Keep every N-th sample of each run's trajectory (0: none).
        report: The ``[report]`` table (metric, x, heatmap, group).
        text: The file's text (stored with the results).
    """

    source: str
    name: str
    description: str
    base: dict[str, Any]
    base_dir: Path
    axes: tuple[Axis, ...]
    run: dict[str, Any]
    replicates: int = 1
    replicate_key: str | None = None
    trajectories: int = 0
    report: dict[str, Any] = field(default_factory=dict)
    text: str = ""


@dataclass
class Plan:
    """An expanded sweep: the runs in order, and what expansion noticed."""

    sweep: Sweep
    runs: list[RunSpec]
    duplicates: int = 0
    warnings: dict[str, int] = field(default_factory=dict)


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file (its name, axes, run count, options and ``[report]``
    table; runs are checked by :func:`expand`).

    Raises:
        SweepError / ScenarioError: naming the file and the key.
    """
    path = Path(path)
    src = str(path)
    try:
        text = path.read_bytes().decode("utf-8")
        doc = tomllib.loads(text)
    except FileNotFoundError:
        raise SweepError(src, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(src, "", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(src, "", f"not valid TOML: {exc}") from None
    return sweep_from_dict(doc, src, path.parent, text)


def sweep_from_dict(doc: dict[str, Any], source: str = "<memory>",
                    base_dir: Path | None = None, text: str = "") -> Sweep:
    """Check a parsed sweep document (same schema as the file)."""
    base_dir = base_dir or Path(".")
    for k in doc:
        if k not in _TOP_KEYS:
            raise SweepError(source, k, f"unknown key (expected one of: "
                                        f"{', '.join(sorted(_TOP_KEYS))})")
    scen = doc.get("scenario")
    if isinstance(scen, str):
        try:
            base = load_scenario(base_dir / scen).to_dict()
        except ScenarioError as exc:
            raise SweepError(source, "scenario", str(exc)) from None
    elif isinstance(scen, dict):
        base = scen
    else:
        raise SweepError(source, "scenario", "expected the path of a scenario file or a "
                                             "[scenario] table (a scenario document)")
    raw_axes = doc.get("axes", [])
    if not isinstance(raw_axes, list):
        raise SweepError(source, "axes", "expected an array of tables ([[axes]])")
    axes = tuple(parse_axis(source, i, a) for i, a in enumerate(raw_axes))
    seen: dict[str, Axis] = {}
    for a in axes:
        if a.key in seen:
            raise SweepError(source, a.label, f"the same key as {seen[a.key].label}")
        seen[a.key] = a
    run = doc.get("run", {})
    if not isinstance(run, dict):
        raise SweepError(source, "run", "expected a table of run options")
    for k in run:
        if k not in RUN_OPTIONS:
            raise SweepError(source, f"run.{k}", f"unknown run option (expected one of: "
                                                 f"{', '.join(sorted(RUN_OPTIONS))})")
    reps = _int(source, doc, "replicates", 1, 1)
    traj = _int(source, doc, "trajectories", 0, 0)
    generated = "generate" in base
    rkey = doc.get("replicate_key", "generate.seed" if generated else None)
    if rkey is not None and not isinstance(rkey, str):
        raise SweepError(source, "replicate_key", "expected a key path")
    check_run_count(source, axes, reps)
    report = _report(source, doc.get("report", {}), axes, run)
    name = doc.get("name", safe_name(Path(source).stem))
    if not isinstance(name, str):
        raise SweepError(source, "name", f"expected a string, a plain folder name (results "
                                         f"go to runs/<name>), got {name!r}")
    why = name_problem(name)  # the rule of scenario names: no path, no control character
    if why is not None:
        raise SweepError(source, "name", f"{why}, got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise SweepError(source, "description", f"expected a string, got {description!r}")
    return Sweep(source, name, description, base, base_dir, axes, dict(run), reps, rkey,
                 traj, report, text)


def _report(source: str, report: Any, axes: tuple[Axis, ...], run: dict[str, Any]
            ) -> dict[str, Any]:
    """Check the ``[report]`` table: known keys, a metric, axes and a parameter column.

    Raises:
        SweepError: naming ``report.KEY`` and what it expects.
    """
    if not isinstance(report, dict):
        raise SweepError(source, "report", f"expected a table ([report]) with keys among: "
                                           f"{', '.join(sorted(_REPORT_KEYS))}")
    for k in report:
        if k not in _REPORT_KEYS:
            raise SweepError(source, f"report.{k}", f"unknown key (expected one of: "
                                                    f"{', '.join(sorted(_REPORT_KEYS))})")
    keys = [a.key for a in axes]
    columns = dict.fromkeys([*_ROW_PARAMETERS, *run, *keys])
    group = report.get("group", "backend")
    if not isinstance(group, str) or group not in columns:
        raise SweepError(source, "report.group", f"expected the name of a parameter column "
                                                 f"(one of: {', '.join(columns)}), got "
                                                 f"{group!r}")
    plotted = [k for k in keys if k != group]
    shown = ", ".join(plotted) or "none"
    metric = report.get("metric", "settling_time_max")
    if not isinstance(metric, str) or metric not in REPORT_METRICS:
        raise SweepError(source, "report.metric", f"expected a metric column (one of: "
                                                  f"{', '.join(sorted(REPORT_METRICS))}), "
                                                  f"got {metric!r}")
    if "x" in report and (not isinstance(report["x"], str) or report["x"] not in plotted):
        raise SweepError(source, "report.x", f"expected the key of an axis other than the "
                                             f"group {group!r} (one of: {shown}), got "
                                             f"{report['x']!r}")
    heat = report.get("heatmap", [])
    if "heatmap" in report and (not isinstance(heat, list) or len(heat) != 2
                                or not all(isinstance(k, str) and k in plotted for k in heat)
                                or heat[0] == heat[1]):
        raise SweepError(source, "report.heatmap", f"expected two different axis keys "
                                                   f"other than the group {group!r} (among: "
                                                   f"{shown}), got {heat!r}")
    return dict(report)


def _int(source: str, doc: dict[str, Any], key: str, default: int, low: int) -> int:
    v = doc.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise SweepError(source, key, f"expected an integer >= {low}, got {v!r}")
    return v


def run_count(sweep: Sweep) -> int:
    """Runs the sweep expands to before identical ones are merged: the product of the
    axes' lengths (a zipped group counts once) times the replicates. Builds no run."""
    return grid_size(dimensions(sweep.source, sweep.axes), sweep.replicates)


def expand(sweep: Sweep) -> Plan:
    """Every run of the sweep, validated (scenario loader, controller options).

    Runs that come out identical (e.g. a solver axis crossed with ``backend = pinv``,
    which has no solver) are kept once.

    Raises:
        SweepError: naming the sweep file and the axis (or the run) at fault; more than
            :data:`~capswarm_qp.study.axes.MAX_RUNS` runs (:func:`run_count`), before any
            run is built.
    """
    check_run_count(sweep.source, sweep.axes, sweep.replicates)  # before any run is built
    plan = Plan(sweep, [])
    by_key: set[str] = set()
    cache: dict[str, dict[str, Any]] = {}
    checked: set[str] = set()
    axes = {a.index: a for a in sweep.axes}
    generated = "generate" in sweep.base
    for a in sweep.axes:
        if a.kind == "generate" and not generated:
            raise SweepError(sweep.source, a.label, "the base scenario has no [generate] "
                                                    "table")
    for values in points(sweep.source, sweep.axes):
        for r in range(sweep.replicates):
            spec = _run(sweep, axes, values, r, len(plan.runs), cache, plan.warnings)
            if spec.key in by_key:
                plan.duplicates += 1
                continue
            by_key.add(spec.key)
            opt_id = json.dumps([spec.backend, spec.options], sort_keys=True, default=str)
            if opt_id not in checked:
                _check_options(sweep, axes, spec)
                checked.add(opt_id)
            plan.runs.append(spec)
    return plan


def _edit(sweep: Sweep, doc: dict[str, Any], axis: Axis | None, key: str, value: Any,
          scale: bool = False) -> list[str]:
    try:
        return keypath.apply(doc, key, value, scale)
    except keypath.KeyPathError as exc:
        raise SweepError(sweep.source, axis.label if axis else "replicate_key",
                         str(exc)) from None


def _validated(sweep: Sweep, doc: dict[str, Any], blame: dict[str, str], label: str,
               seen: dict[str, int]) -> dict[str, Any]:
    """Validate ``doc`` with the loader; an error names the axis whose edit it is."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sc = scenario_from_dict(copy.deepcopy(doc), source=label,
                                    base_dir=sweep.base_dir)
    except ScenarioError as exc:
        culprit = next((who for where, who in blame.items()
                        if exc.key == where or exc.key.startswith(where + ".")), None)
        where = culprit or label
        raise SweepError(sweep.source, where, f"{exc.key}: {exc.detail}" if exc.key
                         else exc.detail) from None
    for w in caught:
        text = str(w.message).removeprefix(f"{label}: ")
        seen[text] = seen.get(text, 0) + 1
    return sc.to_dict()


def _run(sweep: Sweep, axes: dict[int, Axis], values: dict[int, Any], r: int, index: int,
         cache: dict[str, dict[str, Any]], seen: dict[str, int]) -> RunSpec:
    blame: dict[str, str] = {}
    label = "run " + ", ".join(f"{axes[i].key} = {v!r}" for i, v in values.items())
    doc = sweep.base
    if "generate" in sweep.base:  # the [generate] edits, then the expansion (cached)
        raw = copy.deepcopy(sweep.base)
        for i, v in values.items():
            if axes[i].kind == "generate":
                for where in _edit(sweep, raw, axes[i], axes[i].key, v, axes[i].scale):
                    blame[where] = axes[i].label
        if r and sweep.replicate_key and sweep.replicate_key.startswith("generate."):
            _offset(sweep, raw, sweep.replicate_key, r)
        ident = json.dumps(raw, sort_keys=True, default=str)
        if ident not in cache:
            cache[ident] = _validated(sweep, raw, blame, label, seen)
        doc = cache[ident]
    doc = copy.deepcopy(doc)
    for i, v in values.items():
        if axes[i].kind == "document":
            for where in _edit(sweep, doc, axes[i], axes[i].key, v, axes[i].scale):
                blame[where] = axes[i].label
    if r and sweep.replicate_key and not sweep.replicate_key.startswith("generate."):
        _offset(sweep, doc, sweep.replicate_key, r)
    document = _validated(sweep, doc, blame, label, seen)

    opts = dict(sweep.run)
    opts.update({axes[i].key: v for i, v in values.items() if axes[i].kind == "run"})
    backend = str(opts.pop("backend", "pinv"))
    duration = float(opts.pop("duration", document["sim"]["duration"]))
    dt = float(opts.pop("dt", document["sim"]["dt"]))
    for name, v in (("duration", duration), ("dt", dt)):
        if not v > 0:
            raise SweepError(sweep.source, _who(sweep, axes, name), f"must be > 0, got {v}")
    own = BACKEND_OPTIONS.get(backend, frozenset())
    options = {k: v for k, v in opts.items() if k in own}
    params: dict[str, Any] = {"backend": backend, "duration": duration, "dt": dt}
    for name in sorted(RUN_OPTIONS - set(SIM_OPTIONS)):
        if name in opts or name in ("solver", "formulation", "distance_constraints"):
            params[name] = _effective(options, name) if name in own else None
    for i, v in values.items():
        if axes[i].kind != "run":
            params[axes[i].key] = v
    params["replicate"] = r
    canonical = {"document": document, "backend": backend, "options": _full(backend, options),
                 "duration": duration, "dt": dt, "replicate": r}
    key = hashlib.sha256(json.dumps(canonical, sort_keys=True, default=str).encode()
                         ).hexdigest()[:20]
    return RunSpec(key=key, index=index, replicate=r, params=params, document=document,
                   backend=backend, options=options, duration=duration, dt=dt,
                   trajectory_every=sweep.trajectories, source=f"{sweep.source} {label}")


def _offset(sweep: Sweep, doc: dict[str, Any], key: str, r: int) -> None:
    try:
        tbls = keypath.targets(doc, key)
    except keypath.KeyPathError as exc:
        raise SweepError(sweep.source, "replicate_key", str(exc)) from None
    for tbl, name, where in tbls:
        old = tbl.get(name, 0)
        if isinstance(old, bool) or not isinstance(old, int):
            raise SweepError(sweep.source, "replicate_key", f"{where} must be an integer to "
                                                            f"offset by the replicate")
        tbl[name] = old + r


def _full(backend: str, options: dict[str, Any]) -> dict[str, Any]:
    if backend != "qp":
        return dict(options)
    try:
        return QPOptions.from_values(options).as_dict()
    except CapswarmError:
        return dict(options)  # refused by _check_options with the axis named


def _effective(options: dict[str, Any], name: str) -> Any:
    if name in options:
        return options[name]
    return next(d for n, _, _, d in QPOptions.declarations() if n == name)


def _who(sweep: Sweep, axes: dict[int, Axis], name: str) -> str:
    return next((a.label for a in axes.values() if a.key == name), f"run.{name}")


def _check_options(sweep: Sweep, axes: dict[int, Axis], spec: RunSpec) -> None:
    """Build one controller per distinct option set: unknown solvers, bad values."""
    sc = scenario_from_dict(copy.deepcopy(spec.document), source=spec.source)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Controller(sc, spec.backend, **spec.options)
    except OptionError as exc:
        text = str(exc)
        culprit = next((n for n in ("backend", *spec.options) if repr(n) in text
                        or f"{n} " in text), "backend")
        raise SweepError(sweep.source, _who(sweep, axes, culprit), text) from None
