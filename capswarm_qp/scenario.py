"""Scenario files (TOML): schema, validation and the :class:`Scenario` record.

The schema is documented in ``scenarios/README.md``. Every problem is reported as a
:class:`~capswarm_qp.errors.ScenarioError` naming the file and the key path, e.g.
``scenarios/x.toml: units[2].max_speed: must be > 0, got -1``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import CapswarmWarning, ScenarioError
from .geometry import Cylinders, neighbour_pairs

# Defaults of every optional setting (the paper's values where it gives one).
DEFAULTS: dict[str, dict[str, Any]] = {
    "sim": {"dt": 0.01, "duration": 60.0},
    "controller": {
        "K": 0.2,
        "K_N": 1000.0,
        "rho": 0.5,
        "obstacle_rho": None,  # None: same as rho
        "objective_rho": None,  # None: same as rho
        "max_iterations": 500,
        "speed_tolerance": 1e-6,
        "promote": True,
        "promote_distance": 0.3,
        "promote_ratio": 0.05,
        "rcond": 1e-12,
        "feed_forward": True,
    },
    "capability": {"G": 1.0, "A": 0.3, "k": 1.0, "M": 2.0},
    "shadows": {"enabled": True, "widening": 0.1, "offset": 0.05},
    "defaults": {"max_speed": 1.0, "radius": 0.1},
    "safety": {"d_safe": 0.05, "gamma": 5.0, "detection": 1.0, "objective_radius": 0.1},
}

_TOP_KEYS = {"name", "description", "sim", "controller", "capability", "shadows", "defaults",
             "safety", "units", "swarm", "generate", "objectives", "obstacles"}
_SWARM_KEYS = {"positions", "max_speed"}
_GENERATE_KEYS = {"n_units", "n_objectives", "n_obstacles", "seed"}
_UNIT_KEYS = {"position", "max_speed", "G", "A", "k", "radius"}
_OBJECTIVE_KEYS = {"position", "desired"}
_OBSTACLE_TYPES = {"cylinder": {"type", "center", "radius"}}


@dataclass(frozen=True)
class DesiredProfile:
    """Desired coverage of one objective: piecewise linear in time, held at both ends.

    Attributes:
        times: Strictly increasing breakpoints [s], shape ``(b,)`` (``b >= 1``).
        values: Desired coverage at each breakpoint, shape ``(b,)``.
    """

    times: NDArray[np.float64]
    values: NDArray[np.float64]

    @property
    def constant(self) -> bool:
        return bool(self.values.size == 1 or np.all(self.values == self.values[0]))

    def value(self, t: float) -> float:
        return float(np.interp(t, self.times, self.values))

    def rate(self, t: float) -> float:
        """dVd/dt [1/s]: the slope of the segment containing t (0 outside the ramps)."""
        if self.times.size < 2:
            return 0.0
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i < 0 or i >= self.times.size - 1:
            return 0.0
        return float((self.values[i + 1] - self.values[i]) / (self.times[i + 1] - self.times[i]))


@dataclass(frozen=True)
class ShadowSettings:
    """Line-of-sight field settings: enabled, ``widening`` [rad], ``offset`` [rad]."""

    enabled: bool = True
    widening: float = 0.1
    offset: float = 0.05


@dataclass(frozen=True)
class SafetySettings:
    """Distance constraints of the qp backend (first-order control barrier functions).

    Attributes:
        d_safe: Smallest allowed surface gap between bodies [m].
        gamma: Barrier rate [1/s]: n . qdot >= -gamma (d - d_safe).
        detection: Rows are made for pairs whose surface gap is below this [m].
        objective_radius: Radius of each objective's keep-out sphere [m].
    """

    d_safe: float = 0.05
    gamma: float = 5.0
    detection: float = 1.0
    objective_radius: float = 0.1


@dataclass(frozen=True)
class ControllerSettings:
    """Gains and options of the paper's controller (see ``formulations/pinv.md``).

    Attributes:
        K: Task gain [1/s].
        K_N: Null-space gain [m^3/s] (multiplies fields in 1/m^2).
        rho: Range of unit-unit repulsion [m].
        obstacle_rho: Range of obstacle repulsion, from the surface [m].
        objective_rho: Range of objective repulsion [m].
        max_iterations: Cap of the iterative speed correction.
        speed_tolerance: Relative speed excess accepted as converged [-].
        promote: Whether avoidance may be promoted to the primary task.
        promote_distance: Critical distance for promotion [m].
        promote_ratio: Null-space ratio below which the projection "vanishes" [-].
        rcond: Relative eigenvalue cut-off of J J^T for the truncated inverse [-].
        feed_forward: Whether the task includes dVd/dt (eq. 6, 9).
    """

    K: float = 0.2
    K_N: float = 1000.0
    rho: float = 0.5
    obstacle_rho: float = 0.5
    objective_rho: float = 0.5
    max_iterations: int = 500
    speed_tolerance: float = 1e-6
    promote: bool = True
    promote_distance: float = 0.3
    promote_ratio: float = 0.05
    rcond: float = 1e-12
    feed_forward: bool = True


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: units, objectives, obstacles, gains and simulation settings.

    Per-unit arrays have length n; positions are ``(n, 3)`` [m].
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
    initial_positions: NDArray[np.float64]
    objective_positions: NDArray[np.float64]
    desired_profiles: tuple[DesiredProfile, ...]
    obstacles: Cylinders = field(default_factory=Cylinders.empty)
    safety: SafetySettings = field(default_factory=SafetySettings)
    source: str = "<memory>"

    @property
    def n_units(self) -> int:
        return int(self.initial_positions.shape[0])

    @property
    def n_objectives(self) -> int:
        return int(self.objective_positions.shape[0])

    def desired(self, t: float) -> NDArray[np.float64]:
        """Desired coverage Vd(t), shape ``(m,)``."""
        return np.array([p.value(t) for p in self.desired_profiles])

    def desired_rate(self, t: float) -> NDArray[np.float64]:
        """dVd/dt at t, shape ``(m,)`` [1/s]."""
        return np.array([p.rate(t) for p in self.desired_profiles])

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated like a file's values)."""
        sc = dataclasses.replace(self, **changes)
        _check_numbers(sc)
        return sc

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description of the scenario (stored with results)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "sim": {"dt": self.dt, "duration": self.duration},
            "controller": dataclasses.asdict(self.controller),
            "shadows": dataclasses.asdict(self.shadows),
            "safety": dataclasses.asdict(self.safety),
            "capability": {"M": self.M, "G": self.G.tolist(), "A": self.A.tolist(),
                           "k": self.k.tolist()},
            "units": {"position": self.initial_positions.tolist(),
                      "max_speed": self.max_speed.tolist(), "radius": self.radius.tolist()},
            "objectives": {
                "position": self.objective_positions.tolist(),
                "desired": [[p.times.tolist(), p.values.tolist()] for p in self.desired_profiles],
            },
            "obstacles": {"type": "cylinder", "center": self.obstacles.centers.tolist(),
                          "radius": self.obstacles.radii.tolist()},
        }


def _check_numbers(sc: Scenario) -> None:
    src = sc.source
    for key, value in (("sim.dt", sc.dt), ("sim.duration", sc.duration)):
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(src, key, f"must be a finite number > 0, got {value!r}")


class _Reader:
    """Typed access to a parsed TOML document, with errors naming file and key path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(self.source, key, message)

    def table(self, doc: dict[str, Any], key: str, path: str, allowed: set[str]) -> dict[str, Any]:
        value = doc.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a table, got {_kind(value)}")
        self.keys(value, allowed, path)
        return value

    def keys(self, tbl: dict[str, Any], allowed: set[str], path: str) -> None:
        for key in tbl:
            if key not in allowed:
                hint = ", ".join(sorted(allowed))
                raise self.fail(_join(path, key), f"unknown key (expected one of: {hint})")

    def array_of_tables(self, doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"expected an array of tables ([[{key}]]), got {_kind(value)}")
        return value

    def number(
        self,
        tbl: dict[str, Any],
        key: str,
        path: str,
        default: Any = ...,
        *,
        positive: bool = False,
        minimum: float | None = None,
        integer: bool = False,
    ) -> float:
        full = _join(path, key)
        if key not in tbl:
            if default is ...:
                raise self.fail(full, "missing required key")
            return default
        return self.check_number(tbl[key], full, positive=positive, minimum=minimum,
                                 integer=integer)

    def check_number(self, value: Any, full: str, *, positive: bool = False,
                     minimum: float | None = None, integer: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(full, f"expected a number, got {_kind(value)} {value!r}")
        if integer and not isinstance(value, int):
            raise self.fail(full, f"expected an integer, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(full, f"must be finite, got {value!r}")
        if positive and value <= 0:
            raise self.fail(full, f"must be > 0, got {_fmt(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(full, f"must be >= {_fmt(minimum)}, got {_fmt(value)}")
        return value

    def boolean(self, tbl: dict[str, Any], key: str, path: str, default: bool) -> bool:
        if key not in tbl:
            return default
        value = tbl[key]
        if not isinstance(value, bool):
            raise self.fail(_join(path, key), f"expected true or false, got {_kind(value)}")
        return value

    def string(self, tbl: dict[str, Any], key: str, path: str, default: str) -> str:
        if key not in tbl:
            return default
        value = tbl[key]
        if not isinstance(value, str):
            raise self.fail(_join(path, key), f"expected a string, got {_kind(value)}")
        return value

    def vector(self, tbl: dict[str, Any], key: str, path: str, length: int) -> NDArray[np.float64]:
        full = _join(path, key)
        if key not in tbl:
            raise self.fail(full, "missing required key")
        value = tbl[key]
        if not isinstance(value, list):
            raise self.fail(full, f"expected an array of {length} numbers, got {_kind(value)}")
        if len(value) != length:
            raise self.fail(full, f"expected {length} coordinates, got {len(value)}")
        return np.array([self.check_number(v, f"{full}[{i}]") for i, v in enumerate(value)])


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _kind(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def _fmt(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() else repr(x)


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
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "file not found") from None
    except IsADirectoryError:
        raise ScenarioError(source, "", "is a directory, expected a TOML file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise ScenarioError(source, "", f"cannot read: {exc.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"not valid TOML: {exc}") from None
    return scenario_from_dict(doc, source=source, base_dir=path.parent)


def scenario_from_dict(doc: dict[str, Any], source: str = "<memory>",
                       base_dir: Path | None = None) -> Scenario:
    """Validate a parsed scenario document (same schema as the TOML file)."""
    r = _Reader(source)
    r.keys(doc, _TOP_KEYS, "")
    if "generate" in doc:
        doc = _generated(r, doc)
    name = r.string(doc, "name", "", Path(source).stem)
    description = r.string(doc, "description", "", "")

    sim = r.table(doc, "sim", "sim", set(DEFAULTS["sim"]))
    dt = r.number(sim, "dt", "sim", DEFAULTS["sim"]["dt"], positive=True)
    duration = r.number(sim, "duration", "sim", DEFAULTS["sim"]["duration"], positive=True)

    c = r.table(doc, "controller", "controller", set(DEFAULTS["controller"]))
    dc = DEFAULTS["controller"]
    rho = r.number(c, "rho", "controller", dc["rho"], positive=True)
    ctrl = ControllerSettings(
        K=r.number(c, "K", "controller", dc["K"], positive=True),
        K_N=r.number(c, "K_N", "controller", dc["K_N"], minimum=0.0),
        rho=rho,
        obstacle_rho=r.number(c, "obstacle_rho", "controller", rho, positive=True),
        objective_rho=r.number(c, "objective_rho", "controller", rho, positive=True),
        max_iterations=int(r.number(c, "max_iterations", "controller", dc["max_iterations"],
                                    minimum=0, integer=True)),
        speed_tolerance=r.number(c, "speed_tolerance", "controller", dc["speed_tolerance"],
                                 minimum=0.0),
        promote=r.boolean(c, "promote", "controller", dc["promote"]),
        promote_distance=r.number(c, "promote_distance", "controller", dc["promote_distance"],
                                  minimum=0.0),
        promote_ratio=r.number(c, "promote_ratio", "controller", dc["promote_ratio"],
                               minimum=0.0),
        rcond=r.number(c, "rcond", "controller", dc["rcond"], positive=True),
        feed_forward=r.boolean(c, "feed_forward", "controller", dc["feed_forward"]),
    )
    if ctrl.speed_tolerance >= 1.0:
        raise r.fail("controller.speed_tolerance", f"must be < 1, got {ctrl.speed_tolerance}")
    if ctrl.promote_ratio >= 1.0:
        raise r.fail("controller.promote_ratio", f"must be < 1, got {ctrl.promote_ratio}")

    cap = r.table(doc, "capability", "capability", set(DEFAULTS["capability"]))
    dcap = DEFAULTS["capability"]
    G0 = r.number(cap, "G", "capability", dcap["G"], positive=True)
    A0 = r.number(cap, "A", "capability", dcap["A"], positive=True)
    k0 = r.number(cap, "k", "capability", dcap["k"], positive=True)
    M = r.number(cap, "M", "capability", dcap["M"], minimum=1.0)

    sh = r.table(doc, "shadows", "shadows", set(DEFAULTS["shadows"]))
    dsh = DEFAULTS["shadows"]
    shadows = ShadowSettings(
        enabled=r.boolean(sh, "enabled", "shadows", dsh["enabled"]),
        widening=r.number(sh, "widening", "shadows", dsh["widening"], minimum=0.0),
        offset=r.number(sh, "offset", "shadows", dsh["offset"]),
    )
    if shadows.widening >= 0.5 * np.pi or abs(shadows.offset) >= 0.5 * np.pi:
        raise r.fail("shadows", "widening and |offset| must be < pi/2 rad")

    sf = r.table(doc, "safety", "safety", set(DEFAULTS["safety"]))
    dsf = DEFAULTS["safety"]
    safety = SafetySettings(
        d_safe=r.number(sf, "d_safe", "safety", dsf["d_safe"], minimum=0.0),
        gamma=r.number(sf, "gamma", "safety", dsf["gamma"], positive=True),
        detection=r.number(sf, "detection", "safety", dsf["detection"], positive=True),
        objective_radius=r.number(sf, "objective_radius", "safety", dsf["objective_radius"],
                                  minimum=0.0),
    )
    if safety.detection <= safety.d_safe:
        raise r.fail("safety.detection", f"must be > d_safe ({safety.d_safe}), "
                     f"got {safety.detection}")

    de = r.table(doc, "defaults", "defaults", set(DEFAULTS["defaults"]))
    vmax0 = r.number(de, "max_speed", "defaults", DEFAULTS["defaults"]["max_speed"],
                     positive=True)
    rad0 = r.number(de, "radius", "defaults", DEFAULTS["defaults"]["radius"], positive=True)

    if "swarm" in doc:
        if "units" in doc:
            raise r.fail("swarm", "give the units either as [[units]] or as [swarm], not both")
        units = _swarm_units(r, doc, base_dir)
    else:
        units = r.array_of_tables(doc, "units")
    if not units:
        raise r.fail("units", "at least one [[units]] entry is required")
    pos, G, A, k, vmax, radius = [], [], [], [], [], []
    for i, u in enumerate(units):
        p = f"units[{i}]"
        r.keys(u, _UNIT_KEYS, p)
        pos.append(r.vector(u, "position", p, 3))
        vmax.append(r.number(u, "max_speed", p, vmax0, positive=True))
        G.append(r.number(u, "G", p, G0, positive=True))
        A.append(r.number(u, "A", p, A0, positive=True))
        k.append(r.number(u, "k", p, k0, positive=True))
        radius.append(r.number(u, "radius", p, rad0, positive=True))

    objectives = r.array_of_tables(doc, "objectives")
    if not objectives:
        raise r.fail("objectives", "at least one [[objectives]] entry is required")
    opos, profiles = [], []
    for j, o in enumerate(objectives):
        p = f"objectives[{j}]"
        r.keys(o, _OBJECTIVE_KEYS, p)
        opos.append(r.vector(o, "position", p, 3))
        profiles.append(_desired(r, o, p))

    obstacles = r.array_of_tables(doc, "obstacles")
    centers, radii = [], []
    for c_i, ob in enumerate(obstacles):
        p = f"obstacles[{c_i}]"
        kind = ob.get("type", None)
        if kind is None:
            raise r.fail(f"{p}.type", "missing required key")
        if kind not in _OBSTACLE_TYPES:
            raise r.fail(f"{p}.type", f"unknown obstacle type {kind!r} (expected one of: "
                         f"{', '.join(sorted(_OBSTACLE_TYPES))})")
        r.keys(ob, _OBSTACLE_TYPES[kind], p)
        centers.append(r.vector(ob, "center", p, 2))
        radii.append(r.number(ob, "radius", p, positive=True))
    cyl = Cylinders(np.array(centers).reshape(-1, 2), np.array(radii, dtype=float))

    sc = Scenario(
        name=name, description=description, dt=dt, duration=duration, controller=ctrl,
        shadows=shadows, M=M, G=np.array(G), A=np.array(A), k=np.array(k),
        max_speed=np.array(vmax), radius=np.array(radius),
        initial_positions=np.array(pos), objective_positions=np.array(opos),
        desired_profiles=tuple(profiles), obstacles=cyl, safety=safety, source=source,
    )
    _check_geometry(r, sc)
    _warn_degenerate(sc)
    return sc


def _warn_degenerate(sc: Scenario) -> None:
    """Warn (CapswarmWarning) about valid but degenerate set-ups; see scenarios/README.md."""
    src = sc.source
    total = float(sc.G.sum())
    for j, prof in enumerate(sc.desired_profiles):
        peak = float(prof.values.max())
        if peak > total:
            warnings.warn(f"{src}: objectives[{j}].desired: {peak:g} exceeds the swarm's total "
                          f"capability sum(G) = {total:g}: it cannot be reached (V saturates "
                          f"below it)", CapswarmWarning, stacklevel=3)
    if sc.n_objectives > 3 * sc.n_units:
        warnings.warn(f"{src}: {sc.n_objectives} objectives for {3 * sc.n_units} coordinates: "
                      f"J has more rows than columns; the task is met in the least-squares "
                      f"sense (truncated pseudoinverse)", CapswarmWarning, stacklevel=3)
    O = sc.objective_positions
    if sc.n_objectives > 1:
        dup = neighbour_pairs(O, 1e-9)
        if dup.size:
            a, b = sorted(dup[0])
            warnings.warn(f"{src}: objectives[{a}] and objectives[{b}] are at the same point: J "
                          f"loses rank; unless their desired values are equal the task is met "
                          f"in the least-squares sense", CapswarmWarning, stacklevel=3)


def _generated(r: _Reader, doc: dict[str, Any]) -> dict[str, Any]:
    """Expand a ``[generate]`` table into units, objectives and obstacles."""
    from .generate import random_document

    for key in ("units", "swarm", "objectives", "obstacles"):
        if key in doc:
            raise r.fail(key, "not allowed together with [generate] (it makes them)")
    gen = r.table(doc, "generate", "generate", _GENERATE_KEYS)
    n = int(r.number(gen, "n_units", "generate", integer=True, minimum=1))
    m = int(r.number(gen, "n_objectives", "generate", integer=True, minimum=1))
    c = int(r.number(gen, "n_obstacles", "generate", 0, integer=True, minimum=0))
    seed = int(r.number(gen, "seed", "generate", 0, integer=True, minimum=0))
    try:
        made = random_document(n, m, c, seed)
    except ValueError as exc:
        raise r.fail("generate", str(exc)) from None
    out = {key: value for key, value in doc.items() if key != "generate"}
    for key in ("units", "objectives", "obstacles"):
        out[key] = made[key]
    return out


def _swarm_units(r: _Reader, doc: dict[str, Any], base_dir: Path | None) -> list[dict[str, Any]]:
    """Units from ``[swarm] positions = "file.npy"`` (an (n, 3) array, path relative to
    the scenario file) and an optional ``max_speed`` (a number or an (n,) .npy file)."""
    sw = r.table(doc, "swarm", "swarm", _SWARM_KEYS)
    if "positions" not in sw:
        raise r.fail("swarm.positions", "missing required key")
    pos = _npy(r, sw["positions"], "swarm.positions", base_dir)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
        raise r.fail("swarm.positions", f"expected an (n, 3) array, got shape {pos.shape}")
    units: list[dict[str, Any]] = [{"position": [float(v) for v in p]} for p in pos]
    if "max_speed" in sw:
        value = sw["max_speed"]
        if isinstance(value, str):
            vmax = _npy(r, value, "swarm.max_speed", base_dir)
            if vmax.shape != (pos.shape[0],):
                raise r.fail("swarm.max_speed", f"expected an ({pos.shape[0]},) array, got "
                             f"shape {vmax.shape}")
        else:
            vmax = np.full(pos.shape[0], r.check_number(value, "swarm.max_speed",
                                                        positive=True))
        for u, v in zip(units, vmax, strict=True):
            u["max_speed"] = float(v)
    return units


def _npy(r: _Reader, value: Any, key: str, base_dir: Path | None) -> NDArray[np.float64]:
    if not isinstance(value, str):
        raise r.fail(key, f"expected the path of a .npy file, got {_kind(value)}")
    path = (base_dir / value) if base_dir is not None else Path(value)
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise r.fail(key, f"file not found: {path}") from None
    except (ValueError, OSError, EOFError) as exc:
        raise r.fail(key, f"not a readable .npy file: {path} ({exc})") from None
    if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
        raise r.fail(key, f"expected a numeric array in {path}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise r.fail(key, f"{path} holds NaN or infinite values")
    return arr


def _desired(r: _Reader, o: dict[str, Any], path: str) -> DesiredProfile:
    full = f"{path}.desired"
    if "desired" not in o:
        raise r.fail(full, "missing required key")
    value = o["desired"]
    if isinstance(value, list):
        if not value:
            raise r.fail(full, "expected a number or an array of [time, value] pairs, got []")
        times, values = [], []
        for b, pair in enumerate(value):
            if not isinstance(pair, list) or len(pair) != 2:
                raise r.fail(f"{full}[{b}]", f"expected a [time, value] pair, got {pair!r}")
            times.append(r.check_number(pair[0], f"{full}[{b}][0]", minimum=0.0))
            values.append(r.check_number(pair[1], f"{full}[{b}][1]", minimum=0.0))
        if np.any(np.diff(times) <= 0):
            raise r.fail(full, "times must be strictly increasing")
        return DesiredProfile(np.array(times), np.array(values))
    v = r.check_number(value, full, minimum=0.0)
    return DesiredProfile(np.array([0.0]), np.array([v]))


def _check_geometry(r: _Reader, sc: Scenario) -> None:
    q = sc.initial_positions
    if sc.obstacles.count:
        d, _ = sc.obstacles.surface_distance(q)
        bad = np.argwhere(d < sc.radius[:, None])
        if bad.size:
            i, c = bad[0]
            raise r.fail(f"units[{i}].position", f"unit body (radius {_fmt(sc.radius[i])}) "
                         f"starts inside or touching obstacles[{c}]")
        d_o, _ = sc.obstacles.surface_distance(sc.objective_positions)
        bad = np.argwhere(d_o <= 0.0)
        if bad.size:
            j, c = bad[0]
            raise r.fail(f"objectives[{j}].position", f"lies inside obstacles[{c}]")
    pairs = neighbour_pairs(q, 2.0 * float(sc.radius.max()))
    if pairs.size:
        dist = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1)
        overlap = dist < sc.radius[pairs[:, 0]] + sc.radius[pairs[:, 1]]
        if overlap.any():
            i, j = pairs[np.argmax(overlap)]
            i, j = min(i, j), max(i, j)
            raise r.fail(f"units[{j}].position", f"unit starts on units[{i}] (centres "
                         f"{dist[np.argmax(overlap)]:.3g} m apart, bodies overlap)")
    diff = q[None, :, :] - sc.objective_positions[:, None, :]
    dist = np.linalg.norm(diff, axis=2)
    bad = np.argwhere(dist < sc.radius[None, :])
    if bad.size:
        j, i = bad[0]
        raise r.fail(f"units[{i}].position", f"unit starts on objectives[{j}]")
