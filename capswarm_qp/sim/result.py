"""Simulation results: arrays plus metadata, saved as ``result.npz`` (everything) +
``meta.json`` (a readable copy of the metadata); reading is in :mod:`.result_files`."""

from __future__ import annotations

import io
import json
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..atomic import write_atomic
from ..errors import ResultError, ScenarioError
from ..geometry.neighbours import min_pair_distance, unit_gaps
from ..geometry.obstacles import Obstacles
from ..scenario.record import Scenario
from .result_files import ARRAYS, FORMAT, META_MEMBER, load_result

_ARRAYS = ARRAYS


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

        ``result.npz`` is the whole result: the arrays and the metadata (as JSON), written
        atomically (temporary file, then rename), so it is either the previous result or
        the new one. ``meta.json`` is a readable copy written after it; both carry the
        same ``run_id``, and :meth:`load` never pairs arrays with another save's metadata.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        meta = dict(self.meta, format=FORMAT, run_id=uuid.uuid4().hex)
        text = json.dumps(meta, indent=2, sort_keys=True)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        if self.plant_velocities is not None:
            arrays["plant_velocities"] = self.plant_velocities
        arrays.update({f"diag_{k}": v for k, v in self.diagnostics.items()})
        arrays[META_MEMBER] = np.array(text)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        write_atomic(out / "result.npz", lambda fh: fh.write(buf.getvalue()))
        write_atomic(out / "meta.json", lambda fh: fh.write(text), binary=False)
        return out

    @classmethod
    def load(cls, directory: str | Path) -> Result:
        """Read a result written by :meth:`save` (or by version 0.2's two-file format).

        A ``meta.json`` from another save than ``result.npz`` (a save that stopped between
        its two writes) is ignored with a warning: the metadata stored in ``result.npz``
        is used.

        Raises:
            ResultError: missing, truncated, foreign or inconsistent files, or paths that
                are not regular files.
        """
        return load_result(cls, Path(directory))

    def scenario(self) -> Scenario:
        """The run's scenario, rebuilt from the metadata (``meta["scenario"]``).

        Raises:
            ResultError: the metadata holds no valid scenario.
        """
        from ..scenario.loader import scenario_from_dict

        doc = self.meta.get("scenario")
        if not isinstance(doc, dict):
            raise ResultError("the result's metadata holds no scenario")
        try:
            return scenario_from_dict(doc, source="<result metadata>")
        except ScenarioError as exc:
            raise ResultError(f"the result's scenario is invalid: {exc}") from None

    def animate(self, path: str | Path, scenario: Scenario | None = None, **options: Any
                ) -> Path:
        """Write a GIF or MP4 of the swarm beside the coverage bars (by the suffix of
        ``path``); ``scenario`` defaults to :meth:`scenario`. ``options``: ``view``
        (``"top"`` or ``"3d"``), ``frames``, ``fps``, ``trail`` [s], ``dpi`` (see
        :func:`capswarm_qp.interfaces.animation.animate`)."""
        from ..interfaces.animation import animate

        return animate(self, scenario if scenario is not None else self.scenario(), path,
                       **options)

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

    def min_unit_gap(self, radius: NDArray[np.float64],
                     centre: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Smallest surface gap between two unit bodies of radii ``radius`` ``(n,)`` at each
        sample ``(T+1,)`` [m] (inf for one unit; negative: bodies overlap); ``centre``:
        :meth:`min_unit_distance`, when the caller has it already."""
        r = np.asarray(radius, dtype=float)
        if centre is None:
            centre = self.min_unit_distance()
        if r.size < 2 or float(r.max() - r.min()) == 0.0:
            return centre - 2.0 * float(r.max(initial=0.0))
        return unit_gaps(self.positions, r, None, centre)[1]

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
