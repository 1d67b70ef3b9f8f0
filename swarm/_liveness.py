"""Which agents are alive, from liveliness tokens that name them by the process: one token per process, not per agent.

An agent process declares `alive/agent/<ids>` once its subscriptions are in place: `K` for a single agent
(`swarm agent --id K`), `LO-HI` for a hosted block (`--ids LO-HI`). When agents of a block leave (a scripted kill,
`swarm kill K`), the host declares the runs of agents still there (`0-6`, `8-2499`) before it withdraws the token
that named them all, so an agent is alive exactly while some live token names it, and every consumer (the world,
the agents' neighbours, the collector, the recorder, the status line) derives per-agent joins and losses from
the same few tokens. Pure: no bus, no clock.
"""

from __future__ import annotations

import threading

import numpy as np

from swarm._trajectory import unique_ints

__all__ = ["AgentTokens", "agent_token_ids", "agents_of_token"]


def agents_of_token(key: str, prefix: str, *, n_agents: int | None = None) -> range | None:
    """The agents a liveliness key names: `<prefix>K` → K..K, `<prefix>LO-HI` → LO..HI (inclusive); None for a key
    outside `prefix`, a malformed id, or (given `n_agents`) agents beyond the run's."""
    if not key.startswith(prefix):
        return None
    lo, sep, hi = key[len(prefix):].partition("-")
    if not lo.isdigit() or (sep and not hi.isdigit()):
        return None
    first, last = int(lo), int(hi) if sep else int(lo)
    if first > last or (n_agents is not None and last >= n_agents):
        return None
    return range(first, last + 1)


def agent_token_ids(present: np.ndarray, *, single: bool) -> list[str]:
    """The `<ids>` of the agent tokens that name exactly the sorted agents `present`: `K` for a single agent,
    else one `LO-HI` per run of consecutive ids."""
    a = np.asarray(present, dtype=np.int64)
    if not len(a):
        return []
    if single:
        return [str(int(k)) for k in a]
    breaks = np.flatnonzero(np.diff(a) != 1)
    starts, ends = a[np.r_[0, breaks + 1]], a[np.r_[breaks, len(a) - 1]]
    return [f"{s}-{e}" for s, e in zip(starts.tolist(), ends.tolist(), strict=True)]


class AgentTokens:
    """The live agent tokens under `prefix` (e.g. `swarm/<run>/alive/agent/`) as per-agent coverage: agent k is
    alive while some live token names it. `update(key, alive)` returns the agents that joined and the agents that
    left by that change (each sorted, int64); a token announced twice, or withdrawn when not live, changes
    nothing. Thread-safe: liveliness callbacks may come on any thread."""

    def __init__(self, prefix: str, n_agents: int) -> None:
        self.prefix, self.n_agents = prefix, n_agents
        self._cover = np.zeros(n_agents, dtype=np.int32)
        self._live: dict[str, range] = {}
        self._lock = threading.Lock()
        self.changes = 0  # token changes that moved some agent: a cheap "anything new?" for waiters

    def update(self, key: str, alive: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """None when `key` is no agent token of this run; else (joined, left)."""
        ids = agents_of_token(key, self.prefix, n_agents=self.n_agents)
        if ids is None:
            return None
        empty = np.zeros(0, dtype=np.int64)
        with self._lock:
            if alive == (key in self._live):
                return empty, empty
            part = self._cover[ids.start:ids.stop]
            if alive:
                self._live[key] = ids
                joined = np.flatnonzero(part == 0) + ids.start
                part += 1
                moved = (joined, empty)
            else:
                del self._live[key]
                part -= 1
                moved = (empty, np.flatnonzero(part == 0) + ids.start)
            if len(moved[0]) or len(moved[1]):
                self.changes += 1
            return moved

    def alive_mask(self) -> np.ndarray:
        with self._lock:
            return self._cover > 0

    def count(self) -> int:
        with self._lock:
            return int(np.count_nonzero(self._cover))

    def missing(self, ids) -> np.ndarray:
        """The agents of `ids` no live token names (sorted)."""
        a = unique_ints(np.asarray(list(ids) if not isinstance(ids, np.ndarray | range) else ids, dtype=np.int64))
        with self._lock:
            return a[self._cover[a] == 0]
