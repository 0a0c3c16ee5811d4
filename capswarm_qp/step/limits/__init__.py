"""Limits: hard bounds on the command (speed balls, distance rows), one module each."""

from .base import LIMITS, Limit, register_limit
from .distance import DistanceLimit
from .rate import RateLimit
from .speed import SpeedLimit

__all__ = ["LIMITS", "DistanceLimit", "Limit", "RateLimit", "SpeedLimit", "register_limit"]
