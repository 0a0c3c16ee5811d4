"""Secondary fields (eq. 7, 8): one module per field, registered in summation order."""

from .base import FIELDS, SecondaryField, register_field
from .line_of_sight import LineOfSight
from .objective_repulsion import ObjectiveRepulsion
from .obstacle_repulsion import ObstacleRepulsion
from .repulsion import D_FLOOR, point_repulsion, repulsion_magnitude, surface_repulsion
from .unit_repulsion import UnitRepulsion

__all__ = ["D_FLOOR", "FIELDS", "LineOfSight", "ObjectiveRepulsion", "ObstacleRepulsion",
           "SecondaryField", "UnitRepulsion", "point_repulsion", "register_field",
           "repulsion_magnitude", "surface_repulsion"]
