"""Communication graphs and their schedules (pure, seeded)."""

from topology._graphs import (
    binary_tree,
    complete,
    path,
    random_directed,
    ring,
    star,
    switch_base,
    symmetrise,
    to_adjacency,
)
from topology._schedule import FixedSchedule, PeriodicSchedule, Schedule, base_edges, build_schedule

__all__ = [
    "FixedSchedule",
    "PeriodicSchedule",
    "Schedule",
    "base_edges",
    "binary_tree",
    "build_schedule",
    "complete",
    "path",
    "random_directed",
    "ring",
    "star",
    "switch_base",
    "symmetrise",
    "to_adjacency",
]
