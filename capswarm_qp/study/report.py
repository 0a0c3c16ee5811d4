"""``capswarm sweep-report DIR``: figures and a markdown summary of a sweep's rows.

Figures: a metric against one axis, median and 10-90 % band per group (default: per
backend), over every other axis and replicate; a heatmap of the metric's median over two
axes, one panel per group. Tables: the success rate per group and per value of the line
figure's axis (success: the run finished, settled within 2 % and kept every gap >=
``safety.d_safe``), and median [p10, p90] of the main metrics. A run that never settles
counts with the run's length in settling-time figures (censored), as the summary says.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from matplotlib.figure import Figure

from ..atomic import probe_folder, write_atomic
from ..errors import OptionError, ResultError
from .metrics import REPORT_METRICS
from .store import MANIFEST, SweepStore

_SUMMARY_METRICS = ("final_error_max", "settling_time_max", "min_unit_gap",
                    "min_obstacle_gap", "max_speed_ratio", "distance_violations",
                    "moving_units", "blind_pairs", "final_farthest", "deadlocks",
                    "iterations_mean", "fallbacks", "wall_time")


def _save_png(fig: Figure, fh: IO[Any]) -> None:
    fig.savefig(fh, format="png", dpi=110)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.3g}" if math.isfinite(v) else str(v)
    return str(v)


def _values(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    """The metric of ``rows`` as floats; a settling time of inf counts as the run's
    length (censored), other non-finite values are dropped (NaN)."""
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        v = r.get(metric)
        if v is None or isinstance(v, (list, str)):
            continue
        v = float(v)
        if math.isinf(v) and metric.startswith("settling_time"):
            v = float(r["duration"])
        out[i] = v if math.isfinite(v) else np.nan
    return out


def _stats(vals: np.ndarray) -> tuple[float, float, float]:
    v = vals[np.isfinite(vals)]
    if v.size == 0:
        return (math.nan,) * 3
    p10, med, p90 = np.percentile(v, [10, 50, 90])
    return float(med), float(p10), float(p90)


def _success(r: dict[str, Any]) -> bool:
    """Finished, settled within 2 %, no gap violated, and (in stores that have the
    columns) every unit at rest, none blind to what it serves, no deadlock at the end."""
    return bool(r["status"] == "ok" and r.get("settled") and not r.get("violated")
                and not r.get("moving_units") and not r.get("blind_pairs")
                and not r.get("deadlocked_at_end"))


def _line(rows: list[dict[str, Any]], metric: str, x: str, group: str, log: bool,
          title: str) -> Figure:
    fig = Figure(figsize=(7.0, 4.5))
    ax = fig.add_subplot()
    xs = sorted({r[x] for r in rows}, key=lambda v: (isinstance(v, str), v))
    numeric = all(isinstance(v, (int, float)) for v in xs)
    pos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(xs)}
    for g in sorted({str(r[group]) for r in rows}):
        sel = [r for r in rows if str(r[group]) == g]
        stats = [_stats(_values([r for r in sel if r[x] == v], metric)) for v in xs]
        px = np.array([pos[v] for v in xs])
        med, lo, hi = (np.array(s) for s in zip(*stats, strict=True))
        (ln,) = ax.plot(px, med, marker="o", label=f"{group} = {g} (median)")
        ax.fill_between(px, lo, hi, color=ln.get_color(), alpha=0.2,
                        label=f"{group} = {g} (10-90 %)")
    if log and numeric:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(list(pos.values()), [str(v) for v in xs])
    ax.set_xlabel(x)
    ax.set_ylabel(metric + (" [s] (never settled: run length)" if
                            metric.startswith("settling_time") else ""))
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _heatmap(rows: list[dict[str, Any]], metric: str, a: str, b: str, group: str,
             title: str) -> Figure:
    groups = sorted({str(r[group]) for r in rows})
    av = sorted({r[a] for r in rows}, key=lambda v: (isinstance(v, str), v))
    bv = sorted({r[b] for r in rows}, key=lambda v: (isinstance(v, str), v))
    fig = Figure(figsize=(4.8 * len(groups) + 1.0, 4.4))
    grids = []
    for g in groups:
        grid = np.full((len(bv), len(av)), np.nan)
        for i, y in enumerate(bv):
            for j, xv in enumerate(av):
                cell = [r for r in rows if str(r[group]) == g and r[a] == xv and r[b] == y]
                grid[i, j] = _stats(_values(cell, metric))[0]
        grids.append(grid)
    finite = np.concatenate([g[np.isfinite(g)] for g in grids]) if grids else np.zeros(0)
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    image = None
    for k, (g, grid) in enumerate(zip(groups, grids, strict=True)):
        ax = fig.add_subplot(1, len(groups), k + 1)
        image = ax.imshow(grid, origin="lower", aspect="auto", vmin=vmin, vmax=vmax,
                          cmap="viridis")
        ax.set_xticks(range(len(av)), [_fmt(v) for v in av], rotation=45, fontsize=8)
        ax.set_yticks(range(len(bv)), [_fmt(v) for v in bv], fontsize=8)
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.set_title(f"{group} = {g}", fontsize=10)
        if grid.size <= 120:
            for (i, j), v in np.ndenumerate(grid):
                ax.text(j, i, _fmt(float(v)), ha="center", va="center", fontsize=7,
                        color="w" if v < (vmin + vmax) / 2 else "k")
    if image is not None:
        fig.colorbar(image, ax=fig.axes, label=f"median {metric}")
    fig.suptitle(title)
    return fig


def _table(header: Sequence[str], body: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in body])


def _success_rows(rows: list[dict[str, Any]], key: str | None, group: str) -> list[list[str]]:
    out = []
    cells = sorted({(str(r[group]), r[key] if key else "") for r in rows},
                   key=lambda c: (c[0], isinstance(c[1], str), c[1]))
    for g, v in cells:
        sel = [r for r in rows if str(r[group]) == g and (key is None or r[key] == v)]
        ok = [r for r in sel if r["status"] == "ok"]
        n = len(sel)
        row = [g] + ([_fmt(v)] if key else []) + [
            str(n), str(n - len(ok)),
            f"{100 * sum(bool(r['settled']) for r in ok) / n:.0f} %",
            f"{100 * sum(bool(r['violated']) for r in ok) / n:.0f} %",
            f"{100 * sum(_success(r) for r in sel) / n:.0f} %"]
        out.append(row)
    return out


def write_report(results: str | Path, out: str | Path | None = None, *,
                 metric: str | None = None, x: str | None = None,
                 heatmap: tuple[str, ...] | None = None) -> list[Path]:
    """Write the figures and ``summary.md`` of the sweep stored in ``results``.

    Raises:
        ResultError: no sweep there, no rows yet, or a ``report`` table in the manifest
            that the sweep file could not have held.
        OptionError: unknown metric or axis (naming the option or ``[report]`` key it
            came from); a report folder that cannot be created or written (a file in the
            way).
    """
    store = SweepStore(results)
    manifest = store.manifest()
    if manifest is None:
        raise ResultError(f"{results}: no sweep results here (no sweep.json)")
    expected = list(manifest["runs"])
    wanted = set(expected)
    rows = [r for r in store.read().to_pylist() if r["run_key"] in wanted]
    if not rows:
        raise ResultError(f"{results}: no rows stored yet")
    cfg = _config(store.out / MANIFEST, manifest.get("report", {}))
    given = {"metric": metric is not None, "x": x is not None, "heatmap": heatmap is not None}
    metric = metric or cfg.get("metric", "settling_time_max")
    if metric not in REPORT_METRICS:
        raise OptionError(f"{_origin(given, 'metric', '--metric')} {metric}: unknown metric "
                          f"(expected one of: {', '.join(sorted(REPORT_METRICS))})")
    group = cfg.get("group", "backend")
    if not all(group in r for r in rows):
        raise ResultError(f"{store.out / MANIFEST}: report.group {group!r}: not a column of "
                          f"the rows")
    axes = {a["key"]: a for a in manifest["axes"] if a["key"] != group}
    varied = [k for k, a in axes.items() if len(a["values"]) > 1]
    numeric = [k for k in varied if all(isinstance(v, (int, float)) for v in axes[k]["values"])]
    x = x or cfg.get("x") or (numeric or varied or [None])[0]
    heat = tuple(heatmap or cfg.get("heatmap") or numeric[:2])
    if given["heatmap"] and len(heat) != 2:
        raise OptionError(f"--heatmap {','.join(heat)}: expected two axes, comma-separated "
                          f"(A,B)")
    for flag, keys in (("x", (x,) if x else ()), ("heatmap", heat)):
        for k in keys:
            if k not in axes:
                raise OptionError(f"{_origin(given, flag, '--' + flag)} {k}: not an axis of "
                                  f"sweep {manifest['name']!r} other than the group "
                                  f"{group!r} (axes: {', '.join(axes) or 'none'})")
    folder = Path(out) if out is not None else store.out / "report"
    flag = "--out" if out is not None else "report folder"
    if (folder.exists() or folder.is_symlink()) and not folder.is_dir():
        raise OptionError(f"{flag} {folder}: exists and is not a folder (the report writes "
                          f"its figures and summary.md into a folder)")
    try:
        probe_folder(folder)
    except OSError as exc:
        raise OptionError(f"{flag} {folder}: cannot write there ({exc.strerror or exc})"
                          ) from None
    ok = [r for r in rows if r["status"] == "ok"]
    title = manifest["name"]
    written: list[Path] = []
    figs = []
    if x and ok:
        figs.append((f"{_safe(metric)}_vs_{_safe(x)}.png",
                     _line(ok, metric, x, group, bool(axes[x]["log"]), title)))
    if len(heat) == 2 and ok:
        figs.append((f"{_safe(metric)}_heatmap_{_safe(heat[0])}_{_safe(heat[1])}.png",
                     _heatmap(ok, metric, heat[0], heat[1], group, title)))
    try:
        for name, fig in figs:
            path = folder / name
            write_atomic(path, functools.partial(_save_png, fig))
            written.append(path)
        text = _summary(manifest, rows, expected, metric, x, group,
                        [p.name for p in written])
        md = folder / "summary.md"
        write_atomic(md, lambda fh: fh.write(text), binary=False)
    except OSError as exc:  # e.g. a folder in the way of a figure's name
        what = exc.filename2 or exc.filename or folder
        raise OptionError(f"report folder {folder}: cannot write {what} "
                          f"({exc.strerror or exc})") from None
    return [*written, md]


def _origin(given: dict[str, bool], key: str, flag: str) -> str:
    """Where a report option came from: the command line's ``flag`` or the sweep file's
    ``[report]`` table."""
    return flag if given[key] else f"[report] {key}"


def _config(path: Path, cfg: Any) -> dict[str, Any]:
    """The manifest's ``report`` table, its values of the types the sweep file allows
    (``sweepfile`` checked them when the sweep was stored; an edited manifest may not).

    Raises:
        ResultError: naming the manifest and the key.
    """
    if not isinstance(cfg, dict):
        raise ResultError(f"{path}: report: expected a table")
    for key, value in cfg.items():
        if key == "heatmap":
            good = (isinstance(value, list) and len(value) == 2
                    and all(isinstance(v, str) for v in value))
        else:
            good = key in ("metric", "x", "group") and isinstance(value, str)
        if not good:
            raise ResultError(f"{path}: report.{key}: unknown key or a value of the wrong "
                              f"type ({value!r}); expected metric, x, group (strings) and "
                              f"heatmap (two axis keys)")
    return cfg


def _summary(manifest: dict[str, Any], rows: list[dict[str, Any]], expected: list[str],
             metric: str, x: str | None, group: str, figures: list[str]) -> str:
    errors = [r for r in rows if r["status"] != "ok"]
    lines = [f"# Sweep `{manifest['name']}`", "", manifest.get("description", ""), ""]
    wall = sum(float(r["wall_time"] or 0.0) for r in rows)
    versions = sorted({str(r["version"]) for r in rows if r.get("version")})
    hosts = sorted({str(r["host"]) for r in rows if r.get("host")})
    lines += [f"- runs stored: {len(rows)} of {len(expected)}; failed: {len(errors)}",
              "- axes: " + "; ".join(f"`{a['key']}` ({len(a['values'])} values"
                                       + (", scaled" if a["scale"] else "") + ")"
                                       for a in manifest["axes"]),
              f"- replicates: {manifest.get('replicates', 1)}; summed run time "
              f"{wall:.1f} s; hosts: {', '.join(hosts)}; capswarm-qp {', '.join(versions)}",
              "- success: finished, settled within 2 % of Vd, no gap below "
              "`safety.d_safe`, every unit at rest (<= 0.02 m/s) and seeing what it "
              "serves, and no deadlock at the end", ""]
    head = [group, "runs", "errors", "settled", "violated", "success"]
    lines += ["## Success rate", ""] + _table(head, _success_rows(rows, None, group)) + [""]
    if x:
        lines += [f"### by `{x}`", ""]
        lines += _table([group, x, *head[1:]], _success_rows(rows, x, group)) + [""]
    ok = [r for r in rows if r["status"] == "ok"]
    groups = sorted({str(r[group]) for r in ok})
    lines += ["## Metrics: median [10 %, 90 %] over the finished runs (no error)", ""]
    body = []
    for m in _SUMMARY_METRICS:
        cells = []
        for g in groups:
            med, lo, hi = _stats(_values([r for r in ok if str(r[group]) == g], m))
            cells.append(f"{_fmt(med)} [{_fmt(lo)}, {_fmt(hi)}]")
        body.append([f"`{m}`", *cells])
    lines += _table(["metric", *(f"{group} = {g}" for g in groups)], body) + [""]
    never = sum(1 for r in ok if not r["settled"])
    if metric.startswith("settling_time") and never:
        lines += [f"{never} finished runs never settled; they count with the run's length "
                  f"in the `{metric}` figures.", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    if errors:
        counts: dict[str, int] = {}
        for r in errors:
            counts[str(r["error"])] = counts.get(str(r["error"]), 0) + 1
        lines += ["## Errors", ""] + [f"- {n} x `{e}`" for e, n in
                                      sorted(counts.items(), key=lambda kv: -kv[1])[:10]]
    return "\n".join(lines).rstrip() + "\n"
