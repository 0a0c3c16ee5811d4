"""The crazyflow simulator in a child process (run as a script, never imported by the package).

Started by :class:`capswarm_qp.sim.plants.crazyflow_.CrazyflowPlant` as
``python _crazyflow_worker.py``; it imports only numpy and crazyflow (which must be imported
before scipy: it sets ``SCIPY_ARRAY_API=1``), so the parent's scipy is never affected. It
speaks pickled tuples over its stdin / stdout (stdout is moved to stderr first, so that
nothing the libraries print can corrupt the protocol); it ignores SIGINT (the parent
decides when a run stops) and exits on ``("close",)`` or at the end of its input (the
parent died).

Requests and replies (arrays in the simulator's frame, SI units):

    ("start", n, drone, freq, state_freq)   -> ("ready", {"mass", "controller_mass",
                                                          "drag" (3,), "gravity" (3,)})
    ("hover", positions (n,3), acc_sp (n,3), seconds) -> ("state", pos, vel, quat)
    ("step", pos_sp, vel_sp, acc_sp (ticks,n,3 each), physics_steps per tick)
                                            -> ("state", pos, vel, quat)
    ("close",)                              -> exits
    any failure                             -> ("error", "one line")

quat is (n, 4) as [x, y, z, w] (crazyflow's order).
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
from typing import Any


def _serve(inp: Any, out: Any) -> None:
    import numpy as np

    sim: Any = None

    def reply(*msg: Any) -> None:
        pickle.dump(msg, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    def state() -> tuple[Any, ...]:
        s = sim.data.states  # one transfer per array, not one per slice
        return ("state", np.asarray(s.pos)[0].astype(float), np.asarray(s.vel)[0].astype(float),
                np.asarray(s.quat)[0].astype(float))

    def command(pos_sp: Any, vel_sp: Any, acc_sp: Any = None) -> None:
        n = pos_sp.shape[0]
        cmd = np.zeros((1, n, 16))
        cmd[0, :, 0:3] = pos_sp
        cmd[0, :, 3:6] = vel_sp
        if acc_sp is not None:
            cmd[0, :, 6:9] = acc_sp
        cmd[0, :, 12] = 1.0  # yaw setpoint 0: quaternion [0, 0, 0, 1]
        sim.state_control(cmd)

    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:
            return
        try:
            kind = msg[0]
            if kind == "close":
                return
            if kind == "start":
                _, n, drone, freq, state_freq = msg
                import crazyflow  # noqa: F401 - before scipy: sets SCIPY_ARRAY_API=1
                from crazyflow import Control, Drone, Dynamics, Sim

                sim = Sim(n_worlds=1, n_drones=int(n), drone=Drone(drone),
                          dynamics=Dynamics.first_principles, control=Control.state,
                          freq=int(freq), state_freq=int(state_freq), device="cpu")
                sim.reset()
                params = sim.data.params
                drag = np.asarray(params.drag_matrix).reshape(-1, 3, 3)[0]
                reply("ready", {
                    "mass": float(np.asarray(params.mass).ravel()[0]),
                    "controller_mass": float(np.asarray(
                        sim.data.controls.state.params["mass"]).ravel()[0]),
                    "drag": np.abs(np.diag(drag)).astype(float),
                    "gravity": np.asarray(params.gravity_vec).reshape(-1, 3)[0].astype(float)})
            elif kind == "hover":
                _, positions, acc_sp, seconds = msg
                import jax.numpy as jnp

                sim.reset()
                n = positions.shape[0]
                quat = np.zeros((1, n, 4))
                quat[..., 3] = 1.0
                st = sim.data.states.replace(pos=jnp.asarray(positions[None]),
                                             vel=jnp.zeros((1, n, 3)),
                                             quat=jnp.asarray(quat),
                                             ang_vel=jnp.zeros((1, n, 3)))
                sim.data = sim.data.replace(states=st)
                per = sim.freq // sim.control_freq
                for _ in range(int(round(seconds * sim.control_freq))):
                    command(positions, np.zeros((n, 3)), acc_sp)
                    sim.step(per)
                reply(*state())
            elif kind == "step":
                _, pos_sp, vel_sp, acc_sp, per = msg  # (ticks, n, 3) each
                for k in range(pos_sp.shape[0]):
                    command(pos_sp[k], vel_sp[k], acc_sp[k])
                    sim.step(int(per))
                reply(*state())
            else:
                reply("error", f"unknown request {kind!r}")
        except Exception as exc:  # reported to the parent, which raises it
            reply("error", f"{type(exc).__name__}: {exc}".replace("\n", " "))


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    inp = os.fdopen(os.dup(0), "rb")
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed goes to stderr, not into the protocol
    sys.stdout = sys.stderr
    _serve(inp, out)


if __name__ == "__main__":
    main()
