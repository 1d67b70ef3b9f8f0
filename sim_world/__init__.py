"""The world: exact integration of the agents' motion, and the in-process reference swarm."""

from sim_world._dynamics import integrate, orthonormalise
from sim_world._reference import ReferenceSwarm, run_reference

__all__ = ["ReferenceSwarm", "integrate", "orthonormalise", "run_reference"]
