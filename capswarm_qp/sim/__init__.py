"""Simulation and results: the controller, the closed loop, the saved run."""

from .batch import simulate_batch
from .controller import Controller
from .result import Result
from .simulate import SimulationInterrupted, simulate

__all__ = ["Controller", "Result", "SimulationInterrupted", "simulate", "simulate_batch"]
