"""The validated scenario: :class:`Scenario`, its document form and validated copies.

``Scenario.to_dict()`` is a document of the loader's own schema (``scenarios/README.md``),
so ``scenario_from_dict(sc.to_dict()) == sc``; ``Scenario.replace(...)`` goes through the
same loader, so a changed value is refused exactly as it would be in a file.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ScenarioError
from ..geometry.obstacles import Obstacles
from ..geometry.workspace import Workspace
from ..model.modalities import ModalityModel
from ..settings import (
    ControllerSettings,
    DynamicsSettings,
    SafetySettings,
    SettingsGroup,
    ShadowSettings,
    WorkspaceSettings,
)
from .modalities import Modalities
from .profile import DesiredProfile

#: Per-unit array fields and their key in ``[[units]]``.
UNIT_FIELDS = {"initial_positions": "position", "max_speed": "max_speed", "G": "G", "A": "A",
               "k": "k", "radius": "radius", "max_acceleration": "max_acceleration",
               "tau": "tau"}
#: Per-objective fields and their key in ``[[objectives]]``.
OBJECTIVE_FIELDS = {"objective_positions": "position", "desired_profiles": "desired"}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario: units, objectives, obstacles, gains and simulation settings.

    Per-unit arrays have length n; positions are ``(n, 3)`` [m]. Two scenarios are equal
    when their documents (:meth:`to_dict`) are; ``source`` does not count.

    ``G``, ``A``, ``k`` ``(n,)`` and ``M`` are the single modality's parameters; with
    ``[[modalities]]`` (``modalities`` not None) ``G``, ``A``, ``k`` are NaN and the
    per-(modality, unit) values are in ``modalities.model``. ``desired_profiles`` holds
    one profile per task row (:attr:`task_pairs`): per objective without modalities.
    """

    name: str
    description: str
    dt: float
    duration: float
    controller: ControllerSettings
    shadows: ShadowSettings
    M: float
    G: NDArray[np.float64]
    A: NDArray[np.float64]
    k: NDArray[np.float64]
    max_speed: NDArray[np.float64]
    radius: NDArray[np.float64]
    max_acceleration: NDArray[np.float64]
    tau: NDArray[np.float64]
    initial_positions: NDArray[np.float64]
    objective_positions: NDArray[np.float64]
    desired_profiles: tuple[DesiredProfile, ...]
    obstacles: Obstacles = field(default_factory=Obstacles.empty)
    safety: SafetySettings = field(default_factory=SafetySettings)
    dynamics: DynamicsSettings = field(default_factory=DynamicsSettings)
    workspace: WorkspaceSettings = field(default_factory=WorkspaceSettings)
    modalities: Modalities | None = None
    source: str = "<memory>"

    @property
    def n_units(self) -> int:
        return int(self.initial_positions.shape[0])

    @property
    def n_objectives(self) -> int:
        return int(self.objective_positions.shape[0])

    @cached_property
    def work_area(self) -> Workspace:
        """The work area in force (``[workspace]``): the ground defaults to z = 0 when
        every unit's body starts above it and no objective lies below it (else there is
        none)."""
        ws = self.workspace
        ground = ws.ground
        if ground is None:
            lowest = min(float((self.initial_positions[:, 2] - self.radius).min()),
                         float(self.objective_positions[:, 2].min()))
            ground = 0.0 if lowest >= 0.0 else -np.inf
        inf = np.inf
        return Workspace(
            ground=float(ground), ceiling=inf if ws.ceiling is None else float(ws.ceiling),
            box=(-inf if ws.x_min is None else float(ws.x_min),
                 inf if ws.x_max is None else float(ws.x_max),
                 -inf if ws.y_min is None else float(ws.y_min),
                 inf if ws.y_max is None else float(ws.y_max)))

    @cached_property
    def capability_model(self) -> ModalityModel:
        """The coverage model: the declared modalities, or the implicit single one."""
        if self.modalities is not None:
            return self.modalities.model
        return ModalityModel.single_modality(self.G, self.A, self.k, self.M,
                                             self.n_objectives)

    @property
    def n_task(self) -> int:
        """P, the number of task rows: asked (objective, modality) pairs (= m without
        modalities)."""
        return len(self.desired_profiles)

    @property
    def task_pairs(self) -> tuple[tuple[int, str], ...]:
        """(objective index, modality name) of each task row, in task order; the name is
        ``""`` for the implicit single modality."""
        mdl = self.capability_model
        names = self.modalities.names if self.modalities is not None else ("",)
        return tuple((int(j), names[int(mu)])
                     for j, mu in zip(mdl.pair_objective, mdl.pair_modality, strict=True))

    def pair_key(self, p: int) -> str:
        """Key path of task row ``p``'s desired value (``objectives[2].desired.camera``)."""
        j, name = self.task_pairs[p]
        return f"objectives[{j}].desired" + (f".{name}" if name else "")

    def desired(self, time: float) -> NDArray[np.float64]:
        """Desired coverage Vd(t) of every task row, shape ``(P,)``."""
        return np.array([p.value(time) for p in self.desired_profiles])

    def desired_rate(self, time: float) -> NDArray[np.float64]:
        """dVd/dt at ``time``, shape ``(P,)`` [1/s]."""
        return np.array([p.rate(time) for p in self.desired_profiles])

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a document of the loader's schema (JSON-serialisable; stored
        with results): every per-unit value is written out."""
        modal = self.modalities
        if modal is None:
            # Python floats through tolist (a float() per value costs 20x more)
            units = [{"position": p, "max_speed": s, "G": g, "A": a, "k": kk, "radius": r,
                      "max_acceleration": acc, "tau": tau}
                     for p, s, g, a, kk, r, acc, tau in zip(*(
                         _floats(x) for x in (
                             self.initial_positions, self.max_speed, self.G, self.A,
                             self.k, self.radius, self.max_acceleration, self.tau)),
                         strict=True)]
            objectives = [{"position": o, "desired": prof.to_document()}
                          for o, prof in zip(_floats(self.objective_positions),
                                             self.desired_profiles, strict=True)]
        else:
            units = [{"position": [float(v) for v in p], "max_speed": float(s),
                      "radius": float(r), "max_acceleration": float(acc),
                      "tau": float(tau), "capabilities": modal.unit_table(i)}
                     for i, (p, s, r, acc, tau) in enumerate(zip(
                         self.initial_positions, self.max_speed, self.radius,
                         self.max_acceleration, self.tau, strict=True))]
            objectives = [{"position": [float(v) for v in o],
                           "desired": modal.desired_table(j, self.desired_profiles)}
                          for j, o in enumerate(self.objective_positions)]
        doc = {
            "name": self.name,
            "description": self.description,
            "sim": {"dt": float(self.dt), "duration": float(self.duration)},
            "controller": self.controller.as_dict(),
            "capability": {"M": float(self.M)},
            "shadows": self.shadows.as_dict(),
            "safety": self.safety.as_dict(),
            "dynamics": self.dynamics.as_dict(),
            "workspace": self.workspace.as_dict(),
            "units": units,
            "objectives": objectives,
            "obstacles": self.obstacles.to_tables(),
        }
        if modal is not None:
            doc["modalities"] = [kind.to_table() for kind in modal.kinds]
        return doc

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed, validated exactly like a file's values.

        Per-unit fields (``max_speed``, ``radius``, ``G``, ``A``, ``k``,
        ``max_acceleration``, ``tau``, ``initial_positions``) take a scalar or one value
        per unit;
        errors name the key of the equivalent file (``units[2].max_speed: must be > 0,
        got -1``). ``desired_profiles`` takes one profile per task row
        (:attr:`task_pairs`). The modalities are changed in the document:
        ``scenario_from_dict(sc.to_dict() ...)``.

        Raises:
            ScenarioError: an unknown field or an invalid value.
        """
        from .loader import scenario_from_dict

        doc = copy.deepcopy(self.to_dict())
        for name, value in changes.items():
            _apply(doc, name, value, self)
        return scenario_from_dict(doc, source=self.source)


def _listed(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


def _apply(doc: dict[str, Any], name: str, value: Any, sc: Scenario) -> None:
    """Write one record field into a document of the schema."""
    src = sc.source
    if name in ("name", "description"):
        doc[name] = value
    elif name in ("dt", "duration"):
        doc["sim"][name] = _listed(value)
    elif name == "M":
        doc["capability"]["M"] = _listed(value)
    elif name in ("controller", "shadows", "safety", "dynamics", "workspace"):
        if not isinstance(value, SettingsGroup):
            raise ScenarioError(src, name, f"expected a {type(getattr(sc, name)).__name__}, "
                                           f"got {type(value).__name__}")
        doc[name] = value.as_dict()
    elif name == "obstacles":
        if not isinstance(value, Obstacles):
            raise ScenarioError(src, name, f"expected Obstacles, got {type(value).__name__}")
        doc["obstacles"] = value.to_tables()
    elif name in UNIT_FIELDS:
        _per_member(doc["units"], UNIT_FIELDS[name], value, name, src,
                    vector=name == "initial_positions")
    elif name == "desired_profiles" and sc.modalities is not None:
        value = list(value) if isinstance(value, (list, tuple)) else [value] * sc.n_task
        if len(value) != sc.n_task:
            raise ScenarioError(src, name, f"expected {sc.n_task} values (one per task row "
                                           f"(objective, modality)), got {len(value)}")
        for j, tbl in enumerate(doc["objectives"]):
            tbl["desired"] = sc.modalities.desired_table(j, value)
    elif name in OBJECTIVE_FIELDS:
        key = OBJECTIVE_FIELDS[name]
        if key == "desired":
            value = [p.to_document() if isinstance(p, DesiredProfile) else p for p in value]
        _per_member(doc["objectives"], key, value, name, src, vector=key == "position")
    elif name == "source":
        pass  # kept: the copy reports errors against the same file
    elif name == "modalities":
        raise ScenarioError(src, name, "not changed by replace(): edit the document "
                                       "(scenario_from_dict on a changed sc.to_dict())")
    else:
        raise ScenarioError(src, name, "not a field of Scenario")


def _per_member(tables: list[dict[str, Any]], key: str, value: Any, name: str, src: str,
                vector: bool) -> None:
    value = _listed(value)
    count = len(tables)
    scalar = not isinstance(value, (list, tuple)) or (vector and value and not isinstance(
        value[0], (list, tuple)))
    values = [value] * count if scalar else list(value)
    if len(values) != count:
        raise ScenarioError(src, name, f"expected {count} values, got {len(values)}")
    for tbl, v in zip(tables, values, strict=True):
        tbl[key] = _listed(v)


def _floats(values: NDArray[np.float64]) -> list[Any]:
    """An array as (nested) lists of Python floats."""
    out: list[Any] = np.asarray(values, dtype=float).tolist()
    return out
