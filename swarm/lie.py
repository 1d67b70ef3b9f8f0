"""Lie groups SO(3), SE(2), SE(3) and R^n as batched closed forms over numpy arrays."""

from swarm._lie import GROUPS, SE2, SE3, SO3, LieGroup, Rn, get_group

__all__ = ["GROUPS", "SE2", "SE3", "SO3", "LieGroup", "Rn", "get_group"]
