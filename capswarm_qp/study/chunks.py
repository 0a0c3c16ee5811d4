"""How a sweep's runs are cut into Dask tasks (chunks).

By default (``chunk_size=None``, ``--chunk-size auto``) the runs that
:func:`capswarm_qp.simulate_batch` can step as one batch (same backend, options, duration,
dt and :func:`~capswarm_qp.sim.batch.batch_group`: pinv runs of one shape, and qp runs
of one shape with the batchable options, strict dual-newton first) are grouped, and each
group is cut into chunks of :func:`auto_chunk_size` runs, each chunk one task stepped as
one batch; every other run (other qp options, modalities, quadrotor plants, a custom
``simulate_fn``) is a task of its own, which batching would not speed up and which keeps
the progress live and the loss of a killed worker to one run.

With an explicit ``chunk_size`` N the runs (ordered by shape) are cut into chunks of N
whatever they hold (N = 1: one run per task).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

from ..errors import CapswarmError
from ..scenario.loader import scenario_from_dict
from .runner import RunSpec, group_key, shape_order

#: Chunks per worker thread that the automatic size aims at (the tasks of a group).
TASKS_PER_THREAD = 4
#: Largest automatic chunk: a killed worker loses at most this many runs' work, and the
#: progress bar moves at least every this many runs per worker.
MAX_AUTO_CHUNK = 32


def auto_chunk_size(runs: int, threads: int) -> int:
    """Runs per task for a group of ``runs`` batchable runs on ``threads`` workers:
    about ``runs / (4 threads)``, between 1 and :data:`MAX_AUTO_CHUNK`."""
    return max(1, min(MAX_AUTO_CHUNK, math.ceil(runs / (TASKS_PER_THREAD * max(1, threads)))))


def batch_group_of(spec: RunSpec) -> tuple[Any, ...] | None:
    """The key of the runs ``spec`` can share a batch with (None: it runs alone)."""
    from ..sim.batch import batch_group

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sc = scenario_from_dict(dict(spec.document), source=spec.source)
            shape = batch_group(sc, spec.backend, duration=spec.duration, dt=spec.dt,
                                **spec.options)
    except CapswarmError:  # the run will report it in its own row
        return None
    return None if shape is None else (group_key(spec), shape)


def plan_chunks(todo: Sequence[RunSpec], threads: int, chunk_size: int | None = None,
                batchable: bool = True) -> list[list[RunSpec]]:
    """The tasks of a sweep, in submission order.

    Args:
        todo: The runs to do, in sweep order.
        threads: Worker threads of the cluster.
        chunk_size: Runs per task; None: automatic (see the module's docstring).
        batchable: False when the runs cannot be batched (a custom ``simulate_fn``):
            the automatic size is then 1.
    """
    if chunk_size is not None:
        if chunk_size == 1:
            return [[spec] for spec in todo]
        ordered = sorted(todo, key=shape_order)
        return [ordered[i:i + chunk_size] for i in range(0, len(ordered), chunk_size)]
    if not batchable:
        return [[spec] for spec in todo]
    groups: dict[Any, list[RunSpec]] = {}
    alone: list[list[RunSpec]] = []
    for spec in todo:
        key = batch_group_of(spec)
        if key is None:
            alone.append([spec])
        else:
            groups.setdefault(key, []).append(spec)
    chunks = list(alone)
    for members in groups.values():
        size = auto_chunk_size(len(members), threads)
        count = math.ceil(len(members) / size)  # near-equal chunks of at most size
        bounds = [round(i * len(members) / count) for i in range(count + 1)]
        chunks += [members[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]
    return sorted(chunks, key=lambda chunk: chunk[0].index)
