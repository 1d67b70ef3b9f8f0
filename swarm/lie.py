"""Lie groups SO(3), SE(2), SE(3) and R^n as batched closed forms over numpy arrays, and the component-major
pose buffers and products their closed forms are written with (`pose_buffer`, `entries`, `sum_products`)."""

from swarm._lie import LieGroup, Rn, batch_shape, entries, pose_buffer, sum_products
from swarm._lie_groups import GROUPS, get_group
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3
from swarm._lie_so3 import SO3

__all__ = [
    "GROUPS",
    "SE2",
    "SE3",
    "SO3",
    "LieGroup",
    "Rn",
    "batch_shape",
    "entries",
    "get_group",
    "pose_buffer",
    "sum_products",
]
