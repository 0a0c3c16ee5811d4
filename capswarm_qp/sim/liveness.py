"""Deadlocks of a run: :class:`Deadlock` and :func:`deadlocks` (issue 23, liveness).

A deadlock is a standstill that the task does not explain: for at least ``window``
(default :data:`STALL_TIME`), while some task row is unmet (|V - Vd| > ``task_met``
at both ends of the window) and the task makes no progress (its largest error shrinks
by less than :data:`PROGRESS` over the window: a swarm that closes the last per mille
slowly is converging, not stuck),

- **swarm**: every unit's net displacement over the window is at most
  ``rest_speed * window`` (a unit that chatters in place counts as still); or
- **pair**: two units that are both still in that sense hold a surface gap within
  :data:`PAIR_MARGIN` of ``d_safe`` (a pair pressed together by the task, each waiting
  for the other), while the swarm as a whole is not stalled;

and a livelock, for at least :data:`LIVELOCK_TIME`, with the task unmet and making no
progress in the same sense outside a swarm standstill:

- **livelock**: the units that fly more than ``rest_speed`` times the window over it
  (path length: units circling an objective without end, a swarm that oscillates) while
  the task does not improve.

The figures come from the recorded positions and coverage alone, so they hold for any
backend, law or plant. Each episode is reported once, from the start of its first window
to the end of its last. The sidestep of the smooth law (:mod:`capswarm_qp.step.sidestep`)
is what resolves the head-on standstills this finds under the paper's law.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry.neighbours import neighbour_pairs
from .result import Result

#: Length of a standstill that counts as a deadlock [s].
STALL_TIME = 1.0
#: Length of motion without progress of the task that counts as a livelock [s].
LIVELOCK_TIME = 5.0
#: A task row within this of its desired value is met [-] (issue 23's acceptance).
TASK_MET = 1e-3
#: Relative decrease of the largest task error over a window that counts as progress [-].
PROGRESS = 0.05
#: A pair within this of d_safe counts as held at d_safe [m].
PAIR_MARGIN = 0.05
#: Samples per block of the displacement test.
BLOCK = 512
#: Evaluated samples per window for the pair test (a loop over time, never over pairs).
PAIR_SAMPLES = 10


@dataclass(frozen=True)
class Deadlock:
    """One standstill with the task unmet (module docstring).

    Attributes:
        kind: ``"swarm"`` (every unit still), ``"pair"`` (two still units at d_safe) or
            ``"livelock"`` (units that move while the task makes no progress).
        start: Start of the episode [s].
        end: End of the episode [s] (the run's end when it lasts to the end).
        units: The units involved (every unit for ``"swarm"``, the moving ones for
            ``"livelock"``).
    """

    kind: str
    start: float
    end: float
    units: tuple[int, ...]

    def describe(self) -> str:
        """``"swarm still 12.00-60.00 s"`` or ``"units 3, 4 at d_safe 20.10-25.30 s"``."""
        span = f"{self.start:.2f}-{self.end:.2f} s"
        if self.kind == "swarm":
            return f"swarm still with the task unmet {span}"
        if self.kind == "livelock":
            return (f"units {', '.join(map(str, self.units))} moving with the task unmet "
                    f"and not improving {span}")
        return f"units {', '.join(map(str, self.units))} held at d_safe {span}"


def _runs(mask: NDArray[np.bool_], join: int) -> NDArray[np.intp]:
    """Start and end (inclusive) index of each run of True in ``mask`` ``(K,)``, runs
    less than ``join`` samples apart merged: ``(r, 2)``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    start, end = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    if start.size > 1:
        keep = np.concatenate([[True], start[1:] - end[:-1] > join])
        start, end = start[keep], np.append(end[np.flatnonzero(keep)[1:] - 1], end[-1])
    return np.stack([start, end], axis=1)


def deadlocks(result: Result, radius: NDArray[np.float64], d_safe: float,
              rest_speed: float, window: float = STALL_TIME, task_met: float = TASK_MET
              ) -> list[Deadlock]:
    """The deadlocks of ``result`` (module docstring), in order of their start.

    Args:
        result: The run.
        radius: Body radii ``(n,)`` [m].
        d_safe: The scenario's safety margin [m].
        rest_speed: Net speed over a window under which a unit is still [m/s].
        window: Shortest standstill that counts [s].
        task_met: Largest |V - Vd| of a met row [-].
    """
    t, pos = result.t, result.positions
    if t.size < 2:
        return []
    dt = float(t[1] - t[0])
    W = max(1, int(round(window / dt)))
    if t.size <= W:
        return []
    V, Vd, _ = result.task_series()
    err = np.nanmax(np.abs(V - Vd), axis=1)  # (T+1,)
    unmet = err > task_met
    # window ending at sample k + W: unmet at both ends, and no progress
    unmet_w = unmet[W:] & unmet[:-W] & (err[W:] >= (1.0 - PROGRESS) * err[:-W])
    K, n = t.size - W, pos.shape[1]
    still = np.empty((K, n), dtype=bool)  # net displacement over the window, per unit
    for a in range(0, K, BLOCK):  # blocks of samples: no (T, n, 3) temporary
        b = min(K, a + BLOCK)
        step = pos[a + W:b + W] - pos[a:b]
        still[a:b] = np.einsum("kna,kna->kn", step, step) <= (rest_speed * W * dt) ** 2
    swarm = still.all(axis=1) & unmet_w
    found = [Deadlock("swarm", float(t[a]), float(t[b + W]), tuple(range(n)))
             for a, b in _runs(swarm, W)]
    reach = 2.0 * float(np.max(radius)) + d_safe + PAIR_MARGIN
    hits: list[NDArray[np.intp]] = []
    stride = max(1, W // PAIR_SAMPLES)
    candidates = np.flatnonzero(unmet_w & ~swarm & (still.sum(axis=1) >= 2))
    for k in candidates[candidates % stride == 0]:
        idx = np.flatnonzero(still[k])
        p = pos[k + W, idx]
        pairs = neighbour_pairs(p, reach)
        if pairs.shape[0] == 0:
            continue
        i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
        gap = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) - radius[i] - radius[j]
        held = gap <= d_safe + PAIR_MARGIN
        if held.any():
            hits.append(np.stack([np.full(int(held.sum()), k), i[held], j[held]], axis=1))
    if hits:
        h = np.concatenate(hits)
        h = h[np.lexsort((h[:, 0], h[:, 2], h[:, 1]))]  # by pair, then time
        new = np.ones(h.shape[0], dtype=bool)
        new[1:] = ((h[1:, 1] != h[:-1, 1]) | (h[1:, 2] != h[:-1, 2])
                   | (h[1:, 0] - h[:-1, 0] > stride))
        starts = np.flatnonzero(new)
        ends = np.append(starts[1:], h.shape[0]) - 1
        found += [Deadlock("pair", float(t[h[a, 0]]), float(t[h[b, 0] + W]),
                           (int(h[a, 1]), int(h[a, 2]))) for a, b in zip(starts, ends,
                                                                          strict=True)]
    found += _livelocks(result, err, unmet, swarm, W, rest_speed)
    return sorted(found, key=lambda d: (d.start, d.kind, d.units))


def _livelocks(result: Result, err: NDArray[np.float64], unmet: NDArray[np.bool_],
               swarm: NDArray[np.bool_], W: int, rest_speed: float) -> list[Deadlock]:
    """The livelocks (module docstring): windows of :data:`LIVELOCK_TIME` with the task
    unmet at both ends and no progress, none of whose samples begins a swarm
    standstill's window, and the units that fly over ``rest_speed`` times the window."""
    t, pos = result.t, result.positions
    dt = float(t[1] - t[0])
    L = max(1, int(round(LIVELOCK_TIME / dt)))
    if t.size <= L:
        return []
    stalled = unmet[L:] & unmet[:-L] & (err[L:] >= (1.0 - PROGRESS) * err[:-L])
    if swarm.any():  # a window that holds a swarm standstill's window is that deadlock
        before = np.concatenate([[0], np.cumsum(swarm)])  # swarm windows starting before k
        k = np.arange(stalled.size)
        stalled &= before[k + L - W + 1] == before[k]
    if not stalled.any():
        return []
    # path length of every unit up to each sample (T+1, n), in blocks of samples
    n = pos.shape[1]
    path = np.zeros((t.size, n))
    for a in range(0, t.size - 1, BLOCK):
        b = min(t.size - 1, a + BLOCK)
        d = np.diff(pos[a:b + 1], axis=0)
        step = np.sqrt(np.einsum("kna,kna->kn", d, d))
        path[a + 1:b + 1] = path[a] + np.cumsum(step, axis=0)
    out = []
    for a, b in _runs(stalled, L):
        flown = (path[L + a:L + b + 1] - path[a:b + 1]).max(axis=0)  # (n,)
        movers = np.flatnonzero(flown > rest_speed * L * dt)
        if movers.size:
            out.append(Deadlock("livelock", float(t[a]), float(t[b + L]),
                                tuple(int(i) for i in movers)))
    return out
