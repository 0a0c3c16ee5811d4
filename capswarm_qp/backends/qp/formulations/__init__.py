"""Formulations of the qp backend, one module each, registered by name."""

from .base import FORMULATIONS, QPFormulation, register_formulation
from .strict import Strict
from .weighted import Weighted

__all__ = ["FORMULATIONS", "QPFormulation", "Strict", "Weighted", "register_formulation"]
