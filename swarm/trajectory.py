"""The `trajectory.npz` contract."""

from swarm._trajectory import DENSE_MAX_ENTRIES, DeliveredEdges, TickBatch, Trajectory, unique_ints

__all__ = ["DENSE_MAX_ENTRIES", "DeliveredEdges", "TickBatch", "Trajectory", "unique_ints"]
