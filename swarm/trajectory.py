"""The `trajectory.npz` contract."""

from swarm._trajectory import Trajectory

__all__ = ["Trajectory"]
