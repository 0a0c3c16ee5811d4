"""The settings of a scenario file: one frozen dataclass per table, each setting declared
once with its default, unit, bounds and help (``scenarios/README.md`` shows the table)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ..registry import PLANTS
from .spec import SettingError, SettingsGroup, setting
from .timegrid import step_count

HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class SimSettings(SettingsGroup):
    """``[sim]``: time step and length of a run."""

    SECTION: ClassVar[str] = "sim"
    dt: float = setting(0.01, "s", "time step of the closed loop (forward Euler)",
                        low=0.0, low_open=True)
    duration: float = setting(60.0, "s", "length of a run", low=0.0, low_open=True)

    def cross_check(self, prefix: str = "") -> None:
        """A run is a whole number of steps (:func:`.timegrid.step_count`)."""
        step_count(self.duration, self.dt, prefix)


@dataclass(frozen=True)
class ControllerSettings(SettingsGroup):
    """``[controller]``: gains and options of the paper's law (``formulations/pinv.md``)."""

    SECTION: ClassVar[str] = "controller"
    K: float = setting(0.2, "1/s", "task gain (paper 0.2)", low=0.0, low_open=True)
    K_N: float = setting(1000.0, "m^3/s", "null-space gain, multiplies fields in 1/m^2 "
                         "(paper 1000)", low=0.0)
    rho: float = setting(0.5, "m", "range of unit-unit repulsion (paper 0.5)", low=0.0,
                         low_open=True)
    obstacle_rho: float = setting(None, "m", "range of obstacle repulsion, from the "
                                         "surface", low=0.0, low_open=True,
                                         none_means="same as rho")
    obstacle_reach: float | None = setting(
        None, "m", "the obstacle repulsion acts only this far beyond a unit's body and "
        "margin (within r_i + d_safe + obstacle_reach of a surface) when that is nearer "
        "than obstacle_rho: the repulsion is a wall at its range, so gaps narrower than "
        "twice the range close", low=0.0, none_means="paper: off; smooth: 0.1")
    sidestep: float | None = setting(
        None, "-", "gain of the sidestep to the right of the task's pull that an avoidance "
        "push opposing it adds (breaks a head-on standstill)", low=0.0,
        none_means="paper: 0 (off); smooth: 1")
    leash: float | None = setting(
        None, "m", "a unit farther than this from every objective is pulled back toward "
        "the nearest one, at up to its speed limit 1 m beyond", low=0.0, low_open=True,
        none_means="paper: off; smooth: the farthest start's distance to its nearest "
        "objective plus 1 m")
    objective_rho: float = setting(None, "m", "range of objective repulsion",
                                          low=0.0, low_open=True, none_means="same as rho")
    max_iterations: int = setting(500, "-", "cap of the speed-correction loop (the paper's "
                                  "alternating correction)", low=0)
    speed_tolerance: float = setting(1e-6, "-", "relative speed excess accepted as "
                                     "converged", low=0.0, high=1.0, high_open=True)
    promote: bool = setting(True, "", "avoidance may be promoted to the primary task")
    promote_distance: float = setting(0.3, "m", "critical clearance for promotion", low=0.0)
    promote_ratio: float = setting(0.05, "-", "null-space ratio that counts as vanished",
                                   low=0.0, high=1.0, high_open=True)
    rcond: float = setting(1e-12, "-", "eigenvalue cut-off of J J^T (truncated inverse)",
                           low=0.0, low_open=True)
    feed_forward: bool = setting(True, "", "include dVd/dt in the task (eq. 6, 9)")
    law: str = setting("smooth", "", "'paper': eq. 7-9 as printed; 'smooth': repulsion that "
                       "cannot overshoot in one step, shadow push clipped at the speed limit "
                       "and continuous, rate-limited commands", choices=("smooth", "paper"))
    K_R: float | None = setting(None, "m^3/s", "gain of the repulsion fields v_r, v_c, v_o",
                                low=0.0, none_means="K_N")
    rate_limit: bool | None = setting(None, "", "limit each command's change to "
                                      "max_acceleration * dt",
                                      none_means="false")
    speed_correction: str | None = setting(
        None, "", "how the pinv law corrects a command over its limits: 'alternating' "
        "(the paper's iteration, Section III.B.3) or 'nearest' (the command nearest "
        "eq. 9's within the limits, by Newton on the m-dimensional dual)",
        choices=("alternating", "nearest"),
        none_means="paper: alternating; smooth: nearest")

    def __post_init__(self) -> None:
        # None (the declared default) means "same as rho": resolved once, so the record
        # always holds numbers (K_R and rate_limit stay None: "as the law says")
        for name in ("obstacle_rho", "objective_rho"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, self.rho)

    @property
    def rate_limited(self) -> bool:
        """Whether commands are rate limited (``rate_limit``, or the law's choice)."""
        return self.law == "smooth" if self.rate_limit is None else bool(self.rate_limit)

    @property
    def correction(self) -> str:
        """The pinv law's speed correction in force (``speed_correction``, or the law's
        choice): ``"alternating"`` or ``"nearest"``."""
        if self.speed_correction is not None:
            return str(self.speed_correction)
        return "nearest" if self.law == "smooth" else "alternating"


@dataclass(frozen=True)
class CapabilitySettings(SettingsGroup):
    """``[capability]``: defaults of eq. 1 for every unit (``M`` is scenario-wide)."""

    SECTION: ClassVar[str] = "capability"
    G: float = setting(1.0, "capability", "peak capability (at d = k)", low=0.0,
                       low_open=True)
    A: float = setting(0.3, "1/m", "decay of the far tail", low=0.0, low_open=True)
    k: float = setting(1.0, "m", "distance of peak capability", low=0.0, low_open=True)
    M: float = setting(2.0, "-", "exponent of the near branch (scenario-wide)", low=1.0)


@dataclass(frozen=True)
class ShadowSettings(SettingsGroup):
    """``[shadows]``: the line-of-sight escape field, eq. 8."""

    SECTION: ClassVar[str] = "shadows"
    enabled: bool = setting(True, "", "line-of-sight (shadow) escape on")
    widening: float = setting(0.1, "rad", "added to each shadow edge (paper: 'slightly')",
                              low=0.0, high=HALF_PI, high_open=True)
    offset: float = setting(0.05, "rad", "alpha_o from the shadow centre (paper: "
                            "'slightly to one side')", low=-HALF_PI, low_open=True,
                            high=HALF_PI, high_open=True)
    blend: float | None = setting(None, "rad", "half-width of the band around alpha_o in "
                                  "which the two escape pushes are blended", low=0.0,
                                  high=HALF_PI, high_open=True,
                                  none_means="paper: 0; smooth: 0.05")
    occlusion: bool = setting(False, "", "occlusion-aware coverage (experimental): a unit "
                              "counts toward an objective only as far as it sees it, "
                              "V_j = sum_i vis_ij f_ij, vis fading from 1 on the widened "
                              "shadow edge to 0 on the real one")
    escape: str | None = setting(None, "", "direction of the shadow push: 'axis' "
                                 "(eq. 8: across the shadow's mid axis), 'tangent' "
                                 "(around the objective, across the unit's own ray: the "
                                 "distance to the objective is kept) or 'geodesic' (down "
                                 "the path distance, around the obstacles, to the nearest "
                                 "point that sees every objective the unit serves)",
                                 choices=("axis", "tangent", "geodesic"),
                                 none_means="paper: axis; smooth: geodesic")
    serving_share: float | None = setting(
        None, "-", "share of an objective's coverage from which a unit gets that "
        "objective's full shadow push; below it the push fades to 0 with the share "
        "(smoothstep), so a unit that serves nothing is pushed nowhere", low=0.0,
        high=1.0, none_means="paper: 0 (every unit, full push); smooth: 0.05")
    priority: float | None = setting(
        None, "-", "sight priority gamma (0: off): a unit's motion weighs 1 + gamma b^2 in "
        "the task's metric, b its sight escape (or the other units' push) over a share of "
        "its speed limit, so a blind unit that serves escapes first and the others take "
        "over its share of the task", low=0.0,
        none_means="paper: 0 (off); smooth: 100")


#: The smooth law's blend of the two shadow pushes around alpha_o [rad].
STABLE_BLEND = 0.05


def shadow_blend(shadows: ShadowSettings, controller: ControllerSettings) -> float:
    """The blend half-width in force [rad] (``formulations/smooth_commands.md``)."""
    if shadows.blend is not None:
        return float(shadows.blend)
    return STABLE_BLEND if controller.law == "smooth" else 0.0


#: The smooth law's share of an objective's coverage from which the shadow push is full.
STABLE_SERVING_SHARE = 0.05
#: The smooth law's sight priority gamma [-].
STABLE_SIGHT_PRIORITY = 100.0


def resolved_shadows(shadows: ShadowSettings, controller: ControllerSettings
                     ) -> ShadowSettings:
    """``shadows`` with the law's choices written in (blend, occlusion, escape, serving
    share, priority; ``formulations/secondary_fields.md``, "Settling where it can see")."""
    smooth = controller.law == "smooth"
    escape = shadows.escape if shadows.escape is not None else (
        "geodesic" if smooth else "axis")
    share = shadows.serving_share if shadows.serving_share is not None else (
        STABLE_SERVING_SHARE if smooth else 0.0)
    occlusion = bool(shadows.occlusion)
    priority = shadows.priority if shadows.priority is not None else (
        STABLE_SIGHT_PRIORITY if smooth else 0.0)
    return dataclasses.replace(shadows, blend=shadow_blend(shadows, controller),
                               escape=escape, serving_share=float(share),
                               occlusion=bool(occlusion), priority=float(priority))


#: The smooth law's reach of the obstacle repulsion beyond a unit's body and margin [m].
STABLE_OBSTACLE_REACH = 0.1


def obstacle_range(controller: ControllerSettings, radius: NDArray[np.float64],
                   d_safe: float) -> float | NDArray[np.float64]:
    """The range of the obstacle repulsion in force, from the surface [m]:
    ``obstacle_rho``, or per unit ``(n, 1)`` min(obstacle_rho, r_i + d_safe + reach) with
    a reach (``obstacle_reach``; the smooth law's default 0.1 m; the paper's law: none)
    (``formulations/secondary_fields.md``, "Settling where it can see")."""
    reach = controller.obstacle_reach
    if reach is None:
        reach = STABLE_OBSTACLE_REACH if controller.law == "smooth" else None
    if reach is None:
        return float(controller.obstacle_rho)
    rho: NDArray[np.float64] = np.minimum(float(controller.obstacle_rho),
                                          np.asarray(radius, dtype=float) + d_safe
                                          + float(reach))[:, None]
    return rho


#: The smooth law's sidestep gain [-].
STABLE_SIDESTEP = 1.0


def sidestep_gain(controller: ControllerSettings) -> float:
    """The sidestep gain in force [-]: ``sidestep``, else 1 under the smooth law and 0
    (off) under the paper's (``formulations/secondary_fields.md``, "The sidestep")."""
    if controller.sidestep is not None:
        return float(controller.sidestep)
    return STABLE_SIDESTEP if controller.law == "smooth" else 0.0


def repulsion_gain(controller: ControllerSettings) -> float:
    """The gain K_R of the repulsion fields in force [m^3/s]: ``K_R``, else K_N (the
    smooth law keeps the paper's gain and caps each field so that it cannot overshoot in
    one step instead; ``formulations/smooth_commands.md``)."""
    return float(controller.K_N if controller.K_R is None else controller.K_R)


@dataclass(frozen=True)
class UnitDefaults(SettingsGroup):
    """``[defaults]``: per-unit values that ``[[units]]`` may override."""

    SECTION: ClassVar[str] = "defaults"
    max_speed: float = setting(1.0, "m/s", "speed limit", low=0.0, low_open=True)
    radius: float = setting(0.1, "m", "body radius (not given by the paper)", low=0.0,
                            low_open=True)
    max_acceleration: float = setting(2.0, "m/s^2", "acceleration limit: the rate limit of "
                                      "the commands and of the acceleration-limited plants",
                                      low=0.0, low_open=True)


@dataclass(frozen=True)
class SafetySettings(SettingsGroup):
    """``[safety]``: distance constraints of the qp backend (first-order barriers).

    Rows: n . qdot >= -gamma (d - d_safe) for every pair closer than ``detection``.
    """

    SECTION: ClassVar[str] = "safety"
    d_safe: float = setting(0.05, "m", "smallest surface gap between bodies", low=0.0)
    gamma: float = setting(5.0, "1/s", "barrier rate: n . qdot >= -gamma (d - d_safe)",
                           low=0.0, low_open=True)
    detection: float | None = setting(None, "m", "rows for pairs with a smaller surface "
                                      "gap; > d_safe plus the braking distance of the two "
                                      "fastest units closing at full speed", low=0.0,
                                      low_open=True, none_means="max(1, d_safe + 1.2 x "
                                      "that braking distance)")
    objective_radius: float = setting(0.1, "m", "keep-out sphere around each objective",
                                      low=0.0)
    brake_share: float = setting(0.5, "", "share of each unit's braking a_max dt that one "
                                 "distance row counts on under the braking barrier "
                                 "(`formulations/plants.md`, \"One unit, several rows\")", low=0.0,
                                 low_open=True, high=1.0)

    def cross_check(self, prefix: str = "") -> None:
        if self.detection is not None and self.detection <= self.d_safe:
            raise SettingError(prefix + "detection", f"must be > d_safe ({self.d_safe}), "
                                                     f"got {self.detection}")


@dataclass(frozen=True)
class DynamicsSettings(SettingsGroup):
    """``[dynamics]``: the units' plant in the closed loop (``formulations/plants.md``)."""

    SECTION: ClassVar[str] = "dynamics"
    model: str = setting("single_integrator", "", "plant: the paper's ideal single "
                         "integrator, a first-order velocity lag, an acceleration-limited "
                         "double integrator, or the crazyflow quadrotor simulator",
                         choices=PLANTS.names)
    tau: float = setting(0.2, "s", "velocity time constant of the first-order plant "
                         "([[units]] may override; above 100 s the unit hardly responds "
                         "and the controller's braking model loses its precision)",
                         low=0.0, low_open=True, high=100.0)


@dataclass(frozen=True)
class WorkspaceSettings(SettingsGroup):
    """``[workspace]``: the ground, an optional ceiling and an optional box fence
    (``formulations/secondary_fields.md``, "The work area"). Each bound is a plane that
    acts like an obstacle surface: the repulsion field v_c, the qp distance rows, and in
    the pinv law a last clip of the command that never lets a body cross it."""

    SECTION: ClassVar[str] = "workspace"
    ground: float | None = setting(None, "m", "height of the ground plane; no body goes "
                                   "below it", none_means="0 when every unit's body "
                                   "starts above it and no objective lies below it, else "
                                   "no ground")
    ceiling: float | None = setting(None, "m", "highest allowed unit centre",
                                    none_means="no ceiling")
    x_min: float | None = setting(None, "m", "fence: smallest allowed x of a unit centre",
                                  none_means="no fence on that side")
    x_max: float | None = setting(None, "m", "fence: largest allowed x of a unit centre",
                                  none_means="no fence on that side")
    y_min: float | None = setting(None, "m", "fence: smallest allowed y of a unit centre",
                                  none_means="no fence on that side")
    y_max: float | None = setting(None, "m", "fence: largest allowed y of a unit centre",
                                  none_means="no fence on that side")

    def cross_check(self, prefix: str = "") -> None:
        for lo, hi in (("x_min", "x_max"), ("y_min", "y_max"), ("ground", "ceiling")):
            a, b = getattr(self, lo), getattr(self, hi)
            if a is not None and b is not None and not b > a:
                raise SettingError(prefix + hi, f"must be > {lo} ({a}), got {b}")


#: The groups a scenario file holds, in the order of the schema.
FILE_GROUPS: tuple[type[SettingsGroup], ...] = (
    SimSettings, ControllerSettings, CapabilitySettings, ShadowSettings, UnitDefaults,
    SafetySettings, DynamicsSettings, WorkspaceSettings)
