"""What the controller knows of the unit dynamics: :class:`PlantModel`.

Formulation document: ``formulations/plants.md``. Three models, each exactly discretised
with the control step dt; u is the command (a velocity setpoint), v the plant velocity:

    single_integrator:   p+ = p + dt u,                      v+ = u
    double_integrator:   p+ = p + dt (v + u) / 2,            v+ = u       for |u - v| <= a dt
    first_order (tau):   p+ = p + eps v + (dt - eps) u,      v+ = beta v + (1 - beta) u
                         beta = exp(-dt / tau), eps = tau (1 - beta)

The distance rows must hold on the plant, not only on the command: with rate limits or
a lagging / acceleration-limited plant the first-order barrier n . u >= -gamma (d - d_s)
is replaced by a braking barrier: the approach speed U of the command along n must let
the pair stop before d_safe when, from the next step on, every unit brakes as hard as it
can (its command changes by at most q = a_max dt per step; a first-order plant's velocity
also lags). For a gap g = d - d_safe the braking distance is a convex piecewise-linear
function total(U) and the row is its inverse, U <= U*(g):

    single (rate limited): total = dt S(U)            S(w) = sum_{i>=0} max(w - i q, 0)
    double:                total = dt v_a / 2 + dt S(U)          (U >= 0)
    first_order:           total = eps v_a + (dt - eps) U + dt S1(U) + dt max(w+, 0) / (1 - beta)
                           w+ = beta v_a + (1 - beta) U,  S1 = S without its first term

with v_a the plant's current approach speed. S is inverted in closed form; the
first-order total by bisection. Without rate limits on the ideal plant the paper's row
-gamma (d - d_safe) is kept unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..settings import SafetySettings

MODELS = ("single_integrator", "first_order", "double_integrator")


def _staircase(w: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """S(w) = sum_{i>=0} max(w - i q, 0) for w >= 0 (q = inf: w)."""
    finite = np.isfinite(q)
    qs = np.where(finite, q, 1.0)
    K = np.where(finite, np.floor(np.maximum(w, 0.0) / qs), 0.0)
    return np.where(finite, (K + 1.0) * w - qs * K * (K + 1.0) / 2.0, np.maximum(w, 0.0))


def invert_staircase(G: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The largest w with S(w) = sum_{i>=0} max(w - i q, 0) <= G, for G >= 0 and q > 0
    (q = inf: w = G). Exact: on w in [K q, (K+1) q], S = (K+1) w - q K (K+1) / 2."""
    G = np.maximum(G, 0.0)
    finite = np.isfinite(q)
    qs = np.where(finite, q, 1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        K = np.floor((-1.0 + np.sqrt(1.0 + 8.0 * G / qs)) / 2.0)
        K = np.where(finite, np.maximum(K, 0.0), 0.0)
        w = (G + qs * K * (K + 1.0) / 2.0) / (K + 1.0)
    return np.where(finite, w, G)


@dataclass(frozen=True)
class PlantModel:
    """The controller's model of the units' dynamics (see the module docstring).

    Attributes:
        kind: One of :data:`MODELS`.
        dt: Control step [s].
        max_acceleration: a_max per unit ``(n,)`` [m/s^2].
        max_speed: Speed limits ``(n,)`` [m/s].
        tau: Velocity time constants ``(n,)`` [s] (first_order), else None.
        horizon: The plant's response horizon H [s] for the repulsion cap (None: dt). A
            vehicle whose velocity loop lags and overshoots (the crazyflow quadrotors:
            H = dt + 2 tau) needs the cap's gap-loop gain k below about 1 / H: through a
            lag tau, tau x'' + x' + k x = 0 has damping 1 / (2 sqrt(k tau)) >= 0.71.
    """

    kind: str
    dt: float
    max_acceleration: NDArray[np.float64]
    max_speed: NDArray[np.float64]
    tau: NDArray[np.float64] | None = None
    horizon: float | None = None

    @property
    def ideal(self) -> bool:
        return self.kind == "single_integrator"

    @property
    def response_horizon(self) -> float:
        """H [s], the time over which the smooth law's repulsion cap may restore rho
        (``formulations/smooth_commands.md``): :attr:`horizon` when the plant gives one,
        else dt (the one-step cap)."""
        return self.dt if self.horizon is None else self.horizon

    def velocity_ball(self, previous: NDArray[np.float64] | None,
                      velocity: NDArray[np.float64] | None, rate_limited: bool
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The ball the next command must lie in, ``(center (n, 3), radius (n,))``: the
        rate limit around the previous command, and for the double integrator always its
        reach around the plant velocity (what it can follow exactly); None: none."""
        radius = self.max_acceleration * self.dt
        if self.kind == "double_integrator" and velocity is not None:
            return np.asarray(velocity, dtype=float), radius
        if rate_limited and previous is not None:
            return previous, radius
        return None

    def braking(self, rate_limited: bool) -> bool:
        """Whether the distance rows use the braking barrier (else the paper's row)."""
        return rate_limited or not self.ideal

    def stopping_distance(self, rate_limited: bool, share: float) -> float:
        """The braking distance [m] of the two fastest units closing head-on at full speed
        (what the detection range must exceed for the rows to come in time), each braking
        at ``share`` of a_max (``safety.brake_share``); for the ideal plant without rate
        limits, the distance they close in one step (it stops in one)."""
        order = np.argsort(self.max_speed)[::-1][:2]
        if not self.braking(rate_limited):
            return float(self.max_speed[order].sum()) * self.dt
        closing = np.array([float(self.max_speed[order].sum())])
        limited = rate_limited or self.kind == "double_integrator"
        q = np.array([share * float(self.max_acceleration[order].sum()) * self.dt
                      if limited else np.inf])
        if self.kind == "first_order":
            assert self.tau is not None
            beta = np.array([float(np.exp(-self.dt / self.tau[order].max()))])
            tau = -self.dt / np.log(beta)
            total = _first_order_total(closing, closing, q, beta, self.dt, tau * (1 - beta))
            return float(total[0])
        # total(U) at U = closing speed: invert_staircase's forward map, in closed form
        S = _staircase(closing, q)
        if self.kind == "double_integrator":
            return float(0.5 * self.dt * closing[0] + self.dt * S[0])
        return float(self.dt * S[0])

    def detection_range(self, d_safe: float, rate_limited: bool, share: float) -> float:
        """The default ``safety.detection`` [m]: max(1, d_safe + 1.2 x stopping distance)."""
        return max(1.0, d_safe + 1.2 * self.stopping_distance(rate_limited, share))

    def barrier_setup(self, safety: SafetySettings, rate_limited: bool
                      ) -> tuple[float, list[tuple[str, str]]]:
        """The detection range [m] the rows use (``safety.detection``, or
        :meth:`detection_range`) and :meth:`barrier_problems` with it, both at
        ``safety.brake_share``."""
        detection = (safety.detection if safety.detection is not None
                     else self.detection_range(safety.d_safe, rate_limited,
                                               safety.brake_share))
        return detection, self.barrier_problems(safety.gamma, safety.d_safe, detection,
                                                rate_limited, safety.brake_share)

    def barrier_problems(self, gamma: float, d_safe: float, detection: float,
                         rate_limited: bool, share: float) -> list[tuple[str, str]]:
        """Settings with which the distance rows cannot hold: ``(key, message)`` pairs."""
        out: list[tuple[str, str]] = []
        dt = self.dt
        if not self.braking(rate_limited):
            if gamma * dt > 1.0:
                out.append(("safety.gamma", f"gamma dt = {gamma * dt:g} > 1: the rows let a "
                            f"pair cross d_safe within one step of {dt:g} s (use gamma <= "
                            f"{1.0 / dt:g})"))
            reach = self.stopping_distance(rate_limited, share)
            if reach >= detection - d_safe:
                out.append(("safety.detection", f"two units at full speed close "
                            f"{reach:.3g} m in one step of {dt:g} s, more than detection - "
                            f"d_safe = {detection - d_safe:.3g} m: rows would come too late"))
            return out
        stop = self.stopping_distance(rate_limited, share)
        if stop >= detection - d_safe:
            out.append(("safety.detection", f"{detection:g} m is too short: two units closing "
                        f"at full speed need {stop:.3g} m to brake ({self.kind}, a_max "
                        f"{float(self.max_acceleration.min()):g} m/s^2, brake_share "
                        f"{share:g}, dt {dt:g} s); use "
                        f">= {d_safe + 1.2 * stop:.3g} m or leave it out"))
        return out

    def approach_limit(self, gap: NDArray[np.float64], v_app: NDArray[np.float64],
                       q: NDArray[np.float64], beta_rows: NDArray[np.float64] | None = None,
                       gamma: float | NDArray[np.float64] = 5.0) -> NDArray[np.float64]:
        """U*: the largest approach speed of the command along each row's normal [m/s].

        Args:
            gap: d - d_safe per row [m] (negative inside).
            v_app: The plant's current approach speed per row [m/s] (positive closing).
            q: The speed the pair's command loses per braking step [m/s] (inf: instant).
            beta_rows: exp(-dt / tau) per row (first_order), else None.
            gamma: Inside d_safe (gap < 0) the pair must separate at gamma |gap| [1/s], as
                with the paper's row (not restore d_safe within one step).
        """
        dt = self.dt
        if self.kind == "single_integrator":
            G = gap / dt
            out = np.where(G <= 0.0, G, invert_staircase(G, q))
        elif self.kind == "double_integrator":
            G = (gap - 0.5 * dt * v_app) / dt
            out = np.where(G <= 0.0, 2.0 * gap / dt - v_app, invert_staircase(G, q))
        else:
            assert beta_rows is not None
            out = _first_order_limit(gap, v_app, q, beta_rows, dt)
        return np.where(gap < 0.0, gamma * gap, out)


def _first_order_total(U: NDArray[np.float64], v_app: NDArray[np.float64],
                       q: NDArray[np.float64], beta: NDArray[np.float64], dt: float,
                       eps: NDArray[np.float64]) -> NDArray[np.float64]:
    kappa = 1.0 - beta
    with np.errstate(over="ignore", invalid="ignore"):
        qs = np.where(np.isfinite(q), q, 1.0)
        K = np.where(np.isfinite(q), np.floor(np.maximum(U, 0.0) / qs), 0.0)
        S1 = np.where(np.isfinite(q), K * np.maximum(U, 0.0) - qs * K * (K + 1.0) / 2.0, 0.0)
    w_next = beta * v_app + kappa * U
    return eps * v_app + (dt - eps) * U + dt * S1 + dt * np.maximum(w_next, 0.0) / kappa


def _first_order_limit(gap: NDArray[np.float64], v_app: NDArray[np.float64],
                       q: NDArray[np.float64], beta: NDArray[np.float64], dt: float
                       ) -> NDArray[np.float64]:
    """Bisection on the convex increasing total(U) = gap (60 halvings: to 1e-18 of the
    bracket)."""
    tau = -dt / np.log(beta)
    eps = tau * (1.0 - beta)
    lo = np.full(gap.shape, -1e3)
    hi = np.full(gap.shape, 1e3)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = _first_order_total(mid, v_app, q, beta, dt, eps) <= gap
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return lo
