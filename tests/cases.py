"""Shared test data: the bad-input catalogue (scenario texts that must be refused, with
the key and the message each must name, used at the API and at the command line) and the
scenarios and result comparison of batched stepping."""

from __future__ import annotations

from typing import Any

import numpy as np

import capswarm_qp as cq

VALID = """\
name = "t"
[sim]
dt = 0.01
duration = 1.0
[controller]
K = 0.2
K_N = 1000.0
rho = 0.5
[capability]
G = 1.0
A = 0.3
k = 1.0
M = 2.0
[[units]]
position = [1.0, 4.0, 1.0]
max_speed = 1.0
[[units]]
position = [2.0, 5.0, 2.0]
max_speed = 1.0
[[objectives]]
position = [1.0, 0.0, 0.0]
desired = 1.0
[[obstacles]]
type = "cylinder"
center = [3.0, 2.0]
radius = 0.5
"""



def rep(old: str, new: str) -> str:
    assert old in VALID
    return VALID.replace(old, new, 1)


CATALOGUE = [
    ("not toml", "this is = = not toml", "", "not valid TOML"),
    ("unknown top key", "colour = 1\n" + VALID, "colour", "unknown key"),
    ("unknown sim key", rep("dt = 0.01", "dt = 0.01\nsteps = 3"), "sim.steps", "unknown key"),
    ("unknown unit key", rep("max_speed = 1.0", "max_speed = 1.0\nspeed = 2"),
     "units[0].speed", "unknown key"),
    ("string for number", rep("dt = 0.01", 'dt = "fast"'), "sim.dt", "expected a number"),
    ("bool for number", rep("K = 0.2", "K = true"), "controller.K", "expected a number"),
    ("nan", rep("K_N = 1000.0", "K_N = nan"), "controller.K_N", "finite"),
    ("inf", rep("duration = 1.0", "duration = inf"), "sim.duration", "finite"),
    ("zero dt", rep("dt = 0.01", "dt = 0.0"), "sim.dt", "> 0"),
    ("negative duration", rep("duration = 1.0", "duration = -2.0"), "sim.duration", "> 0"),
    ("negative speed", rep("max_speed = 1.0", "max_speed = -1"), "units[0].max_speed",
     "must be > 0, got -1"),
    ("zero speed", rep("max_speed = 1.0", "max_speed = 0"), "units[0].max_speed", "> 0"),
    ("zero k", rep("k = 1.0", "k = 0.0"), "capability.k", "> 0"),
    ("negative G", rep("G = 1.0", "G = -1.0"), "capability.G", "> 0"),
    ("M below one", rep("M = 2.0", "M = 0.5"), "capability.M", ">= 1"),
    ("two coordinates", rep("position = [1.0, 4.0, 1.0]", "position = [1.0, 4.0]"),
     "units[0].position", "expected 3 coordinates"),
    ("four coordinates", rep("position = [1.0, 4.0, 1.0]", "position = [1.0, 4.0, 1.0, 2.0]"),
     "units[0].position", "expected 3 coordinates"),
    ("string coordinate", rep("position = [1.0, 4.0, 1.0]", 'position = [1.0, "a", 1.0]'),
     "units[0].position[1]", "expected a number"),
    ("no units", VALID.replace("[[units]]\nposition = [1.0, 4.0, 1.0]\nmax_speed = 1.0\n", "")
     .replace("[[units]]\nposition = [2.0, 5.0, 2.0]\nmax_speed = 1.0\n", ""), "units",
     "at least one"),
    ("no objectives", rep("[[objectives]]\nposition = [1.0, 0.0, 0.0]\ndesired = 1.0\n", ""),
     "objectives", "at least one"),
    ("missing desired", rep("desired = 1.0\n", ""), "objectives[0].desired", "missing"),
    ("missing position", rep("position = [2.0, 5.0, 2.0]\n", ""), "units[1].position",
     "missing"),
    ("duplicate units", rep("position = [2.0, 5.0, 2.0]", "position = [1.0, 4.0, 1.0]"),
     "units[1].position", "starts on units[0]"),
    ("unit inside obstacle", rep("position = [2.0, 5.0, 2.0]", "position = [3.1, 2.0, 2.0]"),
     "units[1].position", "inside or touching obstacles[0]"),
    ("unit on objective", rep("position = [2.0, 5.0, 2.0]", "position = [1.0, 0.0, 0.0]"),
     "units[1].position", "starts on objectives[0]"),
    ("objective inside obstacle", rep("position = [1.0, 0.0, 0.0]", "position = [3.0, 2.2, 0.0]"),
     "objectives[0].position", "inside obstacles[0]"),
    ("unknown obstacle type", rep('type = "cylinder"', 'type = "cone"'), "obstacles[0].type",
     "unknown obstacle type"),
    ("zero obstacle radius", rep("radius = 0.5", "radius = 0.0"), "obstacles[0].radius", "> 0"),
    ("sim not a table", VALID.replace("[sim]\ndt = 0.01\nduration = 1.0\n", "sim = 3\n"),
     "sim", "expected a table"),
    ("ramp not increasing", rep("desired = 1.0", "desired = [[0.0, 1.0], [0.0, 2.0]]"),
     "objectives[0].desired", "strictly increasing"),
]


EXTRA = [
    ("huge plant time constant", VALID + '[dynamics]\nmodel = "first_order"\ntau = 1e300\n',
     "dynamics.tau", "must be <= 100, got 1e+300"),
    ("huge unit time constant", rep("max_speed = 1.0", "max_speed = 1.0\ntau = 1e3"),
     "units[0].tau", "must be <= 100, got 1000"),
    ("zero unit radius", rep("max_speed = 1.0", "max_speed = 1.0\nradius = 0.0"),
     "units[0].radius", "> 0"),
    ("negative obstacle radius", rep("radius = 0.5", "radius = -0.5"), "obstacles[0].radius",
     "> 0"),
    ("infinite coordinate", rep("position = [1.0, 4.0, 1.0]", "position = [1.0, inf, 1.0]"),
     "units[0].position[1]", "finite"),
    ("missing obstacle type", rep('type = "cylinder"\n', ""), "obstacles[0].type", "missing"),
    ("unknown capability key", rep("M = 2.0", "M = 2.0\nN = 3"), "capability.N", "unknown key"),
    ("swarm and units", VALID + '[swarm]\npositions = "p.npy"\n', "swarm", "not both"),
    ("generate and units", VALID + "[generate]\nn_units = 3\nn_objectives = 1\n", "units",
     "together with [generate]"),
    ("npy missing", VALID.replace("[[units]]\nposition = [1.0, 4.0, 1.0]\nmax_speed = 1.0\n", "")
     .replace("[[units]]\nposition = [2.0, 5.0, 2.0]\nmax_speed = 1.0\n",
              '[swarm]\npositions = "absent.npy"\n'), "swarm.positions", "file not found"),
]

MODAL_VALID = """\
name = "t"
[sim]
dt = 0.01
duration = 1.0
[[modalities]]
name = "camera"
G = 1.0
[[modalities]]
name = "thermal"
k = 1.5
[[units]]
position = [1.0, 4.0, 1.0]
capabilities = { camera = {} }
[[units]]
position = [2.0, 5.0, 2.0]
capabilities = { camera = { G = 2.0 }, thermal = {} }
[[objectives]]
position = [1.0, 0.0, 0.0]
desired = { camera = 1.0, thermal = 0.5 }
"""


def mrep(old: str, new: str) -> str:
    assert old in MODAL_VALID
    return MODAL_VALID.replace(old, new, 1)


#: Modalities (issue 13): texts refused with the key and message.
MODAL = [
    ("unknown unit modality", mrep("capabilities = { camera = {} }",
                                   "capabilities = { sonar = {} }"),
     "units[0].capabilities.sonar", "unknown modality (declared: camera, thermal)"),
    ("unknown desired modality", mrep("thermal = 0.5 }", "sonar = 0.5 }"),
     "objectives[0].desired.sonar", "unknown modality"),
    ("duplicate modality", mrep('name = "thermal"', 'name = "camera"'), "modalities[1].name",
     "duplicate modality 'camera' (also modalities[0])"),
    ("modality without name", mrep('name = "thermal"\n', ""), "modalities[1].name",
     "missing"),
    ("modality negative G", mrep("G = 1.0", "G = -1.0"), "modalities[0].G", "> 0"),
    ("modality M below one", mrep("k = 1.5", "k = 1.5\nM = 0.5"), "modalities[1].M", ">= 1"),
    ("modality unknown key", mrep("G = 1.0", "G = 1.0\ncolour = 1"), "modalities[0].colour",
     "unknown key"),
    ("empty modalities", "modalities = []\n" + VALID, "modalities", "at least one"),
    ("override zero k", mrep("camera = { G = 2.0 }", "camera = { k = 0.0 }"),
     "units[1].capabilities.camera.k", "> 0"),
    ("override unknown key", mrep("camera = { G = 2.0 }", "camera = { M = 3.0 }"),
     "units[1].capabilities.camera.M", "unknown key"),
    ("override not a table", mrep("capabilities = { camera = {} }",
                                  "capabilities = { camera = true }"),
     "units[0].capabilities.camera", "expected a table"),
    ("capabilities not a table", mrep("capabilities = { camera = {} }", "capabilities = 3"),
     "units[0].capabilities", "expected a table"),
    ("unit G with modalities", mrep("capabilities = { camera = {} }",
                                    "G = 2.0\ncapabilities = { camera = {} }"),
     "units[0].G", "per modality: units[0].capabilities.<name>.G"),
    ("ambiguous desired", mrep("desired = { camera = 1.0, thermal = 0.5 }", "desired = 1.0"),
     "objectives[0].desired", "ambiguous with 2 modalities"),
    ("empty desired table", mrep("desired = { camera = 1.0, thermal = 0.5 }", "desired = {}"),
     "objectives[0].desired", "asks for no modality"),
    ("negative modality desired", mrep("thermal = 0.5", "thermal = -0.5"),
     "objectives[0].desired.thermal", ">= 0"),
    ("modality ramp not increasing", mrep("thermal = 0.5", "thermal = [[1.0, 0.5], [1.0, 0.7]]"),
     "objectives[0].desired.thermal", "strictly increasing"),
    ("capabilities without modalities", rep("max_speed = 1.0",
                                            "max_speed = 1.0\ncapabilities = { camera = {} }"),
     "units[0].capabilities", "needs a [[modalities]] table"),
    ("desired table without modalities", rep("desired = 1.0", "desired = { camera = 1.0 }"),
     "objectives[0].desired", "needs a [[modalities]] table"),
    ("modalities with generate", '[generate]\nn_units = 3\nn_objectives = 1\n'
     '[[modalities]]\nname = "camera"\n', "modalities", "together with [generate]"),
]
ALL = CATALOGUE + EXTRA + MODAL


# -- batched stepping (issue 14): the acceptance shapes and the equality of two results --
#: Per-step diagnostics compared exactly (integers, flags, stage codes).
EXACT = ("iterations", "converged", "promoted", "rank", "clipped", "stage", "rows",
         "relaxed", "fallbacks")
#: Per-step diagnostics compared to 1e-12.
CLOSE = ("task_residual", "null_ratio", "max_relaxation", "clip_correction")


def varied(kind: str, seed: int, duration: float = 0.3) -> cq.Scenario:
    """A random scenario of one of the acceptance shapes, with its gains, ranges,
    capability parameters and limits drawn per seed (all values differ per swarm)."""
    rng = np.random.default_rng(1000 + seed)
    controller = {"K": float(rng.uniform(0.1, 0.5)), "K_N": float(rng.uniform(300, 1500)),
                  "rho": float(rng.uniform(0.3, 0.7)),
                  "objective_rho": float(rng.uniform(0.2, 0.6))}
    n, m, c = {"free": (4, 2, 0), "cylinder": (4, 2, 1), "large": (20, 4, 0)}[kind]
    tables: dict[str, Any] = {"sim": {"duration": duration}, "controller": controller,
                              "capability": {"M": float(rng.choice([2.0, 3.0]))}}
    if kind == "cylinder":
        tables["controller"]["obstacle_rho"] = float(rng.uniform(0.3, 0.8))
        tables["shadows"] = {"enabled": True}
    sc = cq.random_scenario(n, m, c, seed=seed, **tables)
    speed = sc.max_speed * (0.25 if kind == "large" else 1.0)  # binding limits
    return sc.replace(G=rng.uniform(1.0, 1.3, n), A=rng.uniform(0.2, 0.4, n),
                      k=rng.uniform(0.8, 1.2, n), max_speed=speed,
                      max_acceleration=rng.uniform(1.5, 3.0, n))


def assert_same(batched: cq.Result, alone: cq.Result) -> None:
    for name in ("positions", "velocities", "coverage", "desired", "plant_velocities"):
        a, b = getattr(batched, name), getattr(alone, name)
        assert a.shape == b.shape, name
        assert float(np.abs(a - b).max(initial=0.0)) <= 1e-12, name
    np.testing.assert_array_equal(batched.t, alone.t)
    for name in EXACT:
        np.testing.assert_array_equal(batched.diagnostics[name], alone.diagnostics[name],
                                      err_msg=name)
    for name in CLOSE:
        np.testing.assert_allclose(batched.diagnostics[name], alone.diagnostics[name],
                                   rtol=0, atol=1e-12, err_msg=name)
    assert batched.meta["scenario"] == alone.meta["scenario"]
    assert batched.meta["steps"] == alone.meta["steps"]


class StepWatcher:
    """Reads a ``capswarm run`` child's stderr (its progress bar, ``| 12/60000 [``) in a
    thread, so that a test can wait until the closed loop has taken steps instead of
    sleeping a fixed time (an empty numba cache or a loaded machine delays the first
    step by seconds)."""

    def __init__(self, proc: Any) -> None:
        import re
        import threading

        self.proc, self.chunks = proc, []  # type: ignore[var-annotated]
        self._steps = re.compile(r"\| *(\d+)/\d+ \[")
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while True:
            ch = self.proc.stderr.read(64)
            if not ch:
                return
            self.chunks.append(ch)

    def steps(self) -> int:
        """The last step count the progress bar showed (0 before any)."""
        found = self._steps.findall("".join(self.chunks)[-4000:])
        return int(found[-1]) if found else 0

    def wait_for(self, steps: int, timeout: float = 120.0) -> None:
        """Return once the bar shows at least ``steps`` steps; fail on exit or timeout."""
        import time

        deadline = time.monotonic() + timeout
        while self.steps() < steps:
            assert self.proc.poll() is None, "the run ended: " + "".join(self.chunks)
            assert time.monotonic() < deadline, "no progress: " + "".join(self.chunks)
            time.sleep(0.05)

    def finish(self, timeout: float = 120.0) -> str:
        """Wait for the child to exit and return all it wrote to stderr."""
        self.proc.wait(timeout=timeout)
        self._thread.join(timeout=10.0)
        return "".join(self.chunks)


def law_excess(x: cq.StepSolution | cq.Result) -> float:
    """The largest correction the final projection onto the velocity sets made to a
    command [m/s]: a StepSolution's ``clip_correction``, or its largest over a Result's
    steps. A limit is the law's own (not only the clip's) where this stays at the law's
    tolerance: a command checked after the clip passes even with the law broken."""
    if isinstance(x, cq.Result):
        return float(np.max(x.diagnostics["clip_correction"], initial=0.0))
    return float(x.clip_correction)
