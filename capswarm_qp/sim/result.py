"""Simulation results: arrays plus metadata, saved as ``result.npz`` + ``meta.json``."""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..atomic import write_atomic
from ..errors import ResultError
from ..geometry.neighbours import min_pair_distance
from ..geometry.obstacles import Obstacles
from ..geometry.shadows import line_of_sight

FORMAT = "capswarm-qp-result/1"
_ARRAYS = ("t", "positions", "velocities", "coverage", "desired")


@dataclass
class Result:
    """A simulation run.

    Attributes:
        t: Sample times ``(T+1,)`` [s].
        positions: ``(T+1, n, 3)`` [m].
        velocities: Commanded velocities after speed limits ``(T, n, 3)`` [m/s].
        coverage: V at each sample ``(T+1, m)``; with several modalities ``(T+1, m, K)``
            (objective, modality; ``meta["modalities"]`` names the K), NaN for the pairs
            no objective asks for.
        desired: Vd at each sample, same shape as ``coverage``.
        diagnostics: Per-step arrays ``(T,)`` keyed as
            :data:`capswarm_qp.backends.solution.DIAGNOSTIC_FIELDS`.
        meta: Scenario, backend, options, package versions, completion status.
        plant_velocities: The plant's velocities ``(T+1, n, 3)`` [m/s] (None in results
            of versions without plants: there they equal the commands).
    """

    t: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    coverage: NDArray[np.float64]
    desired: NDArray[np.float64]
    diagnostics: dict[str, NDArray[Any]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    plant_velocities: NDArray[np.float64] | None = None

    @property
    def n_steps(self) -> int:
        return int(self.velocities.shape[0])

    @property
    def modalities(self) -> tuple[str, ...]:
        """Names of the modality axis of ``coverage`` (empty: one implicit modality)."""
        return tuple(self.meta.get("modalities", ()))

    def task_series(self) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        """V and Vd of the task rows ``(T+1, P)`` (the asked (objective, modality) pairs,
        objective-major) and their labels (``"2"``, or ``"2 camera"``)."""
        if self.coverage.ndim == 2:
            return (self.coverage, self.desired,
                    [str(j) for j in range(self.coverage.shape[1])])
        j, mu = np.nonzero(~np.isnan(self.desired[0]))
        names = self.modalities
        return (self.coverage[:, j, mu], self.desired[:, j, mu],
                [f"{a} {names[b]}" for a, b in zip(j, mu, strict=True)])

    def save(self, directory: str | Path) -> Path:
        """Write ``result.npz`` and ``meta.json`` into ``directory`` (created if needed).

        Each file is written atomically (temporary file, then rename).
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        if self.plant_velocities is not None:
            arrays["plant_velocities"] = self.plant_velocities
        arrays.update({f"diag_{k}": v for k, v in self.diagnostics.items()})
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        write_atomic(out / "result.npz", lambda fh: fh.write(buf.getvalue()))
        meta = dict(self.meta, format=FORMAT)
        text = json.dumps(meta, indent=2, sort_keys=True)
        write_atomic(out / "meta.json", lambda fh: fh.write(text), binary=False)
        return out

    @classmethod
    def load(cls, directory: str | Path) -> Result:
        """Read a result written by :meth:`save`.

        Raises:
            ResultError: missing, truncated or foreign files.
        """
        d = Path(directory)
        meta_path, npz_path = d / "meta.json", d / "result.npz"
        try:
            meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise ResultError(f"{meta_path}: file not found") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ResultError(f"{meta_path}: not a capswarm-qp result ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ResultError(f"{meta_path}: not a capswarm-qp result (format "
                              f"{meta.get('format') if isinstance(meta, dict) else None!r}, "
                              f"expected {FORMAT!r})")
        try:
            with np.load(npz_path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise ResultError(f"{npz_path}: file not found") from None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ResultError(f"{npz_path}: truncated or not a result archive ({exc})") from None
        missing = [k for k in _ARRAYS if k not in arrays]
        if missing:
            raise ResultError(f"{npz_path}: missing arrays {missing}")
        K = len(meta.get("modalities", []))
        shape = arrays["coverage"].shape
        if (len(shape), shape[2:]) != ((3, (K,)) if K else (2, ())):
            expected = f"(T+1, m, {K})" if K else "(T+1, m)"
            raise ResultError(f"{npz_path}: coverage has shape {shape}, expected {expected} "
                              f"for the modalities of {meta_path.name}")
        diags = {k[5:]: v for k, v in arrays.items() if k.startswith("diag_")}
        return cls(t=arrays["t"], positions=arrays["positions"],
                   velocities=arrays["velocities"], coverage=arrays["coverage"],
                   desired=arrays["desired"], diagnostics=diags, meta=meta,
                   plant_velocities=arrays.get("plant_velocities"))

    # ------------------------------------------------------------------ summaries
    def settling_time(self, tolerance: float = 0.02) -> NDArray[np.float64]:
        """Per task row (:meth:`task_series`), the first time after which |V - Vd| <=
        tolerance * |Vd| holds for every later sample [s] (inf if it never settles)."""
        V, Vd, _ = self.task_series()
        err = np.abs(V - Vd)
        ok = err <= tolerance * np.maximum(np.abs(Vd), 1e-12)
        out = np.full(ok.shape[1], np.inf)
        for j in range(ok.shape[1]):  # loop over objectives only (m is small)
            bad = np.flatnonzero(~ok[:, j])
            if bad.size == 0:
                out[j] = self.t[0]
            elif bad[-1] < ok.shape[0] - 1:
                out[j] = self.t[bad[-1] + 1]
        return out

    def min_unit_distance(self) -> NDArray[np.float64]:
        """Smallest centre distance between two units at each sample ``(T+1,)`` [m]."""
        return np.array([min_pair_distance(p) for p in self.positions])

    def speed_ratio(self, max_speed: NDArray[np.float64]) -> NDArray[np.float64]:
        """Commanded speed over each unit's limit ``(T, n)`` [-]."""
        return np.linalg.norm(self.velocities, axis=2) / max_speed[None, :]

    def obstacle_clearance(self, obstacles: Obstacles) -> NDArray[np.float64]:
        """Smallest centre distance to any obstacle surface at each sample ``(T+1,)`` [m]."""
        if obstacles.count == 0:
            return np.full(self.t.shape, np.inf)
        T1, n, _ = self.positions.shape
        d, _ = obstacles.surface_distance(self.positions.reshape(-1, 3))
        return d.reshape(T1, n * obstacles.count).min(axis=1)

    def final_line_of_sight(self, objectives: NDArray[np.float64], obstacles: Obstacles,
                            f_final: NDArray[np.float64], share: float = 0.1,
                            row_objective: NDArray[np.intp] | None = None) -> bool:
        """Whether every unit contributing at least ``share`` of a task row's final
        coverage sees its objective past the unwidened obstacles; ``f_final`` is per task
        row ``(P, n)``, ``row_objective`` the objective of each row (default: row j is
        objective j)."""
        los = line_of_sight(self.positions[-1], objectives, obstacles)  # (n, m)
        if row_objective is not None:
            los = los[:, row_objective]  # (n, P)
        total = f_final.sum(axis=1, keepdims=True)  # (m, 1)
        contributes = (f_final >= share * np.maximum(total, 1e-300)).T  # (n, m)
        return bool(np.all(los | ~contributes))
