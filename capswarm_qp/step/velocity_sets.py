"""The velocity sets of one step, :class:`VelocitySets`: each unit's speed ball, and with
rate limits its rate ball (``formulations/smooth_commands.md``, "Rate limits"). The step
problem describes them; the backends project onto them
(:mod:`capswarm_qp.backends.balls`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class VelocitySets:
    """The velocity sets of one step.

    Attributes:
        radius: Speed limits r ``(n,)`` [m/s].
        center: Rate-ball centres c (the previous command) ``(n, 3)`` [m/s], or None.
        rate: Rate-ball radii s = a_max dt ``(n,)`` [m/s], or None.
    """

    radius: NDArray[np.float64]
    center: NDArray[np.float64] | None = None
    rate: NDArray[np.float64] | None = None

    @property
    def rate_limited(self) -> bool:
        return self.center is not None and self.rate is not None

    def excess(self, x: NDArray[np.float64]) -> float:
        """Largest relative excess over the sets, max(|x|/r, |x - c|/s) - 1 [-]."""
        speed = np.sqrt(np.einsum("na,na->n", x, x))
        out = float((speed / self.radius).max(initial=0.0)) - 1.0
        if self.center is not None and self.rate is not None:
            w = x - self.center
            out = max(out, float((np.sqrt(np.einsum("na,na->n", w, w))
                                  / np.maximum(self.rate, 1e-300)).max(initial=0.0)) - 1.0)
        return out
