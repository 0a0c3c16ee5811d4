"""Geometry: obstacle shapes, surface distances and distance rows, shadows, neighbours."""

from .neighbours import min_pair_distance, neighbour_pairs
from .obstacles import Obstacles
from .shapes import SHAPES, ObstacleShape, VerticalCylinders

__all__ = ["SHAPES", "ObstacleShape", "Obstacles", "VerticalCylinders", "min_pair_distance",
           "neighbour_pairs"]
