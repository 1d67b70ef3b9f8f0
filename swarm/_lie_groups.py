"""The groups by the name a scenario's `group` field gives: `GROUPS` (SO3, SE2, SE3, R2, R3) and `get_group`,
which adds any other R^n on first use.
"""

from __future__ import annotations

from swarm._lie import LieGroup, Rn
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3
from swarm._lie_so3 import SO3

__all__ = ["GROUPS", "get_group"]


GROUPS: dict[str, type[LieGroup]] = {"SO3": SO3, "SE2": SE2, "SE3": SE3, "R2": Rn.of(2), "R3": Rn.of(3)}


def get_group(name: str) -> type[LieGroup]:
    """The group class for a scenario's `group` field: SO3, SE2, SE3 or Rn (e.g. R2)."""
    if name in GROUPS:
        return GROUPS[name]
    if name.startswith("R") and name[1:].isdigit():
        GROUPS[name] = Rn.of(int(name[1:]))
        return GROUPS[name]
    raise ValueError(f"unknown group {name!r}; expected one of SO3, SE2, SE3, Rn (e.g. R2)")
