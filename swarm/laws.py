"""The paper's coordination laws as pure functions over arrays (SPEC.md A.2)."""

from swarm._laws import (
    LAWS,
    SO3_UNDERACTUATED,
    Actuation,
    Gains,
    Law,
    Neighbourhood,
    get_law,
    segment_sum,
    steering_actuation,
)

__all__ = [
    "LAWS",
    "SO3_UNDERACTUATED",
    "Actuation",
    "Gains",
    "Law",
    "Neighbourhood",
    "get_law",
    "segment_sum",
    "steering_actuation",
]
