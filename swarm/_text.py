"""Agent lists as text a person can read at any N: ranges and counts, never thousands of numbers on one line."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from swarm._trajectory import unique_ints

__all__ = ["agents_text", "alive_text", "id_ranges"]


def id_ranges(ids: Iterable[int], *, limit: int = 8) -> str:
    """Sorted distinct ids as ranges: "0–2, 7, 9–12"; past `limit` ranges the first ones and how many more:
    "0, 2, 4, … (500 in all, in 500 runs)". Ids carry no thousands separator (the comma separates them)."""
    a = unique_ints(np.asarray(list(ids) if not isinstance(ids, np.ndarray) else ids, dtype=np.int64))
    if not len(a):
        return ""
    breaks = np.flatnonzero(np.diff(a) != 1)
    starts = a[np.r_[0, breaks + 1]]
    ends = a[np.r_[breaks, len(a) - 1]]
    parts = [f"{s}" if s == e else (f"{s}, {e}" if e == s + 1 else f"{s}–{e}")
             for s, e in zip(starts.tolist()[:limit], ends.tolist()[:limit], strict=True)]
    text = ", ".join(parts)
    if len(starts) > limit:
        text += f", … ({len(a):,} in all, in {len(starts):,} runs)"
    return text


def agents_text(ids: Iterable[int], n_agents: int | None = None, *, limit: int = 8) -> str:
    """"none", "all 10,000 agents" (every one of n_agents), "agent 7" or "agents 0–2, 7"."""
    a = unique_ints(np.asarray(list(ids) if not isinstance(ids, np.ndarray) else ids, dtype=np.int64))
    if not len(a):
        return "none"
    if n_agents is not None and len(a) == n_agents and n_agents > 1:
        return f"all {n_agents:,} agents"
    return ("agent " if len(a) == 1 else "agents ") + id_ranges(a, limit=limit)


def alive_text(keys: Iterable[str]) -> str:
    """Liveliness keys (…/alive/<role>/<id>, <id> a number or a block LO-HI) in a line, the ids of each role as
    ranges: "coordinator, world, agent 0–2499, block-ready 2500–4999"."""
    by_role: dict[str, list[int]] = {}
    other: list[str] = []
    for key in sorted(keys):
        parts = str(key).split("/")
        lo, sep, hi = parts[-1].partition("-")
        if len(parts) >= 2 and lo.isdigit() and (not sep or (hi.isdigit() and int(lo) <= int(hi))):
            by_role.setdefault(parts[-2], []).extend(range(int(lo), int(hi if sep else lo) + 1))
        else:
            other.append(str(key))
    named = [role if ids == [0] and role in ("world", "coordinator") else f"{role} {id_ranges(ids)}"
             for role, ids in sorted(by_role.items(), key=lambda kv: (kv[0] not in ("world", "coordinator"), kv[0]))]
    return ", ".join(named + other) or "nothing"
