"""The world's table of each agent's latest command, as arrays: one block's message is taken in with a few numpy
operations, not a Python call per agent (10,000 agents at 20 Hz were 90 ms of a 50 ms tick that way).

A row holds the command's tick, sequence number, ξ and receive time, and where its sources (`used`) are: the
message they came in (kept while some row refers to it) and the row's slice of it. Pure: no bus, no lock (the
world holds its own around every call).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CommandTable"]


class CommandTable:
    def __init__(self, n_agents: int, dim: int) -> None:
        self.n = n_agents
        self.have = np.zeros(n_agents, dtype=bool)  # a command is held (lockstep: for the current tick)
        self.tick = np.full(n_agents, -1, dtype=np.int64)
        self.seq = np.full(n_agents, -1, dtype=np.int64)
        self.xi = np.zeros((n_agents, dim))
        self.at_s = np.full(n_agents, -np.inf)  # time.monotonic() when it came
        self._msg = np.full(n_agents, -1, dtype=np.int64)  # the message its sources are in
        self._start = np.zeros(n_agents, dtype=np.int64)
        self._count = np.zeros(n_agents, dtype=np.int64)
        self._used: dict[int, np.ndarray] = {}  # message id → its sources, flat
        self._next_id = 0

    def put(self, agents: np.ndarray, xi: np.ndarray, used_start: np.ndarray, used_count: np.ndarray,
            used: np.ndarray, *, tick: int, seq: int, at_s: float) -> None:
        """Rows `agents` (distinct) take these commands; row i's sources are used[used_start[i]:][:used_count[i]]."""
        if not len(agents):
            return
        mid = self._next_id
        self._next_id += 1
        self._used[mid] = np.asarray(used, dtype=np.int64)
        self.have[agents] = True
        self.tick[agents], self.seq[agents], self.xi[agents], self.at_s[agents] = tick, seq, xi, at_s
        self._msg[agents], self._start[agents], self._count[agents] = mid, used_start, used_count
        if len(self._used) > 64:  # messages no row refers to any more
            live = set(np.unique(self._msg[self._msg >= 0]).tolist())
            self._used = {m: u for m, u in self._used.items() if m in live}

    def clear(self) -> None:
        """Lockstep: the next tick's commands start from none."""
        self.have[:] = False

    def edges(self, agents: np.ndarray) -> np.ndarray:
        """(E, 2) (k, j) of the rows `agents` (increasing): each one's sources, in the order its command gave them."""
        agents = np.asarray(agents, dtype=np.int64)
        counts = self._count[agents]
        if not len(agents) or not counts.any():
            return np.zeros((0, 2), dtype=np.int64)
        k = np.repeat(agents, counts)
        j = np.empty(len(k), dtype=np.int64)
        first = np.r_[0, np.cumsum(counts)[:-1]]
        msg = self._msg[agents]
        for mid in np.unique(msg[counts > 0]).tolist():
            rows = np.flatnonzero((msg == mid) & (counts > 0))
            c = counts[rows]
            # the slice of each row, gathered at once: position p of row r is start[r] + p
            offsets = np.repeat(self._start[agents[rows]] - np.r_[0, np.cumsum(c)[:-1]], c) + np.arange(c.sum())
            out = np.repeat(first[rows] - np.r_[0, np.cumsum(c)[:-1]], c) + np.arange(c.sum())
            j[out] = self._used[mid][offsets]
        return np.stack([k, j], axis=1)
