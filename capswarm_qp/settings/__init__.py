"""One source of truth for every setting: its default, unit, bounds and one line of help.

Each group of settings is a frozen dataclass whose fields are declared with
:func:`setting` (:mod:`.groups` for the tables of a scenario file, :mod:`.qp` for the
qp backend's run options). The scenario loader (``[sim]``, ``[controller]``,
``[capability]``, ``[shadows]``, ``[defaults]``, ``[safety]``), ``Controller(**options)``
overrides, the command line's choices and the table in ``scenarios/README.md``
(:func:`markdown_table`, checked by a test) all read these declarations; the checks are
:func:`check_value` and each group's ``cross_check``, so a value is accepted or refused by
the same rule wherever it comes from. Nothing here imports the scenario loader or a
backend. ``capswarm settings`` prints the tables.
"""

from .groups import (
                     FILE_GROUPS,
                     STABLE_BLEND,
                     CapabilitySettings,
                     ControllerSettings,
                     DynamicsSettings,
                     SafetySettings,
                     ShadowSettings,
                     SimSettings,
                     UnitDefaults,
                     WorkspaceSettings,
                     obstacle_range,
                     repulsion_gain,
                     resolved_shadows,
                     shadow_blend,
                     sidestep_gain,
)
from .qp import QPOptions
from .spec import SettingError, SettingsGroup, Spec, check_value, kind_name, markdown_table, setting

__all__ = ["FILE_GROUPS", "STABLE_BLEND", "CapabilitySettings", "ControllerSettings",
           "DynamicsSettings",
           "QPOptions", "SafetySettings", "SettingError", "SettingsGroup", "ShadowSettings",
           "SimSettings", "Spec", "UnitDefaults", "WorkspaceSettings", "check_value",
           "kind_name", "markdown_table",
           "obstacle_range", "repulsion_gain", "resolved_shadows", "setting", "shadow_blend",
           "sidestep_gain"]
