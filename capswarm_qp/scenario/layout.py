"""Random, valid scenario documents: :func:`random_document` (used by ``[generate]``
and :func:`~capswarm_qp.scenario.generate.random_scenario`).

Pure layout: this module builds a document of the scenario schema and imports nothing of
the loader, so that the loader can expand ``[generate]`` tables with it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import OptionError
from ..model.coverage import evaluate_coverage


def random_document(
    n_units: int, n_objectives: int, n_obstacles: int = 0, seed: int = 0
) -> dict[str, Any]:
    """The scenario document behind :func:`random_scenario` (also used by ``[generate]``).

    Units start on a jittered cubic grid of pitch 1 m (so no two start within the
    repulsion range 0.5 m), objectives lie inside the swarm's box, obstacles are vertical
    cylinders of radius 0.3-0.6 m clear of every start and objective. Desired values are
    the coverage at a second random configuration of the same swarm, hence reachable.
    Speed limits are mixed, log-uniform in [0.05, 1] m/s, so that the speed cones bind.

    Raises:
        OptionError: impossible sizes, or no room for the obstacles.
    """
    if n_units < 1 or n_objectives < 1 or n_obstacles < 0:
        raise OptionError("need n_units >= 1, n_objectives >= 1 and n_obstacles >= 0")
    rng = np.random.default_rng(seed)
    side = int(np.ceil((2 * n_units) ** (1 / 3)))  # grid with room to spare
    cells = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), -1).reshape(-1, 3)
    grid = cells.astype(float) + rng.uniform(-0.2, 0.2, cells.shape)
    grid[:, 2] += 1.0  # above the ground
    lo, hi = grid.min(axis=0), grid.max(axis=0)
    objectives = rng.uniform(lo, hi, (n_objectives, 3))

    centers: list[np.ndarray] = []
    radii: list[float] = []
    for _ in range(n_obstacles):  # obstacles only: few, placed once
        for _attempt in range(1000):
            c = rng.uniform(lo[:2], hi[:2])
            r = float(rng.uniform(0.3, 0.6))
            if (np.hypot(*(objectives[:, :2] - c).T).min() > r + 0.3 and all(
                    np.hypot(*(c - c2)) > r + r2 + 0.5 for c2, r2 in zip(centers, radii,
                                                                      strict=True))):
                centers.append(c)
                radii.append(r)
                break
        else:
            raise OptionError(f"cannot place {n_obstacles} obstacles among the objectives")
    ok = np.ones(len(grid), dtype=bool)
    for c, r in zip(centers, radii, strict=True):
        ok &= np.hypot(*(grid[:, :2] - c).T) > r + 0.3
    dist_obj = np.linalg.norm(grid[:, None, :] - objectives[None, :, :], axis=2)
    ok &= dist_obj.min(axis=1) > 0.6
    free = np.flatnonzero(ok)
    if free.size < n_units:
        raise OptionError("not enough free starting positions; use fewer obstacles")
    start = grid[rng.choice(free, n_units, replace=False)]

    G = np.ones(n_units)
    A = np.full(n_units, 0.3)
    k = np.ones(n_units)
    other = start + rng.normal(0.0, 0.5, start.shape)
    desired = evaluate_coverage(other, objectives, G, A, k, 2.0).V
    vmax = np.exp(rng.uniform(np.log(0.05), np.log(1.0), n_units))

    doc: dict[str, Any] = {
        "name": f"random_{n_units}x{n_objectives}x{n_obstacles}_s{seed}",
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
