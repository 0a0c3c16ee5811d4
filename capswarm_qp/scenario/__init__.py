"""Scenarios: the validated record, the TOML loader, random layouts."""

from .generate import random_scenario
from .layout import random_document
from .loader import load_scenario, scenario_from_dict
from .profile import DesiredProfile
from .record import Scenario

__all__ = ["DesiredProfile", "Scenario", "load_scenario", "random_document",
           "random_scenario", "scenario_from_dict"]
