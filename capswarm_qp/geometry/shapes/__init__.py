"""Obstacle shape types: the protocol, the registry and one module per shape.

Importing this package registers every shipped shape (``type`` key of the schema).
"""

from .base import SHAPES, ObstacleShape, ShadowModel, register
from .mesh import Meshes
from .primitives import Boxes, Capsules, FiniteCylinders, Spheres
from .vertical_cylinder import VerticalCylinders

__all__ = ["SHAPES", "Boxes", "Capsules", "FiniteCylinders", "Meshes", "ObstacleShape",
           "ShadowModel", "Spheres", "VerticalCylinders", "register"]
