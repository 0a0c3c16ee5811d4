"""Issue 24, item 7's acceptance on crazyflow (acceptance suite: about 3 minutes).

Four random layouts, ``random_scenario(8, 3, 3, seed)`` for seeds 0-3 (speed limits
0.05-0.91 m/s), and ``urban.toml`` (12 units, 0.8-2 m/s), 30 s each with the pinv backend,
default law, flown on crazyflow and on the ideal plant. ``urban.toml`` names the paper's
law, which the vehicle plant refuses (``test_quadrotor.py``); it flies here with the
default law. Before the reference setpoints (a position setpoint that integrated the
command within a 5 cm leash) the flown speed reached 1.43-1.55 times the limit on these
layouts, and 1.16 on urban.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import capswarm_qp as cq
from capswarm_qp.sim.plants.crazyflow_ import TAU, CrazyflowPlant

pytestmark = pytest.mark.acceptance

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
DURATION = 30.0


def sign_flips(v: np.ndarray) -> int:
    """Sign changes of the velocity components over a run ``(T+1, n, 3)``, components
    below 1 mm/s counted as zero."""
    s = np.sign(v)
    s[np.abs(v) < 1e-3] = 0.0
    return int(((s[1:] * s[:-1]) < 0).sum())


def model_heights(u: np.ndarray, z0: np.ndarray, dt: float) -> np.ndarray:
    """The height ``(T+1, n)`` the controller's model (first-order lag TAU, exact
    discretisation, from rest) gives for the commands ``u`` ``(T, n, 3)``: the commanded
    track as the controller means it."""
    b = np.exp(-dt / TAU)
    w, z = np.zeros_like(z0), z0.astype(float).copy()
    out = [z.copy()]
    for uk in u[:, :, 2]:
        z = z + dt * uk + (w - uk) * TAU * (1.0 - b)
        w = uk + (w - uk) * b
        out.append(z.copy())
    return np.array(out)


@pytest.fixture(scope="module")
def quad_8() -> Iterator[CrazyflowPlant]:
    sc = cq.random_scenario(8, 3, 3, seed=0)
    plant = CrazyflowPlant(sc, sc.dt)
    try:
        yield plant
    finally:
        plant.close()


def scenario(name: str) -> cq.Scenario:
    if name.startswith("seed"):
        return cq.random_scenario(8, 3, 3, seed=int(name[4:]))
    sc = cq.load_scenario(SCENARIOS / f"{name}.toml")
    return sc.replace(controller=sc.controller.updated(law="smooth"))


@pytest.mark.parametrize("name", ["seed0", "seed1", "seed2", "seed3", "urban"])
def test_vehicles_fly_as_commanded(name: str, request: pytest.FixtureRequest) -> None:
    """No unit more than 0.1 m below the commanded track, flown speed within 10 % of the
    limit, sign flips on the plant at most twice the ideal run's, nobody tilted past
    45 deg or near the floor, no two bodies overlapping."""
    sc = scenario(name)
    plant: CrazyflowPlant | str = (request.getfixturevalue("quad_8") if sc.n_units == 8
                                   else "crazyflow")
    ideal = cq.simulate(sc, "pinv", duration=DURATION)
    res = cq.simulate(sc, "pinv", duration=DURATION, plant=plant)
    assert res.plant_velocities is not None
    speed = np.linalg.norm(res.plant_velocities, axis=2) / sc.max_speed[None]
    track = model_heights(res.velocities, res.positions[0, :, 2], sc.dt)
    sink = float((track - res.positions[:, :, 2]).max())
    flips, ideal_flips = sign_flips(res.plant_velocities), sign_flips(ideal.velocities)
    info = res.meta["plant_info"]
    centres = np.linalg.norm(res.positions[:, :, None] - res.positions[:, None], axis=3)
    centres[:, np.arange(sc.n_units), np.arange(sc.n_units)] = np.inf
    print(name, f"speed/limit {speed.max():.3f} sink {sink:.4f} m flips {flips} "
          f"(ideal {ideal_flips}) tilt {info['max_tilt_deg']:.1f} deg "
          f"min altitude {info['min_altitude']:.3f} m")
    assert speed.max() <= 1.1, speed.max()
    assert speed.max() > 0.9  # the limit was reached: the bound was tested
    assert sink <= 0.1, sink
    assert flips <= 2 * max(ideal_flips, 1), (flips, ideal_flips)
    assert info["max_tilt_deg"] < 45.0 and info["min_altitude"] > 0.05
    assert centres.min() >= 2.0 * float(np.max(sc.radius))
