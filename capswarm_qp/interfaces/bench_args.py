"""Checks of ``capswarm bench``'s arguments, made before anything is built, written or run.

Command-line document: ``README.md`` (section "Command line"). :func:`parse_sizes` reads
``--sizes``; :func:`check_size` refuses a size (n, m) beyond the random layout's bounds
without laying it out; :func:`check_bench` refuses a whole benchmark of
:func:`~capswarm_qp.interfaces.bench.run_bench` (counts, names, sizes, the memory of
``warmup + steps`` steps), each in one line naming the option. The batched benchmark
(``bench_batch.py``) checks its batch sizes with the same size and memory helpers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..errors import OptionError
from ..scenario.layout import check_sizes
from ..sim.simulate import MAX_RESULT_BYTES, run_bytes
from ..values import count

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..scenario.record import Scenario

DEFAULT_SIZES = ((4, 2), (20, 4), (100, 10), (500, 20), (1000, 50))


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"4x2,100x10"`` -> ``[(4, 2), (100, 10)]``."""
    out = []
    for part in text.split(","):
        try:
            n, m = (int(v) for v in part.lower().split("x"))
        except ValueError:
            raise OptionError(f"--sizes: expected NxM pairs like 4x2,100x10, got {part!r}"
                              ) from None
        if n < 1 or m < 1:
            raise OptionError(f"--sizes: n and m must be >= 1, got {part!r}")
        out.append((n, m))
    return out


def bench_obstacles(n: int) -> int:
    """Number of cylinders of the scenario benchmarked with ``n`` units."""
    return 0 if n < 20 else min(5, n // 20)


def check_size(n: int, m: int, seed: int) -> tuple[int, int]:
    """``(n, m)`` if :func:`~capswarm_qp.interfaces.bench.bench_scenario` can lay it out
    (the bounds of :func:`~capswarm_qp.scenario.layout.random_document`), checked without
    building it.

    Raises:
        OptionError: naming ``--sizes``.
    """
    try:
        n, m, _, _ = check_sizes(n, m, bench_obstacles(n) if isinstance(n, int) else 0,
                                 seed)
    except OptionError as exc:
        raise OptionError(f"--sizes: size {shown(n)}x{shown(m)}: {exc}") from None
    return n, m


def shown(k: object) -> str:
    """A count for a message (``about 10^400`` rather than 401 digits)."""
    text = str(k)
    return text if len(text) <= 15 else f"about 10^{len(text) - 1}"


def gigabytes(need: float) -> str:
    """``need`` bytes in GB for a message."""
    return f"{need / 1e9:.3g}" if np.isfinite(need) else "more than 10^300"


def check_bench(sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES,
                backends: Sequence[str] = ("pinv", "qp"),
                solvers: Sequence[str] = ("clarabel",),
                formulations: Sequence[str] = ("strict",), steps: int = 50,
                warmup: int = 5, seed: int = 0,
                scenarios: Sequence[Scenario] | None = None) -> None:
    """Refuse a benchmark :func:`run_bench` cannot run, before anything is made or run
    (in well under a second): counts that are not integers (``steps`` >= 1, ``warmup`` and
    ``seed`` >= 0), unknown backends, formulations or solvers, sizes beyond the random
    layout's bounds, and runs whose ``warmup + steps`` steps would hold more than
    :data:`~capswarm_qp.sim.simulate.MAX_RESULT_BYTES` (the rule of
    :func:`~capswarm_qp.simulate`).

    Raises:
        OptionError: naming the option (``--steps``, ``--sizes``, ...).
    """
    from ..backends.qp.formulations import FORMULATIONS

    steps = count(steps, "--steps", 1)
    warmup = count(warmup, "--warmup", 0)
    seed = count(seed, "--seed", 0)
    for b in backends:
        if b not in ("pinv", "qp"):
            raise OptionError(f"--backends: unknown backend {b!r} (expected pinv, qp)")
    if not backends:
        raise OptionError("--backends: expected at least one of pinv, qp")
    for f in formulations:
        if f not in FORMULATIONS:
            raise OptionError(f"--formulations: unknown formulation {f!r} (expected one "
                              f"of: {', '.join(FORMULATIONS)})")
    if "qp" in backends:
        from ..backends.qp.solvers import make_chain
        from ..settings import QPOptions

        if not solvers or not formulations:
            raise OptionError("--solvers and --formulations: expected at least one each "
                              "with --backends qp")
        for s in solvers:
            make_chain(QPOptions(solver=s), 1)
    if scenarios is not None:
        shapes = [(sc.n_units, sc.n_task, sc.name) for sc in scenarios]
    else:
        shapes = [(*check_size(n, m, seed), f"{n}x{m}") for n, m in sizes]
    for n, m, label in shapes:
        need = run_bytes(n, m, warmup + steps)
        if need > MAX_RESULT_BYTES:
            raise OptionError(f"--steps {shown(steps)} and --warmup {shown(warmup)}: a run of "
                              f"{label} would hold {gigabytes(need)} GB (limit "
                              f"{MAX_RESULT_BYTES / 1e9:g} GB, as a run's results): use "
                              f"fewer steps")
