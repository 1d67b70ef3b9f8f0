"""The trajectory contract every run honours (reference, lockstep, realtime, recording).

`trajectory.npz` holds t (T,), g (T, N, d, d), xi (T, N, n) — the applied left velocities over
[t_i, t_i + dt) — aux (T, N, m), and the delivered graph as one edge list over the run: `edge_sample`,
`edge_receiver`, `edge_sender` (E,) int32, edge e saying that agent edge_sender[e]'s information reached agent
edge_receiver[e] at sample edge_sample[e], sorted by (sample, receiver, sender); `alive` (T, N), whether the
agent was part of the run at that step (a dead agent neither moves nor updates, and its aux is NaN: nobody heard
it); plus metadata: group, law, dt_s, aux_labels and the scenario as TOML text. `DeliveredEdges.dense` gives the
(T, N, N) adjacency a[t, k, j] for a small swarm; a file holding that dense `adjacency` instead of the edge list
is read as well.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm._ticks import steps as _steps

__all__ = ["DENSE_MAX_ENTRIES", "DeliveredEdges", "TickBatch", "Trajectory", "unique_ints"]

# `dense` refuses above this many T·N·N entries (1 GB of uint8): the edge list is the form that scales.
DENSE_MAX_ENTRIES = 1_000_000_000
_EDGE_KEYS = ("edge_sample", "edge_receiver", "edge_sender")



COMPRESS_MAX_BYTES = 256_000_000  # a trajectory larger than this (its arrays' bytes) is written uncompressed


def unique_ints(a) -> np.ndarray:
    """The sorted distinct values of a 1-D integer array (np.unique's answer) by one sort: numpy's hash-based
    np.unique (2.3 and later) takes 60× as long at millions of values (10 s for the 8 M edges of 10,000 agents)."""
    s = np.sort(np.asarray(a).ravel())
    if len(s) < 2:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


@dataclass(frozen=True)
class DeliveredEdges:
    """The delivered graph of T samples as rows of a CSR: the edges of sample i are
    ``receiver[ptr[i]:ptr[i + 1]]`` ⇐ ``sender[…]`` (the sender's information reached the receiver), sorted by
    receiver, then sender, without repeats."""

    n_agents: int
    ptr: np.ndarray  # (T + 1,) int64
    receiver: np.ndarray  # (E,) int32
    sender: np.ndarray  # (E,) int32

    # -- building ---------------------------------------------------------------------------------------------
    @classmethod
    def from_coo(cls, row, receiver, sender, *, n_samples: int, n_agents: int) -> DeliveredEdges:
        """From unsorted (sample, receiver, sender) triples; repeats count once."""
        row = np.asarray(row, dtype=np.int64).ravel()
        k = np.asarray(receiver, dtype=np.int64).ravel()
        j = np.asarray(sender, dtype=np.int64).ravel()
        if not (len(row) == len(k) == len(j)):
            raise ValueError(f"edges: {len(row)} samples, {len(k)} receivers and {len(j)} senders")
        if len(row) and (row.min() < 0 or row.max() >= n_samples):
            raise ValueError(f"edges: sample index out of range [0, {n_samples})")
        if len(k) and (min(k.min(), j.min()) < 0 or max(k.max(), j.max()) >= n_agents):
            raise ValueError(f"edges: agent index out of range [0, {n_agents})")
        n = max(1, n_agents)
        key = unique_ints((row * n + k) * n + j)
        row, rest = np.divmod(key, n * n)
        k, j = np.divmod(rest, n)
        ptr = np.searchsorted(row, np.arange(n_samples + 1)).astype(np.int64)
        return cls(n_agents, ptr, k.astype(np.int32), j.astype(np.int32))

    @classmethod
    def from_dense(cls, adjacency) -> DeliveredEdges:
        """From a (T, N, N) adjacency with a[t, k, j] ≠ 0 when j's information reached k."""
        a = np.asarray(adjacency)
        if a.ndim != 3 or a.shape[1] != a.shape[2]:
            raise ValueError(f"adjacency must be (T, N, N), got shape {a.shape}")
        row, k, j = np.nonzero(a)  # already in (sample, receiver, sender) order
        ptr = np.searchsorted(row, np.arange(a.shape[0] + 1)).astype(np.int64)
        return cls(int(a.shape[1]), ptr, k.astype(np.int32), j.astype(np.int32))

    @classmethod
    def empty(cls, n_samples: int, n_agents: int) -> DeliveredEdges:
        return cls(n_agents, np.zeros(n_samples + 1, dtype=np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32))

    @classmethod
    def concat(cls, parts: Sequence[DeliveredEdges], *, n_agents: int) -> DeliveredEdges:
        """The samples of each part after those of the one before."""
        if not parts:
            return cls.empty(0, n_agents)
        counts = np.concatenate([np.diff(p.ptr) for p in parts])
        ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return cls(n_agents, ptr, np.concatenate([p.receiver for p in parts]).astype(np.int32),
                   np.concatenate([p.sender for p in parts]).astype(np.int32))

    # -- reading ----------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.ptr) - 1

    @property
    def n_edges(self) -> int:
        return len(self.receiver)

    def counts(self) -> np.ndarray:
        """(T,) edges per sample."""
        return np.diff(self.ptr)

    def row(self) -> np.ndarray:
        """(E,) the sample of each edge."""
        return np.repeat(np.arange(len(self)), self.counts())

    def at(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(receivers, senders) of sample i."""
        s, e = int(self.ptr[i]), int(self.ptr[i + 1])
        return self.receiver[s:e], self.sender[s:e]

    def keys(self) -> np.ndarray:
        """(E,) int64 receiver·N + sender: each edge as one sortable number (sorted within each sample)."""
        return self.receiver.astype(np.int64) * self.n_agents + self.sender

    def take(self, rows) -> DeliveredEdges:
        """The samples selected by `rows` (a slice, indices or a boolean mask), in that order."""
        idx = np.arange(len(self))[rows] if isinstance(rows, slice) else np.asarray(rows)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = np.atleast_1d(idx).astype(np.int64)
        if len(idx) and np.all(np.diff(idx) == 1):  # a run of samples: one slice of each array
            s, e = int(self.ptr[idx[0]]), int(self.ptr[idx[-1] + 1])
            return DeliveredEdges(self.n_agents, self.ptr[idx[0]:idx[-1] + 2] - s, self.receiver[s:e],
                                  self.sender[s:e])
        counts = self.counts()[idx]
        ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        # every edge of every chosen sample: its start plus 0..count−1
        at = np.repeat(self.ptr[idx] - ptr[:-1], counts) + np.arange(ptr[-1])
        return DeliveredEdges(self.n_agents, ptr, self.receiver[at], self.sender[at])

    def among(self, agents) -> DeliveredEdges:
        """The edges between `agents` only, renumbered to their positions in it (increasing ids)."""
        agents = np.asarray(agents, dtype=np.int64)
        pos = np.full(self.n_agents, -1, dtype=np.int64)
        pos[agents] = np.arange(len(agents))
        k, j = pos[self.receiver], pos[self.sender]
        ok = (k >= 0) & (j >= 0)
        return DeliveredEdges.from_coo(self.row()[ok], k[ok], j[ok], n_samples=len(self), n_agents=len(agents))

    def without_self_loops(self) -> DeliveredEdges:
        ok = self.receiver != self.sender
        if ok.all():
            return self
        kept = np.concatenate([[0], np.cumsum(ok)]).astype(np.int64)
        return DeliveredEdges(self.n_agents, kept[self.ptr], self.receiver[ok], self.sender[ok])

    def has(self, receiver, sender) -> np.ndarray:
        """(T, L) bool: whether each pair sender[l] ⇝ receiver[l] is an edge of each sample."""
        want = np.asarray(receiver, dtype=np.int64) * self.n_agents + np.asarray(sender, dtype=np.int64)
        T = len(self)
        out = np.zeros((T, len(want)), dtype=bool)
        if not len(want) or not self.n_edges:
            return out
        order = np.argsort(want, kind="stable")
        sorted_want = want[order]
        keys = self.keys()
        at = np.searchsorted(sorted_want, keys)
        hit = at < len(want)
        hit[hit] = sorted_want[at[hit]] == keys[hit]
        # a pair listed more than once: every copy of it is set
        rows = self.row()[hit]
        first = at[hit]
        out[rows, order[first]] = True
        dup = np.flatnonzero(sorted_want[1:] == sorted_want[:-1])
        for d in dup.tolist():  # repeats in a schedule's link list are rare and few
            out[:, order[d + 1]] = out[:, order[d]]
        return out

    def dense(self, *, max_entries: int = DENSE_MAX_ENTRIES) -> np.ndarray:
        """(T, N, N) uint8 adjacency a[t, k, j] — for a small swarm: refuses above `max_entries` entries."""
        T, n = len(self), self.n_agents
        if T * n * n > max_entries:
            raise ValueError(f"a dense adjacency of {T} samples × {n}² agents is {T * n * n:,} entries (more than "
                             f"{max_entries:,}): read the edge list (Trajectory.edges) instead")
        a = np.zeros((T, n, n), dtype=np.uint8)
        a[self.row(), self.receiver, self.sender] = 1
        return a

    def equals(self, other: DeliveredEdges) -> bool:
        return (self.n_agents == other.n_agents and np.array_equal(self.ptr, other.ptr)
                and np.array_equal(self.receiver, other.receiver) and np.array_equal(self.sender, other.sender))


class Trajectory:
    """A run's samples (see the module docstring). Built from `edges` (DeliveredEdges) or, for a small swarm, a
    dense `adjacency` (T, N, N); `adjacency` reads back the dense form (`DeliveredEdges.dense`)."""

    __slots__ = ("alive", "aux", "aux_labels", "dt_s", "edges", "g", "group", "law", "scenario_toml", "t", "xi")

    def __init__(self, *, t, g, xi, aux, group: str, law: str, dt_s: float, edges: DeliveredEdges | None = None,
                 adjacency=None, aux_labels: tuple[str, ...] = (), scenario_toml: str = "",
                 alive: np.ndarray | None = None) -> None:
        if (edges is None) == (adjacency is None):
            raise ValueError("trajectory: give the delivered graph as edges or as a dense adjacency, exactly one")
        if edges is None:
            edges = DeliveredEdges.from_dense(adjacency)
        values = {"t": t, "g": g, "xi": xi, "aux": aux, "edges": edges, "group": group, "law": law, "dt_s": dt_s,
                  "aux_labels": tuple(aux_labels), "scenario_toml": scenario_toml,
                  "alive": np.ones(np.shape(g)[:2], dtype=bool) if alive is None else alive}
        for name, v in values.items():
            object.__setattr__(self, name, v)
        T = len(self.t)
        for name in ("g", "xi", "aux", "edges"):
            if len(getattr(self, name)) != T:
                raise ValueError(f"trajectory: {name} has {len(getattr(self, name))} samples, t has {T}")
        if edges.n_agents != self.n_agents:
            raise ValueError(f"trajectory: edges of {edges.n_agents} agents, poses of {self.n_agents}")

    def __setattr__(self, name, value):
        raise AttributeError(f"Trajectory is immutable: cannot set {name}")

    def __reduce__(self):  # copy and pickle: the fields as they are, past the immutable __setattr__
        return _rebuild, ({name: getattr(self, name) for name in self.__slots__},)

    @property
    def n_agents(self) -> int:
        return self.g.shape[1]

    @property
    def adjacency(self) -> np.ndarray:
        """(T, N, N) uint8, a[t, k, j] = 1 when j's information reached k: `edges.dense()`, for a small swarm."""
        return self.edges.dense()

    def survivors(self) -> np.ndarray:
        """Indices of the agents still in the run at the end: the ones whose coordination is judged. A last tick
        with no agent at all (the world can take one after every agent left at the stop, their tokens overtaking
        the stop) says nothing of who survived: the last tick with anyone alive does."""
        rows = np.flatnonzero(np.asarray(self.alive, dtype=bool).any(axis=1)) if len(self.t) else []
        return np.flatnonzero(self.alive[rows[-1]]) if len(rows) else np.arange(self.n_agents)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        e = self.edges
        arrays = dict(
            t=self.t, g=self.g, xi=self.xi, aux=self.aux, edge_sample=e.row().astype(np.int32),
            edge_receiver=e.receiver.astype(np.int32), edge_sender=e.sender.astype(np.int32),
            group=np.array(self.group), law=np.array(self.law), dt_s=np.array(self.dt_s),
            aux_labels=np.array(self.aux_labels, dtype=str), scenario=np.array(self.scenario_toml),
            alive=np.asarray(self.alive, dtype=bool))
        # Deflating float64 poses gains ~30 % at ~15 MB/s: 40 s for the 540 MB of 10,000 agents over 10 s. Past
        # COMPRESS_MAX_BYTES the file is stored (np.load reads both alike).
        raw = sum(np.asarray(a).nbytes for a in arrays.values())
        (np.savez if raw > COMPRESS_MAX_BYTES else np.savez_compressed)(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        with np.load(Path(path), allow_pickle=False) as z:
            missing = [k for k in ("t", "g", "xi", "aux", "group", "law", "dt_s") if k not in z.files]
            has_edges = all(k in z.files for k in _EDGE_KEYS)
            if not has_edges and "adjacency" not in z.files:
                missing.append("edge_sample, edge_receiver, edge_sender (or a dense adjacency)")
            if missing:
                raise ValueError(f"{path}: not a lieswarm trajectory (missing {', '.join(missing)})")
            g = z["g"]
            if has_edges:
                edges = DeliveredEdges.from_coo(z["edge_sample"], z["edge_receiver"], z["edge_sender"],
                                                n_samples=len(z["t"]), n_agents=g.shape[1])
            else:  # the dense (T, N, N) form
                edges = DeliveredEdges.from_dense(z["adjacency"])
            return cls(t=z["t"], g=g, xi=z["xi"], aux=z["aux"], edges=edges,
                       group=str(z["group"]), law=str(z["law"]), dt_s=float(z["dt_s"]),
                       aux_labels=tuple(str(s) for s in z["aux_labels"]) if "aux_labels" in z.files else (),
                       scenario_toml=str(z["scenario"]) if "scenario" in z.files else "",
                       alive=z["alive"] if "alive" in z.files else None)


@dataclass
class TickBatch:
    """Consecutive recorded ticks of a run, in the trajectory contract's shapes."""

    ticks: np.ndarray  # (B,) int
    g: np.ndarray  # (B, N, d, d)
    xi: np.ndarray  # (B, N, n)
    aux: np.ndarray  # (B, N, m), NaN where dead
    alive: np.ndarray  # (B, N) bool
    edges: DeliveredEdges  # the delivered graph of the B ticks: j ⇝ k when j's state went into k's command
    latency_ms: np.ndarray | None = None  # (B, N): state publication → coordinator, NaN where unknown
    sensed: np.ndarray | None = None  # (B, N, N) uint8, relative sensing: s[k, j] = 1 when k sensed j

    def __len__(self) -> int:
        return len(self.ticks)

    def rows(self, keep: np.ndarray) -> TickBatch:
        return TickBatch(self.ticks[keep], self.g[keep], self.xi[keep], self.aux[keep], self.alive[keep],
                         self.edges.take(keep), None if self.latency_ms is None else self.latency_ms[keep],
                         None if self.sensed is None else self.sensed[keep])

    def agents(self, ids: np.ndarray) -> TickBatch:
        """The agents `ids` of every tick, without the edges (a subset has none of its own: empty)."""
        return TickBatch(self.ticks, self.g[:, ids], self.xi[:, ids], self.aux[:, ids], self.alive[:, ids],
                         DeliveredEdges.empty(len(self), len(ids)))

    @classmethod
    def of(cls, traj: Trajectory, sl: slice = slice(None)) -> TickBatch:
        ticks = _steps(np.asarray(traj.t[sl], dtype=float), traj.dt_s)
        return cls(ticks, traj.g[sl], traj.xi[sl], traj.aux[sl], np.asarray(traj.alive[sl], dtype=bool),
                   traj.edges.take(sl))


def _rebuild(fields: dict) -> Trajectory:
    traj = object.__new__(Trajectory)
    for name, value in fields.items():
        object.__setattr__(traj, name, value)
    return traj
