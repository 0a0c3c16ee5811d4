"""Scenario files (TOML): reading and validating them into a :class:`Scenario`.

The schema is documented in ``scenarios/README.md``; the settings tables are read
through their declarations (:mod:`capswarm_qp.settings`), the obstacles through the
shape registry. Every problem is reported as a
:class:`~capswarm_qp.errors.ScenarioError` naming the file and the key path, e.g.
``scenarios/x.toml: units[2].max_speed: must be > 0, got -1``.
"""

from __future__ import annotations

import io
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..document import DocumentReader, join
from ..errors import OptionError, ScenarioError
from ..files import read_regular
from ..geometry.obstacles import Obstacles
from ..settings import (
    FILE_GROUPS,
    CapabilitySettings,
    ControllerSettings,
    DynamicsSettings,
    SafetySettings,
    SettingError,
    SettingsGroup,
    ShadowSettings,
    SimSettings,
    UnitDefaults,
    WorkspaceSettings,
    check_value,
)
from .checks import check_geometry, warn_degenerate
from .layout import random_document
from .modalities import ModalityReader
from .names import name_problem, safe_name
from .record import Scenario

_TOP_KEYS = {"name", "description", "units", "swarm", "generate", "objectives",
             "obstacles", "modalities"} | {g.SECTION for g in FILE_GROUPS}
_SWARM_KEYS = {"positions", "max_speed"}
_GENERATE_KEYS = {"n_units", "n_objectives", "n_obstacles", "seed"}
#: Per-unit keys and the settings group that declares each (its default and bounds).
_UNIT_VALUES: dict[str, type[SettingsGroup]] = {
    "max_speed": UnitDefaults, "radius": UnitDefaults, "max_acceleration": UnitDefaults,
    "tau": DynamicsSettings, "G": CapabilitySettings,
    "A": CapabilitySettings, "k": CapabilitySettings}
_UNIT_KEYS = {"position", "capabilities"} | set(_UNIT_VALUES)
_OBJECTIVE_KEYS = {"position", "desired"}


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file.

    Args:
        path: A TOML file following ``scenarios/README.md``.

    Raises:
        ScenarioError: naming the file and the key for any invalid content.
    """
    path = Path(path)
    source = str(path)
    try:
        text = read_regular(path).decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "file not found") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:  # a folder, FIFO, device, an oversized or unreadable file
        raise ScenarioError(source, "", _reason(exc, path, "a TOML file")) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"not valid TOML: {exc}") from None
    return scenario_from_dict(doc, source=source, base_dir=path.parent, root=path.parent)


def scenario_from_dict(doc: dict[str, Any], source: str = "<memory>",
                       base_dir: Path | None = None, *, root: Path | None = None
                       ) -> Scenario:
    """Validate a parsed scenario document (same schema as the TOML file).

    Args:
        doc: The document.
        source: Where it came from, for the messages.
        base_dir: Folder that relative file paths are resolved against.
        root: Folder that every mesh file must lie in, symlinks resolved
            (:func:`load_scenario` passes the scenario file's folder); ``None``
            accepts any path, absolute ones too (a document from Python or a result).
    """
    r = DocumentReader(source, base_dir, root)
    if not isinstance(doc, dict):
        raise r.fail("", f"expected a table of scenario keys, got {type(doc).__name__}")
    r.keys(doc, _TOP_KEYS, "")
    if "generate" in doc:
        doc = _generated(r, doc)
    name = r.string(doc, "name", "", safe_name(Path(source).stem))
    why = name_problem(name)
    if why is not None:
        raise r.fail("name", why)
    description = r.string(doc, "description", "", "")
    sim = r.group(doc, SimSettings)
    ctrl = r.group(doc, ControllerSettings)
    cap = r.group(doc, CapabilitySettings)
    shadows = r.group(doc, ShadowSettings)
    safety = r.group(doc, SafetySettings)
    defaults = r.group(doc, UnitDefaults)
    dynamics = r.group(doc, DynamicsSettings)
    workspace = r.group(doc, WorkspaceSettings)
    modal = ModalityReader(r, doc, cap)

    if "swarm" in doc:
        if "units" in doc:
            raise r.fail("swarm", "give the units either as [[units]] or as [swarm], not both")
        units = _swarm_units(r, doc)
    else:
        units = r.array_of_tables(doc, "units")
    if not units:
        raise r.fail("units", "at least one [[units]] entry is required")
    per_unit = _unit_values(r, units, {"max_speed": defaults.max_speed,
                                       "radius": defaults.radius,
                                       "max_acceleration": defaults.max_acceleration,
                                       "tau": dynamics.tau, "G": cap.G, "A": cap.A,
                                       "k": cap.k})
    modal.read_units(units)

    objectives = r.array_of_tables(doc, "objectives")
    if not objectives:
        raise r.fail("objectives", "at least one [[objectives]] entry is required")
    opos, profiles = [], []
    for j, o in enumerate(objectives):
        p = f"objectives[{j}]"
        r.keys(o, _OBJECTIVE_KEYS, p)
        opos.append(r.vector(o, "position", p, 3))
        profiles += modal.read_desired(o, p, j)
    modalities = modal.record()
    if modalities is not None:  # the per-unit values are per modality
        for key in ("G", "A", "k"):
            per_unit[key] = np.full(len(units), np.nan)

    obstacles = Obstacles.parse(r, r.array_of_tables(doc, "obstacles"))
    sc = Scenario(
        name=name, description=description, dt=sim.dt, duration=sim.duration,
        controller=ctrl, shadows=shadows, M=cap.M, G=per_unit["G"], A=per_unit["A"],
        k=per_unit["k"], max_speed=per_unit["max_speed"], radius=per_unit["radius"],
        max_acceleration=per_unit["max_acceleration"], tau=per_unit["tau"],
        initial_positions=per_unit["position"], objective_positions=np.array(opos),
        desired_profiles=tuple(profiles), obstacles=obstacles, safety=safety,
        dynamics=dynamics, workspace=workspace, modalities=modalities, source=source,
    )
    check_geometry(r, sc)
    warn_degenerate(sc)
    return sc


def _unit_values(r: DocumentReader, units: list[dict[str, Any]], defaults: dict[str, float]
                 ) -> dict[str, NDArray[np.float64]]:
    """Per-unit arrays; each value follows the declaration of its default."""
    specs = {key: next((spec, kind) for name, spec, kind, _ in group.declarations()
                       if name == key) for key, group in _UNIT_VALUES.items()}
    out: dict[str, list[Any]] = {key: [] for key in _UNIT_KEYS}
    for i, u in enumerate(units):
        p = f"units[{i}]"
        r.keys(u, _UNIT_KEYS, p)
        out["position"].append(r.vector(u, "position", p, 3))
        for key, (spec, kind) in specs.items():
            if key not in u:
                out[key].append(defaults[key])
                continue
            try:
                out[key].append(check_value(spec, kind, u[key], join(p, key)))
            except SettingError as exc:
                raise r.fail(exc.key, exc.message) from None
    return {key: np.array(values, dtype=float) for key, values in out.items()}


def _generated(r: DocumentReader, doc: dict[str, Any]) -> dict[str, Any]:
    """Expand a ``[generate]`` table into units, objectives and obstacles."""
    for key in ("units", "swarm", "objectives", "obstacles", "modalities"):
        if key in doc:
            raise r.fail(key, "not allowed together with [generate] (it makes them)")
    gen = r.table(doc, "generate", "generate", _GENERATE_KEYS)
    n = int(r.number(gen, "n_units", "generate", integer=True, minimum=1))
    m = int(r.number(gen, "n_objectives", "generate", integer=True, minimum=1))
    c = int(r.number(gen, "n_obstacles", "generate", 0, integer=True, minimum=0))
    seed = int(r.number(gen, "seed", "generate", 0, integer=True, minimum=0))
    try:
        made = random_document(n, m, c, seed)
    except OptionError as exc:
        raise r.fail("generate", str(exc)) from None
    out = {key: value for key, value in doc.items() if key != "generate"}
    for key in ("units", "objectives", "obstacles"):
        out[key] = made[key]
    return out


def _swarm_units(r: DocumentReader, doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Units from ``[swarm] positions = "file.npy"`` (an (n, 3) array, path relative to
    the scenario file) and an optional ``max_speed`` (a number or an (n,) .npy file)."""
    sw = r.table(doc, "swarm", "swarm", _SWARM_KEYS)
    if "positions" not in sw:
        raise r.fail("swarm.positions", "missing required key")
    pos = _npy(r, sw["positions"], "swarm.positions")
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
        raise r.fail("swarm.positions", f"expected an (n, 3) array, got shape {pos.shape}")
    units: list[dict[str, Any]] = [{"position": [float(v) for v in p]} for p in pos]
    if "max_speed" in sw:
        value = sw["max_speed"]
        if isinstance(value, str):
            vmax = _npy(r, value, "swarm.max_speed")
            if vmax.shape != (pos.shape[0],):
                raise r.fail("swarm.max_speed", f"expected an ({pos.shape[0]},) array, got "
                             f"shape {vmax.shape}")
        else:
            vmax = np.full(pos.shape[0], r.check_number(value, "swarm.max_speed",
                                                        positive=True))
        for u, v in zip(units, vmax, strict=True):
            u["max_speed"] = float(v)
    return units


def _npy(r: DocumentReader, value: Any, key: str) -> NDArray[np.float64]:
    if not isinstance(value, str):
        raise r.fail(key, f"expected the path of a .npy file, got {type(value).__name__}")
    path = (r.base_dir / value) if r.base_dir is not None else Path(value)
    try:
        data = read_regular(path)
    except FileNotFoundError:
        raise r.fail(key, f"file not found: {path}") from None
    except OSError as exc:  # a folder, FIFO, device, an oversized or unreadable file
        raise r.fail(key, f"{path}: {_reason(exc, path, 'a .npy file')}") from None
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise r.fail(key, f"not a readable .npy file: {path} ({exc})") from None
    if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
        raise r.fail(key, f"expected a numeric array in {path}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise r.fail(key, f"{path} holds NaN or infinite values")
    return arr


def _reason(exc: OSError, path: Path, expected: str) -> str:
    """Why ``path`` could not be read, without repeating the path."""
    text = str(exc)
    prefix = f"{path}: "
    text = text[len(prefix):] if text.startswith(prefix) else (exc.strerror or text)
    return text.replace("expected a regular file", f"expected {expected}").replace(
        "expected a file", f"expected {expected}")
