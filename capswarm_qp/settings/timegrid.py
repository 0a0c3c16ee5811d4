"""The time grid of a run: a duration that is a whole number of steps dt."""

from __future__ import annotations

import math

from .spec import SettingError


def step_count(duration: float, dt: float, prefix: str = "") -> int:
    """Steps of a run, ``duration / dt``: a whole number >= 1 (to 1e-9 relative), so that
    a run ends exactly at its duration.

    Raises:
        SettingError: on key ``prefix + "duration"`` otherwise.
    """
    ratio = duration / dt
    steps = round(ratio) if math.isfinite(ratio) else 0
    if steps < 1:
        raise SettingError(prefix + "duration", f"must be at least one step dt = {dt:g} s, "
                                                f"got {duration:g} s")
    if abs(ratio - steps) > 1e-9 * ratio:
        raise SettingError(prefix + "duration", f"must be a whole number of steps dt = "
                                                f"{dt:g} s, got {duration:g} s ({ratio:.6g} "
                                                f"steps; nearest: {steps * dt:g} s)")
    return int(steps)
