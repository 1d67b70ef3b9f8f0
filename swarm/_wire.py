"""Wire format: every message of a run, and the rows (arrays) its per-agent flows carry.

Messages are tagged, frozen msgspec Structs encoded as msgpack arrays (compact, and a field added at the end
stays decodable). Every message carries the schema version. The keys they are put on are built in swarm/_keys.py;
signing and the strict, counted decoding of every channel are in swarm/_channels.py.
"""

from __future__ import annotations

from typing import TypeVar

import msgspec
import numpy as np

__all__ = [
    "SCHEMA_VERSION",
    "CmdRows",
    "Cmds",
    "Control",
    "Event",
    "Fault",
    "LinkStats",
    "PoseRows",
    "Poses",
    "Sensed",
    "SensedRows",
    "StateRows",
    "States",
    "TruthRows",
    "WorldTick",
    "flat",
]

SCHEMA_VERSION = 4  # 3: one message kind per flow (Poses, States, Cmds), rows as arrays in bytes; block keys.
# 4: the world's tick (WorldTick) carries its rows as arrays in bytes too

Floats = tuple[float, ...]


class _Msg(msgspec.Struct, frozen=True, tag=True, array_like=True, forbid_unknown_fields=True):
    v: int  # schema version


class WorldTick(_Msg, tag="tick"):
    """World → recorder: the truth of one tick, batched (one message per tick, not one per agent), its rows as
    little-endian arrays in bytes (as tuples, 10,000 agents took 90 ms a tick to decode)."""

    tick: int
    t_s: float
    g: bytes  # float64 (N, d, d)
    xi: bytes  # float64 (N, n): applied over [tick, tick + 1)
    alive: bytes  # int32 (A,), increasing: the agents integrated this tick
    # the delivered edges, int32 (E, 2) (k, j) pairs: j's state reached k's command. Sparse: N·N entries per tick
    # would be a megabyte at N = 1,000.
    edges: bytes
    # relative sensing: the pairs sensed at the tick, int32 (S, 2) (k, j): k's sensors reported j (empty otherwise)
    sensed: bytes = b""


# -- the per-agent flows, one message kind each: world → block (`Poses`), block → out-neighbours (`States`), block →
# world (`Cmds`). A single agent is a block of one. Each carries its rows as little-endian arrays in bytes (float64
# payloads, int32 ids and used sources, int64 sequence numbers): decoded with numpy in one pass, checked as arrays,
# handed to the receiver as the `…Rows` below. Ids, sequence numbers and payloads stay per agent.


class Poses(_Msg, tag="poses"):
    """World → the process of agents LO..HI: each one's own pose (its localisation) at the start of `tick`."""

    tick: int
    t_s: float
    agents: bytes  # int32 (K,), increasing, all within the block named by the key
    g: bytes  # float64 (K, d, d), row-major homogeneous matrices


class Sensed(_Msg, tag="sensed"):
    """World → the process of agents LO..HI, `sensing.mode = "relative"` (instead of `Poses`): what each agent's
    relative sensors gave at the start of `tick`, the noisy λ̃_jk of every agent j it senses. Nothing absolute."""

    tick: int
    t_s: float
    agents: bytes  # int32 (K,), increasing, all within the block named by the key: the receivers
    count: bytes  # int32 (K,): how many agents each one sensed
    sources: bytes  # int32 (Σ count,): those agents j, increasing per receiver, receiver after receiver
    lam: bytes  # float64 (Σ count, d, d): λ̃_jk, row-major homogeneous matrices, in k's body frame


class States(_Msg, tag="states"):
    """A block → its agents' out-neighbours (and the recorder): what a law needs of each agent at `tick`."""

    tick: int
    t_s: float  # sim time of the poses
    stamp_ns: int  # sender's wall clock at publication (latency, staleness)
    agents: bytes  # int32 (K,)
    seq: bytes  # int64 (K,): per-agent sequence numbers, for gap (network loss) and reordering detection
    g: bytes  # float64 (K, d, d): each agent's pose at `tick`; empty with `sensing.mode = "relative"`
    aux: bytes  # float64 (K, m): its auxiliary state at `tick`
    xi: bytes  # float64 (K, n): the left velocity it applied over the previous tick


class Cmds(_Msg, tag="cmds"):
    """A block → world (and the coordinator): the left velocity each agent applies over [tick, tick + 1)."""

    tick: int
    seq: int
    agents: bytes  # int32 (K,)
    xi: bytes  # float64 (K, n)
    used_count: bytes  # int32 (K,): how many in-neighbours' states went into each command
    used: bytes  # int32 (Σ used_count,): those in-neighbours, agent after agent (row k of the delivered adjacency)


def _i32(a) -> bytes:
    return np.asarray(a, dtype="<i4").tobytes()  # tobytes: C order, whatever the array's layout


def _i64(a) -> bytes:
    return np.asarray(a, dtype="<i8").tobytes()


def _f64(a) -> bytes:
    return np.asarray(a, dtype="<f8").tobytes()


class TruthRows(msgspec.Struct, frozen=True):
    """A `WorldTick` as arrays."""

    tick: int
    t_s: float
    g: np.ndarray  # (N, d, d)
    xi: np.ndarray  # (N, n)
    alive: np.ndarray  # (A,) increasing
    edges: np.ndarray  # (E, 2) (k, j)
    sensed: np.ndarray  # (S, 2) (k, j)

    def to_msg(self) -> WorldTick:
        return WorldTick(v=SCHEMA_VERSION, tick=int(self.tick), t_s=float(self.t_s), g=_f64(self.g), xi=_f64(self.xi),
                         alive=_i32(self.alive), edges=_i32(self.edges), sensed=_i32(self.sensed))


class PoseRows(msgspec.Struct, frozen=True):
    """A `Poses` message as arrays."""

    tick: int
    t_s: float
    agents: np.ndarray  # (K,)
    g: np.ndarray  # (K, d, d)

    def to_msg(self) -> Poses:
        return Poses(v=SCHEMA_VERSION, tick=int(self.tick), t_s=float(self.t_s), agents=_i32(self.agents),
                     g=_f64(self.g))


class SensedRows(msgspec.Struct, frozen=True):
    """A `Sensed` message as arrays: agent `agents[i]` sensed `sources[start[i]:start[i] + count[i]]`."""

    tick: int
    t_s: float
    agents: np.ndarray  # (K,)
    count: np.ndarray  # (K,)
    sources: np.ndarray  # (Σ count,)
    lam: np.ndarray  # (Σ count, d, d)

    def edges(self) -> np.ndarray:
        """(Σ count, 2) (j, k): the sensed pairs, by receiver then source."""
        return np.stack([self.sources, np.repeat(self.agents, self.count)], axis=1).astype(np.intp)

    def to_msg(self) -> Sensed:
        return Sensed(v=SCHEMA_VERSION, tick=int(self.tick), t_s=float(self.t_s), agents=_i32(self.agents),
                      count=_i32(self.count), sources=_i32(self.sources), lam=_f64(self.lam))


class StateRows(msgspec.Struct, frozen=True):
    """A `States` message as arrays: what a block controller sends and hears (a single agent is a block of one).
    Row i is agent `agents[i]`'s state, with its own sequence number `seq[i]`."""

    tick: int
    t_s: float
    stamp_ns: int
    agents: np.ndarray  # (K,) increasing ids
    seq: np.ndarray  # (K,)
    g: np.ndarray  # (K, d, d) each agent's pose at `tick`; (K, 0, 0) with relative sensing (no pose on the wire)
    aux: np.ndarray  # (K, m) its auxiliary state at `tick`
    xi: np.ndarray  # (K, n) the left velocity it applied over the previous tick

    def to_msg(self) -> States:
        return States(v=SCHEMA_VERSION, tick=int(self.tick), t_s=float(self.t_s), stamp_ns=int(self.stamp_ns),
                      agents=_i32(self.agents), seq=_i64(self.seq), g=_f64(self.g), aux=_f64(self.aux),
                      xi=_f64(self.xi))

    def take(self, rows: np.ndarray) -> StateRows:
        """The rows selected by `rows` (a boolean mask or indices)."""
        return StateRows(self.tick, self.t_s, self.stamp_ns, self.agents[rows], self.seq[rows], self.g[rows],
                         self.aux[rows], self.xi[rows])


class CmdRows(msgspec.Struct, frozen=True):
    """A `Cmds` message as arrays: row i is agent `agents[i]`'s command, from the states of
    `used[used_start[i]:used_start[i] + used_count[i]]`."""

    tick: int
    seq: int
    agents: np.ndarray  # (K,)
    xi: np.ndarray  # (K, n)
    used_count: np.ndarray  # (K,)
    used: np.ndarray  # (Σ used_count,)

    @property
    def used_start(self) -> np.ndarray:
        return np.concatenate(([0], np.cumsum(self.used_count)[:-1])).astype(np.intp)

    def edges(self) -> np.ndarray:
        """(Σ used_count, 2) (k, j): the delivered edges these commands carry."""
        return np.stack([np.repeat(self.agents, self.used_count), self.used], axis=1).astype(np.intp)

    def to_msg(self) -> Cmds:
        return Cmds(v=SCHEMA_VERSION, tick=int(self.tick), seq=int(self.seq), agents=_i32(self.agents),
                    xi=_f64(self.xi), used_count=_i32(self.used_count), used=_i32(self.used))


class LinkStats(_Msg, tag="links"):
    """An agent or a host → the recorder, about once a second: what each in-link of the agents it runs passed on
    since the last report, and how late. Latency = receive time − the state's stamp, plus the channel model's
    emulated delay: when the message reached the receiving agent's law, in the sender's and receiver's wall
    clocks (one host's clock on a single machine)."""

    tick: int  # the reporting process's tick at the report
    t_s: float
    agents: tuple[int, ...]  # the receivers, increasing, all within the block named by the key
    sources: tuple[tuple[int, ...], ...]  # per receiver: the in-neighbours whose link delivered in the period
    delivered: tuple[tuple[int, ...], ...]  # per link: states that passed the channel model in the period
    latency_ms: tuple[tuple[float, ...], ...]  # per link: their mean latency
    latency_max_ms: tuple[tuple[float, ...], ...]  # per link: the largest


class Control(_Msg, tag="control"):
    """Coordinator → everyone: start, stop. `arg` is command-specific JSON-able text."""

    command: str
    t_wall_ns: int
    arg: str = ""


class Fault(_Msg, tag="fault"):
    """A live fault addressed to a running swarm (`swarm fail|heal|partition|rejoin|link|kill`)."""

    action: str  # fail, heal, partition, rejoin, link, kill
    edge: tuple[int, int] | None = None
    for_s: float | None = None
    groups: tuple[tuple[int, ...], ...] | None = None
    agent: int | None = None
    loss: float | None = None
    delay_ms: float | None = None
    jitter_ms: float | None = None
    request_id: str = ""


class Event(_Msg, tag="event"):
    """Anything worth a line in the run's event log: joins, leaves, crashes, faults, rejections."""

    source: str
    kind: str
    t_s: float
    text: str


AnyMsg = Poses | Sensed | States | Cmds | WorldTick | LinkStats | Control | Fault | Event
M = TypeVar("M", Poses, Sensed, States, Cmds, WorldTick, LinkStats, Control, Fault, Event)


def flat(x: np.ndarray) -> tuple[float, ...]:
    return tuple(np.asarray(x, dtype=float).ravel().tolist())
