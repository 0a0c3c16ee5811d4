"""Random, valid scenario documents: :func:`random_document` (used by ``[generate]``
and :func:`~capswarm_qp.scenario.generate.random_scenario`).

Pure layout: this module builds a document of the scenario schema and imports nothing of
the loader, so that the loader can expand ``[generate]`` tables with it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import OptionError
from ..model.coverage import evaluate_coverage
from ..values import count

#: Largest layout :func:`random_document` builds [bytes]: the document's Python objects,
#: the start grid and the coverage of the desired values (as ``simulate`` does for
#: results, a larger request is refused before anything is allocated).
MAX_LAYOUT_BYTES = 4e9
#: Most obstacles generated (each is handled on its own in every step).
MAX_OBSTACLES = 1000
_CHUNK = 4096  # grid cells per block of unit-objective distances


def layout_bytes(n_units: int, n_objectives: int, n_obstacles: int, side: int) -> float:
    """Memory a layout on a grid of ``side``^3 cells needs [bytes] (an upper estimate)."""
    cells = float(side) ** 3
    return (1000.0 * (n_units + n_objectives + n_obstacles) + 200.0 * n_units * n_objectives
            + 120.0 * cells + 32.0 * min(cells, _CHUNK) * n_objectives)


def check_sizes(n_units: object, n_objectives: object, n_obstacles: object = 0,
                seed: object = 0) -> tuple[int, int, int, int]:
    """The sizes of :func:`random_document` as integers, checked without building
    anything (in microseconds): the rules of its ``Raises``.

    Raises:
        OptionError: naming the size at fault.
    """
    n = count(n_units, "n_units", 1)
    m = count(n_objectives, "n_objectives", 1)
    c = count(n_obstacles, "n_obstacles", 0)
    s = count(seed, "seed", 0)
    if c > MAX_OBSTACLES:
        raise OptionError(f"n_obstacles must be <= {MAX_OBSTACLES} (every obstacle is "
                          f"handled on its own in each step), got {c}")
    exact = 1000 * (n + m + c) + 200 * n * m  # integers first: no overflow
    need = float(exact) if exact <= MAX_LAYOUT_BYTES else math.inf
    if need <= MAX_LAYOUT_BYTES:
        need = layout_bytes(n, m, c, int(np.ceil((2 * n) ** (1 / 3))))
    if need > MAX_LAYOUT_BYTES:
        shown = (f"{need / 1e9:.3g}" if math.isfinite(need)
                 else f"more than {exact / 1e9:.3g}" if exact < 10**300
                 else f"about 10^{len(str(exact)) - 10}")
        raise OptionError(f"n_units = {_big(n)} and n_objectives = {_big(m)} would need "
                          f"{shown} GB to lay out (limit {MAX_LAYOUT_BYTES / 1e9:g} GB): use "
                          f"fewer units or objectives")
    return n, m, c, s


def _big(k: int) -> str:
    """A count for a message (``10^400`` rather than 401 digits)."""
    return str(k) if k < 10**15 else f"about 10^{len(str(k)) - 1}"


def random_document(
    n_units: int, n_objectives: int, n_obstacles: int = 0, seed: int = 0
) -> dict[str, Any]:
    """The scenario document behind :func:`random_scenario` (also used by ``[generate]``).

    Units start on a jittered cubic grid of pitch 1 m (so no two start within the
    repulsion range 0.5 m), objectives lie inside the swarm's box, obstacles are vertical
    cylinders of radius 0.3-0.6 m clear of every start and objective. Desired values are
    the coverage at a second random configuration of the same swarm, hence reachable.
    Speed limits are mixed, log-uniform in [0.05, 1] m/s, so that the speed cones bind.
    The grid has about 2 n cells; when the obstacles or the free starting cells do not fit,
    the grid grows (by a quarter of its side, the same random stream going on) until they
    do, so every size within the budget gets a layout.

    Raises:
        OptionError: sizes that are not integers (n_units, n_objectives >= 1; n_obstacles,
            seed >= 0), more than :data:`MAX_OBSTACLES` obstacles, or a layout beyond
            :data:`MAX_LAYOUT_BYTES`.
    """
    n, m, c, seed = check_sizes(n_units, n_objectives, n_obstacles, seed)
    rng = np.random.default_rng(seed)
    side = int(np.ceil((2 * n) ** (1 / 3)))  # grid with room to spare
    while True:
        made = _attempt(rng, side, n, m, c)
        if made is not None:
            break
        side += max(1, side // 4)
        if layout_bytes(n, m, c, side) > MAX_LAYOUT_BYTES:  # pragma: no cover - c is capped
            raise OptionError(f"no room for {n} units, {m} objectives and {c} obstacles "
                              f"within {MAX_LAYOUT_BYTES / 1e9:g} GB")
    start, objectives, centers, radii = made

    G = np.ones(n)
    A = np.full(n, 0.3)
    k = np.ones(n)
    other = start + rng.normal(0.0, 0.5, start.shape)
    desired = evaluate_coverage(other, objectives, G, A, k, 2.0).V
    vmax = np.exp(rng.uniform(np.log(0.05), np.log(1.0), n))

    doc: dict[str, Any] = {
        "name": f"random_{n}x{m}x{c}_s{seed}",
        "description": "random_scenario()",
        "sim": {"dt": 0.01, "duration": 1.0},
        "units": [{"position": p.tolist(), "max_speed": float(v)}
                  for p, v in zip(start, vmax, strict=True)],
        "objectives": [{"position": o.tolist(), "desired": float(d)}
                       for o, d in zip(objectives, desired, strict=True)],
        "obstacles": [{"type": "cylinder", "center": c.tolist(), "radius": r}
                      for c, r in zip(centers, radii, strict=True)],
    }
    return doc


def _attempt(rng: np.random.Generator, side: int, n: int, m: int, c: int
             ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[float]] | None:
    """Starts, objectives, obstacle centres and radii on a grid of ``side``^3 cells, or
    None when the obstacles or the free starting cells do not fit."""
    cells = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), -1).reshape(-1, 3)
    grid = cells.astype(float) + rng.uniform(-0.2, 0.2, cells.shape)
    grid[:, 2] += 1.0  # above the ground
    lo, hi = grid.min(axis=0), grid.max(axis=0)
    objectives = rng.uniform(lo, hi, (m, 3))

    centers: list[np.ndarray] = []
    radii: list[float] = []
    for _ in range(c):  # obstacles only: few, placed once
        for _try in range(1000):
            center = rng.uniform(lo[:2], hi[:2])
            r = float(rng.uniform(0.3, 0.6))
            if np.hypot(*(objectives[:, :2] - center).T).min() > r + 0.3 and (
                    not centers or bool(np.all(np.hypot(*(center - np.array(centers)).T)
                                               > r + np.array(radii) + 0.5))):
                centers.append(center)
                radii.append(r)
                break
        else:
            return None
    ok = np.ones(len(grid), dtype=bool)
    for center, r in zip(centers, radii, strict=True):
        ok &= np.hypot(*(grid[:, :2] - center).T) > r + 0.3
    for a in range(0, len(grid), _CHUNK):  # blocks keep the memory at _CHUNK x m
        block = np.linalg.norm(grid[a:a + _CHUNK, None, :] - objectives[None, :, :], axis=2)
        ok[a:a + _CHUNK] &= block.min(axis=1) > 0.6
    free = np.flatnonzero(ok)
    if free.size < n:
        return None
    return grid[rng.choice(free, n, replace=False)], objectives, centers, radii
