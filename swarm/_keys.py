"""Key expressions: every key of a run, in one place.

Everything a run puts lives under `swarm/<run-id>/` (`Keys`), so runs never cross. The per-agent flows name the
block of agents a message is about in their key, `LO-HI` (`format_block`, `parse_block`): a single agent K is the
block `K-K`, a host its range.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Keys", "format_block", "parse_block"]


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run. Everything lives under `swarm/<run-id>/`, so runs never cross."""

    run_id: str

    def __post_init__(self) -> None:
        if not self.run_id or any(c in self.run_id for c in "/*$?#[] "):
            raise ValueError(f"run id {self.run_id!r}: must be non-empty, without / * $ ? # [ ] or spaces")

    @property
    def root(self) -> str:
        return f"swarm/{self.run_id}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"

    def poses(self, block: str) -> str:
        """World → the process of agents `block` (`LO-HI`; a single agent K is `K-K`): their poses."""
        return f"{self.root}/world/poses/{block}"

    def sensed(self, block: str) -> str:
        """World → the process of agents `block`, relative sensing: what their sensors gave."""
        return f"{self.root}/world/sensed/{block}"

    def states(self, block: str) -> str:
        """The process of agents `block` → their out-neighbours, the coordinator: their states."""
        return f"{self.root}/block/{block}/state"

    def cmds(self, block: str) -> str:
        """The process of agents `block` → the world, the coordinator: their commands."""
        return f"{self.root}/block/{block}/cmd"

    def link_stats(self, block: str) -> str:
        """An agent (block `K-K`) or a host (`LO-HI`) → the recorder: its in-links' delivery and latency."""
        return f"{self.root}/links/{block}"

    @property
    def world_tick(self) -> str:
        return f"{self.root}/world/tick"

    def control(self, what: str = "run") -> str:
        return f"{self.root}/control/{what}"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    def alive(self, role: str, k: int | str = 0) -> str:
        return f"{self.root}/alive/{role}/{k}"

    def alive_all(self, role: str = "*") -> str:
        return f"{self.root}/alive/{role}/*"

    @staticmethod
    def last_segment_int(key: str, *, from_end: int = 1) -> int | None:
        try:
            return int(str(key).split("/")[-from_end])
        except (ValueError, IndexError):
            return None


def format_block(lo: int, hi: int) -> str:
    return f"{lo}-{hi}"


def parse_block(text: str) -> tuple[int, int] | None:
    """'LO-HI' → (LO, HI) with 0 ≤ LO ≤ HI, else None."""
    lo, sep, hi = str(text).partition("-")
    if not sep or not lo.isdigit() or not hi.isdigit() or int(lo) > int(hi):
        return None
    return int(lo), int(hi)
