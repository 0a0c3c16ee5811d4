"""The crazyflow quadrotor simulator as a plant (optional extra ``quadrotor``).

Formulation document: ``formulations/plants.md`` (section *crazyflow*). Each unit is a
Crazyflie ``cf2x_L250`` (system-identified model, thrust-to-weight about 1.5, motor lag) in
crazyflow 0.4.0 with first-principles dynamics at 500 Hz and the firmware's Mellinger state
controller at 100 Hz. The simulator runs in a child process (``_crazyflow_worker.py``,
pickled requests over pipes): crazyflow must be imported before scipy and sets
``SCIPY_ARRAY_API=1``, which must not reach this process's scipy.

Setpoints per state-controller tick h = 0.01 s (dt/h ticks per control step) follow a
first-order model of the unit (:func:`reference`): the reference velocity w obeys
w' = (u - w) / :data:`REFERENCE_TAU` (exact over each tick), and the firmware gets

- velocity w;
- acceleration (u - w) / REFERENCE_TAU plus :data:`LEAD` times its rate, converted by
  :meth:`CrazyflowPlant.feedforward` for the vehicle's mass, gravity and linear drag
  (the firmware computes its thrust with a mass of its own);
- horizontally, the measured position: no position error, so the firmware's position
  and integral terms stay at zero and nothing makes it catch up a lag by flying faster
  than w;
- vertically, a height that integrates w_z but is kept within :data:`LEASH` of the
  measured height, so that the position and integral terms hold the height.

w is a convex combination of past commands, so |w| never exceeds the speed limit. (A
position setpoint that integrated u and led the vehicle by up to 5 cm, with no
feedforward, made the vehicles overshoot their limit by up to 54 %: catching up a lag
needs speed above the command.) REFERENCE_TAU is shorter than the controller's model
:data:`TAU` by more than the vehicle's own delay, so that a braking unit covers no more
than the model says. The world is shifted up by :attr:`CrazyflowPlant.shift`
(the simulator's floor is z = 0); positions and velocities are reported in the scenario's
frame. The rotors start stopped: every unit hovers :data:`HOVER_SECONDS` at its start
before t = 0. Contacts are not simulated: collisions are judged from the positions.
"""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import weakref
from importlib import metadata, util
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ...errors import CapswarmError, OptionError
from ...step.plant_model import PlantModel
from .base import Plant
from .first_order import lag_step

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ...scenario.record import Scenario

#: The pinned simulator version (its constructor changed between releases).
VERSION = "0.4.0"
#: Install hint of every "not installed" error.
EXTRA = "pip install 'capswarm-qp[quadrotor]'"
DRONE = "cf2x_L250"
#: Physics and state-controller rates [Hz].
FREQ, STATE_FREQ = 500, 100
#: Largest distance of the height setpoint from the measured height [m].
LEASH = 0.05
#: Hover before t = 0 (the rotors start at 0 rpm) [s].
HOVER_SECONDS = 3.0
#: Height of the lowest start or objective above the simulator's floor [m].
ALTITUDE = 1.0
#: Time constant of the controller's first-order model of the vehicles
#: (``formulations/plants.md``) [s].
TAU = 0.2
#: Time constant of the reference the vehicles follow (:func:`reference`) [s]: shorter
#: than :data:`TAU` by the vehicle's own delay (about 7 ms) and a margin, so that a unit
#: braking covers no more than the controller's model says.
REFERENCE_TAU = 0.18
#: How far ahead the acceleration setpoint looks [s]: the reference's acceleration plus
#: LEAD times its rate, for the lag of the vehicle's thrust (rotor time constant about
#: 0.14 s) and attitude. Without it, small steps of the command overshot by 8-23 %.
LEAD = 0.1
#: Most units one simulator flies (about 0.15 s per simulated second at 50).
MAX_UNITS = 200
_WORKER = Path(__file__).with_name("_crazyflow_worker.py")


def reference(u: NDArray[np.float64], w: NDArray[np.float64], ticks: int,
              h: float = 1.0 / STATE_FREQ, tau: float = REFERENCE_TAU
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The setpoints' reference, a first-order lag driven by the command ``u`` (n, 3)
    [m/s], from the reference velocity ``w`` (n, 3) over ``ticks`` ticks of ``h`` [s].

    Returns:
        ``(offset, vel, acc)``: at the start of tick k = 0..ticks (the last entry is the
        end of the step), the distance covered since the start [m] and the velocity w_k
        [m/s], each ``(ticks + 1, n, 3)``; and (u - w_k) / tau [m/s^2] for k < ticks,
        ``(ticks, n, 3)``. Exact: w_{k+1} = u + (w_k - u) b, offset_{k+1} = offset_k
        + h u + (w_k - u) tau (1 - b), b = exp(-h / tau).
    """
    b = float(np.exp(-h / tau))
    offset = np.zeros((ticks + 1, *u.shape))
    vel = np.empty_like(offset)
    vel[0] = w
    for k in range(ticks):  # one tick per control step at dt = 0.01 s
        offset[k + 1], vel[k + 1] = lag_step(offset[k], vel[k], u, h, tau, b)
    return offset, vel, (u[None] - vel[:-1]) / tau


def check_installed() -> None:
    """Raises OptionError (naming the extra) unless crazyflow ``VERSION`` is installed."""
    if util.find_spec("crazyflow") is None:
        raise OptionError(f"plant 'crazyflow' needs the crazyflow simulator: {EXTRA}")
    found = metadata.version("crazyflow")
    if found != VERSION:
        raise OptionError(f"plant 'crazyflow' needs crazyflow=={VERSION}, found {found}: "
                          f"{EXTRA}")


def check_run(scenario: Scenario, dt: float) -> None:
    """Raises OptionError for a run the simulator cannot honour (size, dt)."""
    n = scenario.n_units
    if n > MAX_UNITS:
        raise OptionError(f"plant 'crazyflow' flies at most {MAX_UNITS} units, the scenario "
                          f"has {n}")
    ticks = dt * STATE_FREQ
    if ticks < 1.0 - 1e-9 or abs(ticks - round(ticks)) > 1e-9 * ticks:
        raise OptionError(f"plant 'crazyflow' needs dt a whole multiple of its state "
                          f"controller's {1.0 / STATE_FREQ:g} s, got dt = {dt:g} s")


def tilt(quat: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angle between each body's z axis and the world's z axis [rad]; ``quat`` (n, 4) is
    [x, y, z, w]: cos(tilt) = 1 - 2 (x^2 + y^2) for a unit quaternion."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return np.arccos(np.clip(1.0 - 2.0 * (q[:, 0] ** 2 + q[:, 1] ** 2), -1.0, 1.0))


class _Worker:
    """The child process and its pipes; :meth:`close` always ends it."""

    def __init__(self) -> None:
        self.log: IO[bytes] = tempfile.TemporaryFile()
        env = {**os.environ, "SCIPY_ARRAY_API": "1", "JAX_PLATFORMS": "cpu"}
        # its own working folder: MuJoCo writes MUJOCO_LOG.TXT into it on warnings
        self.home = tempfile.mkdtemp(prefix="capswarm-crazyflow-")
        self.proc = subprocess.Popen([sys.executable, str(_WORKER)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, env=env,
                                     cwd=self.home)
        self._finalizer = weakref.finalize(self, _end, self.proc, self.log, self.home)

    def ask(self, *msg: Any) -> tuple[Any, ...]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            pickle.dump(msg, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()
            reply: tuple[Any, ...] = pickle.load(self.proc.stdout)
        except (EOFError, OSError, pickle.UnpicklingError):
            raise CapswarmError(f"the crazyflow simulator stopped: {self.tail()}") from None
        if reply[0] == "error":
            raise CapswarmError(f"crazyflow simulator: {reply[1]}")
        return reply

    def tail(self) -> str:
        """The last line the child wrote to its error stream."""
        self.log.seek(0)
        lines = [ln for ln in self.log.read().decode(errors="replace").splitlines() if ln]
        return lines[-1] if lines else f"exit code {self.proc.poll()}"

    def close(self) -> None:
        self._finalizer()


def _end(proc: subprocess.Popen[bytes], log: IO[bytes], home: str) -> None:
    try:
        if proc.poll() is None and proc.stdin is not None:
            pickle.dump(("close",), proc.stdin)
            proc.stdin.close()
            proc.wait(timeout=5.0)
    except (OSError, ValueError, subprocess.TimeoutExpired):
        pass
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for stream in (proc.stdout, log):
        if stream is not None:
            stream.close()
    shutil.rmtree(home, ignore_errors=True)


class CrazyflowPlant(Plant):
    """Crazyflie cf2x_L250 quadrotors in crazyflow 0.4.0 (see the module docstring).

    Attributes:
        shift: Height added to every z in the simulator [m].
        min_altitude: Lowest unit height above the simulator's floor since the start [m].
        max_tilt: Largest tilt of any unit since the start [rad].
        attitudes: The units' quaternions ``(n, 4)`` [x, y, z, w] at the last sample.

    Raises:
        OptionError: crazyflow is not installed, or the run is too large or its dt is not
            a multiple of 0.01 s.
    """

    name: ClassVar[str] = "crazyflow"
    model_kind: ClassVar[str] = "first_order"
    vehicle: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, dt: float) -> None:
        check_installed()
        check_run(scenario, dt)
        super().__init__(scenario, dt)
        lowest = min(float(scenario.initial_positions[:, 2].min()),
                     float(scenario.objective_positions[:, 2].min()))
        self.shift = max(0.0, ALTITUDE - lowest)
        self.min_altitude = np.inf
        self.max_tilt = 0.0
        self.attitudes = np.tile([0.0, 0.0, 0.0, 1.0], (scenario.n_units, 1))
        self._height = self.positions[:, 2].copy()  # the height setpoint [m]
        self._ref = np.zeros_like(self.positions)  # the reference velocity w [m/s]
        self._worker: _Worker | None = _Worker()
        try:
            _, vehicle = self._worker.ask("start", scenario.n_units, DRONE, FREQ, STATE_FREQ)
            self._mass_ratio = vehicle["mass"] / vehicle["controller_mass"]
            self._drag = np.asarray(vehicle["drag"]) / vehicle["controller_mass"]  # [1/s]
            self._gravity = np.asarray(vehicle["gravity"])
        except BaseException:
            self.close()
            raise
        self._placed = False  # the first reset (or step) places and hovers the units

    @classmethod
    def controller_model(cls, scenario: Scenario, dt: float) -> PlantModel:
        """A first-order velocity lag with the measured :data:`TAU` and the scenario's
        a_max (``formulations/plants.md``): the braking barrier accounts for the lag; the
        repulsion cap of the smooth law acts over the horizon dt + 2 TAU (with dt alone
        the units' velocity loops, which lag and overshoot, oscillate against it).

        Raises:
            OptionError: as the constructor (checked without starting the simulator).
        """
        check_installed()
        check_run(scenario, dt)
        return PlantModel("first_order", float(dt), scenario.max_acceleration,
                          scenario.max_speed, np.full(scenario.n_units, TAU),
                          horizon=float(dt) + 2.0 * TAU)

    def _worker_or_fail(self) -> _Worker:
        if self._worker is None:
            raise CapswarmError("the crazyflow plant was closed")
        return self._worker

    def _record(self, reply: tuple[Any, ...]) -> None:
        _, pos, vel, quat = reply
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise CapswarmError("crazyflow simulator: non-finite unit state")
        self.positions = pos - np.array([0.0, 0.0, self.shift])
        self.velocities = vel
        self.attitudes = quat
        self.min_altitude = min(self.min_altitude, float(pos[:, 2].min()))
        self.max_tilt = max(self.max_tilt, float(tilt(quat).max()))

    def reset(self, positions: NDArray[np.float64],
              velocities: NDArray[np.float64] | None = None) -> None:
        """Place the units at ``positions`` (n, 3) [m] and hover there for
        :data:`HOVER_SECONDS` (the units start at rest: ``velocities`` must be None or 0)."""
        if velocities is not None and np.any(np.asarray(velocities) != 0.0):
            raise OptionError("plant 'crazyflow' starts its units at rest (hovering)")
        target = np.array(positions, dtype=float) + np.array([0.0, 0.0, self.shift])
        if np.any(target[:, 2] <= 0.0):
            raise OptionError("plant 'crazyflow': a start below the simulator's floor")
        self.min_altitude, self.max_tilt = np.inf, 0.0  # counted from t = 0
        hold = self.feedforward(np.zeros_like(target), np.zeros_like(target))
        self._record(self._worker_or_fail().ask("hover", target, hold, HOVER_SECONDS))
        self._height = target[:, 2].copy()
        self._ref = np.zeros_like(target)
        self._last_u = np.zeros_like(target)
        self._placed = True

    def step(self, command: NDArray[np.float64]) -> None:
        if not self._placed:
            self.reset(self.positions)
        u = np.asarray(command, dtype=float)
        measured = self.positions + np.array([0.0, 0.0, self.shift])
        offset, vel, acc = reference(u, self._ref, int(round(self.dt * STATE_FREQ)))
        pos = measured[None] + offset  # horizontally: no position error at any tick
        pos[:, :, 2] = (measured[:, 2] + np.clip(self._height - measured[:, 2], -LEASH, LEASH)
                        )[None] + offset[:, :, 2]
        self._height, self._ref = pos[-1, :, 2], vel[-1]
        # the reference's jerk under the command's slope: d/dt (u - w) / tau
        jerk = ((u - self._last_u)[None] / self.dt - acc) / REFERENCE_TAU
        self._last_u = u.copy()  # the caller may reuse its array
        self._record(self._worker_or_fail().ask("step", pos[:-1], vel[:-1],
                                                self.feedforward(acc + LEAD * jerk,
                                                                 vel[:-1]),
                                                FREQ // STATE_FREQ))

    def feedforward(self, acc: NDArray[np.float64], vel: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
        """The acceleration setpoint [m/s^2] (shape of ``acc``) that makes the firmware, which
        computes its thrust as m_c (a_sp - g) with its own mass m_c, give the force the
        vehicle needs to follow the reference: m (acc - g) against gravity, plus the
        vehicle's linear drag at the reference velocity ``vel`` [m/s], D vel (m and the
        diagonal D [N s/m] are the simulator's identified cf2x_L250 values):
        a_sp = (m / m_c) (acc - g) + g + (D / m_c) vel."""
        return self._mass_ratio * (acc - self._gravity) + self._gravity + self._drag * vel

    def info(self) -> dict[str, float]:
        """Figures of the flight since t = 0: lowest height above the floor [m], largest
        tilt [deg], the world's shift [m]."""
        return {"min_altitude": self.min_altitude, "max_tilt_deg": float(np.degrees(
            self.max_tilt)), "shift": self.shift}

    def close(self) -> None:
        """End the simulator process (idempotent)."""
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.close()
