"""Signed channels: one strict, counted decoder per flow of a run, and the checks each flow's messages pass.

With a run secret every message carries a truncated HMAC-SHA256 of (key, body), so a message is bound to the key
it was put on. Decoding is strict and never raises into a loop: `Channel.decode` returns None for anything
badly signed, malformed, non-finite, of the wrong length or from another schema, and counts the reason per key.
`channels_for` builds the channels of a run with its shapes (d, n, m, N), its length and its pose check.
"""

from __future__ import annotations

import hmac
import itertools
import math
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from math import isfinite
from typing import Generic

import msgspec
import numpy as np

from swarm._keys import parse_block
from swarm._lie import LieGroup
from swarm._wire import (
    SCHEMA_VERSION,
    AnyMsg,
    CmdRows,
    Cmds,
    Control,
    Event,
    Fault,
    LinkStats,
    M,
    PoseRows,
    Poses,
    Sensed,
    SensedRows,
    StateRows,
    States,
    TruthRows,
    WorldTick,
)

__all__ = ["Channel", "channels_for"]

TAG_BYTES = 16


def _finite(values) -> bool:
    # A sum is finite only if every term is (NaN and ±inf propagate): one C-level pass for the common case; the
    # element-wise test only runs when the sum is not finite (a bad value, or finite values that overflow it).
    return math.isfinite(sum(values)) or all(math.isfinite(x) for x in values)


# Up to this many rows (a single agent's message, a small block's), a message is checked in Python over its values:
# numpy's set-up per call costs more than the arithmetic there; beyond, in numpy over the whole stack.
_FEW_ROWS = 8
_FEW_FLOATS = 256
_NATIVE_LE = sys.byteorder == "little"  # memoryview.cast reads native order: the wire's only on a little-endian host
_KEY_CACHE_MAX = 4096  # per-key precomputations kept; keys beyond it (hostile floods) are computed each time


@dataclass
class Channel(Generic[M]):
    """One decoder per channel, with the shape checks of this run (d, n, m, N) and per-key reject counts."""

    type: type[M]
    lengths: dict[str, int] = field(default_factory=dict)  # field → required tuple length
    n_agents: int | None = None
    check: Callable[[M], str | None] | None = None  # semantic check: returns the reason to reject, or None
    secret: bytes | None = None  # the run secret: every message carries an HMAC of (key, body)
    max_tick: int | None = None  # ticks and sequence numbers beyond this are rejected
    # messages about the agents of a block: the key segment (from the end) naming the block LO-HI every agent of
    # the message must belong to; `rows` turns a message into its arrays (or the reason to reject it), and `check`
    # then judges those; `per_agent` (LinkStats): the block's checks on a message of tuples
    key_block: int | None = None
    rows: Callable | None = None
    per_agent: dict[str, int] | None = None
    rejected: Counter = field(default_factory=Counter)  # (key, reason) → count
    accepted: int = 0

    def __post_init__(self) -> None:
        self._decoder = msgspec.msgpack.Decoder(AnyMsg)
        self._encoder = msgspec.msgpack.Encoder()
        fields = set(getattr(self.type, "__struct_fields__", ()))
        self._has = tuple(name in fields for name in ("t_s", "tick", "seq"))
        self._lengths = tuple(self.lengths.items())
        self._macs: dict[str, hmac.HMAC] = {}  # key → HMAC state after the secret and key ‖ 0
        self._blocks: dict[str, tuple[int, int] | None] = {}
        if self.secret is not None:
            self._mac = hmac.new(self.secret, digestmod="sha256")

    def _tag(self, key: str, body: bytes | memoryview) -> bytes:
        """HMAC-SHA256(secret, key ‖ 0 ‖ body), truncated. The state after the secret and the key is made once per
        key and copied per message, so a message hashes only its body (a fresh hmac.new pads and hashes the secret
        and the key every time)."""
        assert self.secret is not None
        base = self._macs.get(key)
        if base is None:
            base = self._mac.copy()
            base.update(key.encode() + b"\0")
            if len(self._macs) < _KEY_CACHE_MAX:
                self._macs[key] = base
        mac = base.copy()
        mac.update(body)
        return mac.digest()[:TAG_BYTES]

    def _block_of(self, key: str) -> tuple[int, int] | None:
        block = self._blocks.get(key, (-1, -1))
        if block == (-1, -1):
            parts = key.split("/")
            block = parse_block(parts[-self.key_block]) if len(parts) >= self.key_block else None
            if len(self._blocks) < _KEY_CACHE_MAX:
                self._blocks[key] = block
        return block

    def encode(self, msg, *, key: str) -> bytes:
        """msgpack body, then (with a run secret) a 16-byte HMAC-SHA256 tag binding it to the key it is put on.
        `msg`: a message, or rows (PoseRows, StateRows, CmdRows) to send as theirs."""
        if hasattr(msg, "to_msg"):
            msg = msg.to_msg()
        body = self._encoder.encode(msg)
        return body + self._tag(key, body) if self.secret is not None else body

    def decode(self, payload: bytes, *, key: str = "") -> M | None:
        if self.secret is not None:
            # a view of the body, not a copy of it (a block's state batch is 0.5 MB, the world's tick 1.7 MB)
            body, tag = memoryview(payload)[:-TAG_BYTES], payload[-TAG_BYTES:]
            if len(payload) <= TAG_BYTES or not hmac.compare_digest(tag, self._tag(key, body)):
                return self._reject(key, "bad signature")
            payload = body
        try:
            msg = self._decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, OverflowError):
            return self._reject(key, "malformed")
        if not isinstance(msg, self.type):
            return self._reject(key, "wrong type")
        if msg.v != SCHEMA_VERSION:
            return self._reject(key, "schema version")
        block = None
        if self.key_block and key:
            block = self._block_of(key)
            if block is None:
                return self._reject(key, "key names no block")
        if self.rows is not None:
            msg = self.rows(msg, block)
            if isinstance(msg, str):
                return self._reject(key, msg)
        elif self.per_agent is not None:
            reason = self._batch_reason(msg, block)
            if reason:
                return self._reject(key, reason)
        else:
            for name, length in self._lengths:
                val = getattr(msg, name)
                if len(val) != length:
                    return self._reject(key, f"{name} length")
                if not isfinite(sum(val)) and not _finite(val):  # the sum first: one C-level pass
                    return self._reject(key, f"{name} non-finite")
            has_t_s, has_tick, has_seq = self._has
            if has_t_s and not isfinite(msg.t_s):
                return self._reject(key, "t_s non-finite")
            tick = msg.tick if has_tick else 0
            seq = msg.seq if has_seq else 0
            if tick < 0 or seq < 0:
                return self._reject(key, "negative counter")
            max_tick = self.max_tick
            if max_tick is not None and (tick > max_tick or seq > max_tick):
                # one state and one command per tick: a counter beyond the run's length is corrupt or forged
                return self._reject(key, "counter beyond the run")
        if self.check is not None:
            reason = self.check(msg)
            if reason:
                return self._reject(key, reason)
        self.accepted += 1
        return msg

    def _batch_reason(self, msg, block: tuple[int, int] | None) -> str | None:
        """A message of tuples about the agents of a block (LinkStats): ids increasing, in the block, in range."""
        agents = msg.agents
        if _decreasing_somewhere(agents):
            return "agent ids not increasing"
        if agents and block is not None and not (block[0] <= agents[0] and agents[-1] <= block[1]):
            return "agent id outside the key's block"
        if agents and self.n_agents is not None and not (0 <= agents[0] and agents[-1] < self.n_agents):
            return "agent id"
        if not math.isfinite(msg.t_s):
            return "t_s non-finite"
        if msg.tick < 0:
            return "negative counter"
        if self.max_tick is not None and msg.tick > self.max_tick:
            return "counter beyond the run"
        return None

    def _reject(self, key: str, reason: str) -> None:
        self.rejected[(key, reason)] += 1
        return None

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())


def _rotations_ok(g: np.ndarray, k: int, *, tol: float) -> bool:
    """Whether every rotation block R (the top-left k×k, k = 2 or 3) of a stack of poses g (K, d, d) has
    |RRᵀ − I| ≤ tol on its upper triangle (RRᵀ is symmetric) and det R ≥ 0: the rule a single pose is checked by
    (`rotation_ok` in channels_for), over the stack's columns at once. The row dot products and the determinant
    are written out: a batched matmul and LAPACK's det cost ~40× more on a stack of 3×3s."""
    a, b = g[:, 0, :k], g[:, 1, :k]
    if k == 2:
        dev = np.stack([np.einsum("ij,ij->i", a, a) - 1.0, np.einsum("ij,ij->i", b, b) - 1.0,
                        np.einsum("ij,ij->i", a, b)])
        det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    else:
        c = g[:, 2, :k]
        dev = np.stack([np.einsum("ij,ij->i", a, a) - 1.0, np.einsum("ij,ij->i", b, b) - 1.0,
                        np.einsum("ij,ij->i", c, c) - 1.0, np.einsum("ij,ij->i", a, b),
                        np.einsum("ij,ij->i", a, c), np.einsum("ij,ij->i", b, c)])
        det = (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1]) - a[:, 1] * (b[:, 0] * c[:, 2] - b[:, 2] * c[:, 0])
               + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
    return not (np.abs(dev).max(initial=0.0) > tol or (det < 0).any())


_LINK_REASONS = ("neighbour id", "negative counter", "latency not finite and ≥ 0")


def _links_reason(agents, sources, delivered, latency_ms, latency_max_ms, *, n_agents) -> str | None:
    """A LinkStats message's first failing receiver's reason, one receiver at a time (a few receivers)."""
    for k, src, got, mean, peak in zip(agents, sources, delivered, latency_ms, latency_max_ms, strict=True):
        if not len(src) == len(got) == len(mean) == len(peak):
            return "links length"
        if any(not 0 <= j < n_agents or j == k for j in src):
            return _LINK_REASONS[0]
        if any(c < 0 for c in got):
            return _LINK_REASONS[1]
        if not _finite(mean) or not _finite(peak) or any(x < 0 for x in (*mean, *peak)):
            return _LINK_REASONS[2]
    return None


def _links_values_reason(agents, sources, delivered, latency_ms, latency_max_ms, n_src: np.ndarray, *,
                         n_agents) -> str | None:
    """`_links_reason` over receivers whose fields have `n_src` entries each, flattened: the first receiver with a
    bad entry gives its first reason. Raises OverflowError for an integer beyond int64."""
    chain = itertools.chain.from_iterable
    total = int(n_src.sum())
    if not total:
        return None
    owner = np.repeat(np.arange(len(n_src)), n_src)  # each entry's receiver, by position

    def flat(field, dtype) -> np.ndarray:
        return np.fromiter(chain(field), dtype=dtype, count=total)

    src = flat(sources, np.int64)
    receiver = np.fromiter(agents, dtype=np.int64, count=len(n_src))[owner]
    mean, peak = flat(latency_ms, np.float64), flat(latency_max_ms, np.float64)
    bad = ((src < 0) | (src >= n_agents) | (src == receiver),
           flat(delivered, np.int64) < 0,
           ~np.isfinite(mean) | ~np.isfinite(peak) | (mean < 0) | (peak < 0))
    first = [int(owner[np.argmax(b)]) if b.any() else len(n_src) for b in bad]
    at = min(first)
    return None if at == len(n_src) else _LINK_REASONS[first.index(at)]


def _decreasing_somewhere(ids: tuple[int, ...]) -> bool:
    """Whether some id is not above the one before it: over an array for many (a block's 2,500 receivers)."""
    if len(ids) > _FEW_ROWS:
        try:
            a = np.fromiter(ids, dtype=np.int64, count=len(ids))
        except OverflowError:  # beyond int64: compared as Python ints below
            pass
        else:
            return bool((a[1:] <= a[:-1]).any())
    return any(b <= a for a, b in itertools.pairwise(ids))


def channels_for(group: type[LieGroup], *, n_agents: int, aux_dim: int, secret: bytes | None = None,
                 n_steps: int | None = None, relative: bool = False) -> dict[str, Channel]:
    """The decoders a run needs, with its fixed lengths and a pose check (orthogonal rotation, last row).
    `relative` (`sensing.mode = "relative"`): a state carries no pose; one that does is rejected."""
    d, n = group.matrix_dim, group.dim
    d2, algebra_dim = d * d, n
    d_state = 0 if relative else d  # the pose a state carries: none with relative sensing
    k = group.space_dim
    tol = 1e-6
    bottom = np.array([float(i == d - 1) for i in range(d)]) if d > k else None
    bottom_row = None if bottom is None else bottom.tolist()
    last = None if n_steps is None else n_steps + 1

    def rotation_ok(g) -> bool:
        # |RRᵀ − I| ≤ tol on the upper triangle (RRᵀ is symmetric) and det R > 0, over one pose's d·d floats
        if k == 3:
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = g[0:3], g[d:d + 3], g[2 * d:2 * d + 3]
            return (abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0) <= tol and abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0) <= tol
                    and abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0) <= tol and abs(a0 * b0 + a1 * b1 + a2 * b2) <= tol
                    and abs(a0 * c0 + a1 * c1 + a2 * c2) <= tol and abs(b0 * c0 + b1 * c1 + b2 * c2) <= tol
                    and a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) >= 0)
        (a0, a1), (b0, b1) = g[0:2], g[d:d + 2]
        return (abs(a0 * a0 + a1 * a1 - 1.0) <= tol and abs(b0 * b0 + b1 * b1 - 1.0) <= tol
                and abs(a0 * b0 + a1 * b1) <= tol and a0 * b1 - a1 * b0 >= 0)

    def poses_ok(rows) -> str | None:
        return valid_poses(rows.g)

    def valid_poses(g: np.ndarray) -> str | None:
        # LieGroup.validate on every pose (finiteness was checked already). A few poses (a single agent's): over
        # their floats, where numpy's set-up per call would cost more than the arithmetic; a stack: one max over
        # it passes iff every pose passes
        if len(g) <= _FEW_ROWS:
            for pose in g.reshape(len(g), d2).tolist():
                if k and not rotation_ok(pose):
                    return "invalid pose"
                if bottom_row is not None and any(abs(x - y) > tol for x, y in zip(pose[-d:], bottom_row,
                                                                                   strict=True)):
                    return "invalid pose"
            return None
        if k and not _rotations_ok(g, k, tol=tol):
            return "invalid pose"
        if bottom is not None and np.abs(g[:, -1] - bottom).max() > tol:
            return "invalid pose"
        return None

    def ids(buf: bytes, block) -> np.ndarray | str:
        if len(buf) % 4:
            return "agents length"
        few = len(buf) <= 4 * _FEW_ROWS and _NATIVE_LE
        a = None if few else np.frombuffer(buf, dtype="<i4")
        if few:  # checked as Python ints
            got = memoryview(buf).cast("i").tolist()
            if len(got) > 1 and any(y <= x for x, y in itertools.pairwise(got)):
                return "agent ids not increasing"
            first, final = (got[0], got[-1]) if got else (0, -1)
        else:
            if (a[1:] <= a[:-1]).any():
                return "agent ids not increasing"
            first, final = int(a[0]), int(a[-1])
        if first <= final:
            if block is not None and not (block[0] <= first and final <= block[1]):
                return "agent id outside the key's block"
            if not (0 <= first and final < n_agents):
                return "agent id"
        return np.array(got, dtype=np.intp) if few else a.astype(np.intp)

    def finite(bufs: tuple[bytes, ...], names: tuple[str, ...], whole: bytes | None = None) -> str | None:
        # a sum is finite only if every term is: one pass for the common case, the element-wise test only when
        # the sum is not (a bad value, or finite values that overflow it), to name the field
        whole = b"".join(bufs) if whole is None else whole
        if len(whole) <= 8 * _FEW_FLOATS and _NATIVE_LE:
            if math.isfinite(sum(memoryview(whole).cast("d"))):
                return None
        elif np.isfinite(np.frombuffer(whole, dtype="<f8").sum()):
            return None
        for buf, name in zip(bufs, names, strict=True):
            if not np.isfinite(np.frombuffer(buf, dtype="<f8")).all():
                return f"{name} non-finite"
        return None

    def counters(tick: int, seq: bytes = b"") -> str | None:
        lo = hi = tick
        if seq:  # int64 sequence numbers
            if len(seq) <= 8 * _FEW_ROWS and _NATIVE_LE:
                got = memoryview(seq).cast("q").tolist()
                lo, hi = min(tick, *got), max(tick, *got)
            else:
                a = np.frombuffer(seq, dtype="<i8")
                lo, hi = min(tick, int(a.min())), max(tick, int(a.max()))
        if lo < 0:
            return "negative counter"
        if last is not None and hi > last:
            # one state and one command per tick: a counter beyond the run's length is corrupt or forged
            return "counter beyond the run"
        return None

    def pose_rows(msg: Poses, block) -> PoseRows | str:
        agents = ids(msg.agents, block)
        if isinstance(agents, str):
            return agents
        if len(msg.g) != 8 * len(agents) * d2:
            return "g length"
        bad = finite((msg.g,), ("g",))
        if bad:
            return bad
        if not math.isfinite(msg.t_s):
            return "t_s non-finite"
        return counters(msg.tick) or PoseRows(msg.tick, msg.t_s, agents,
                                                    np.frombuffer(msg.g, dtype="<f8").reshape(-1, d, d))

    def state_rows(msg: States, block) -> StateRows | str:
        agents = ids(msg.agents, block)
        if isinstance(agents, str):
            return agents
        count = len(agents)
        if len(msg.seq) != 8 * count:
            return "seq length"
        if relative and msg.g:
            return "g: a pose in a state (sensing.mode = relative: no absolute pose on the wire)"
        for buf, width, name in ((msg.g, d_state * d_state, "g"), (msg.aux, aux_dim, "aux"),
                                 (msg.xi, algebra_dim, "xi")):
            if len(buf) != 8 * count * width:
                return f"{name} length"
        whole = b"".join((msg.g, msg.aux, msg.xi))
        bad = finite((msg.g, msg.aux, msg.xi), ("g", "aux", "xi"), whole)
        if bad:
            return bad
        if not math.isfinite(msg.t_s):
            return "t_s non-finite"
        bad = counters(msg.tick, msg.seq)
        if bad:
            return bad
        f = np.frombuffer(whole, dtype="<f8")  # one array, three views
        a, b = count * d_state * d_state, count * (d_state * d_state + aux_dim)
        return StateRows(msg.tick, msg.t_s, msg.stamp_ns, agents, np.frombuffer(msg.seq, dtype="<i8"),
                         f[:a].reshape(count, d_state, d_state), f[a:b].reshape(count, aux_dim),
                         f[b:].reshape(count, algebra_dim))

    def sensed_rows(msg: Sensed, block) -> SensedRows | str:
        agents = ids(msg.agents, block)
        if isinstance(agents, str):
            return agents
        if len(msg.count) != 4 * len(agents) or len(msg.sources) % 4:
            return "count length"
        count = np.frombuffer(msg.count, dtype="<i4").astype(np.intp)
        sources = np.frombuffer(msg.sources, dtype="<i4").astype(np.intp)
        if (len(count) and count.min() < 0) or count.sum() != len(sources):
            return "count length"
        if len(sources):
            if not (0 <= sources.min() and sources.max() < n_agents):
                return "neighbour id"
            receivers = np.repeat(agents, count)
            if (sources == receivers).any():
                return "self-loop"
            keys = receivers * n_agents + sources
            if (keys[1:] <= keys[:-1]).any():
                return "sources not increasing"
        if len(msg.lam) != 8 * len(sources) * d2:
            return "lam length"
        bad = finite((msg.lam,), ("lam",))
        if bad:
            return bad
        if not math.isfinite(msg.t_s):
            return "t_s non-finite"
        return counters(msg.tick) or SensedRows(msg.tick, msg.t_s, agents, count, sources,
                                                      np.frombuffer(msg.lam, dtype="<f8").reshape(-1, d, d))

    def lam_ok(rows: SensedRows) -> str | None:
        return None if not len(rows.lam) else valid_poses(rows.lam)

    def cmd_rows(msg: Cmds, block) -> CmdRows | str:
        agents = ids(msg.agents, block)
        if isinstance(agents, str):
            return agents
        count = len(agents)
        if len(msg.xi) != 8 * count * algebra_dim:
            return "xi length"
        bad = finite((msg.xi,), ("xi",))
        if bad:
            return bad
        if len(msg.used_count) != 4 * count or len(msg.used) % 4:
            return "used length"
        if count <= _FEW_ROWS and len(msg.used) <= 4 * _FEW_FLOATS and _NATIVE_LE:  # checked as Python ints
            counts, sources = memoryview(msg.used_count).cast("i").tolist(), memoryview(msg.used).cast("i").tolist()
            if (counts and min(counts) < 0) or sum(counts) != len(sources):
                return "used length"
            if sources and not (0 <= min(sources) and max(sources) < n_agents):
                return "neighbour id"
            used_count, used = np.array(counts, dtype=np.intp), np.array(sources, dtype=np.intp)
        else:
            used_count = np.frombuffer(msg.used_count, dtype="<i4").astype(np.intp)
            used = np.frombuffer(msg.used, dtype="<i4").astype(np.intp)
            if (count and used_count.min() < 0) or used_count.sum() != len(used):
                return "used length"
            if len(used) and not (0 <= used.min() and used.max() < n_agents):
                return "neighbour id"
        xi = np.frombuffer(msg.xi, dtype="<f8").reshape(-1, algebra_dim)
        if msg.seq < 0:
            return "negative counter"
        if last is not None and msg.seq > last:
            return "counter beyond the run"
        return counters(msg.tick) or CmdRows(msg.tick, msg.seq, agents, xi, used_count, used)

    def truth_rows(msg: WorldTick, _block) -> TruthRows | str:
        n_all = n_agents or 0
        if len(msg.g) != 8 * n_all * d2:
            return "g length"
        if len(msg.xi) != 8 * n_all * algebra_dim:
            return "xi length"
        bad = finite((msg.g, msg.xi), ("g", "xi"))
        if bad:
            return bad
        if not math.isfinite(msg.t_s):
            return "t_s non-finite"
        alive = ids(msg.alive, None)
        if isinstance(alive, str):
            return f"alive: {alive}"
        pairs = []
        for name in ("edges", "sensed"):
            buf = getattr(msg, name)
            if len(buf) % 8:
                return f"{name} length"
            e = np.frombuffer(buf, dtype="<i4").reshape(-1, 2)
            if len(e) and not (0 <= e.min() and e.max() < n_all):
                return "neighbour id"
            pairs.append(e.astype(np.intp))
        return counters(msg.tick) or TruthRows(msg.tick, msg.t_s,
                                               np.frombuffer(msg.g, dtype="<f8").reshape(n_all, d, d),
                                               np.frombuffer(msg.xi, dtype="<f8").reshape(n_all, algebra_dim),
                                               alive, *pairs)

    def links_ok(msg) -> str | None:
        # per receiver, one entry per in-link in every per-link field; sources in range, never the receiver; the
        # reason of the first receiver that fails
        count = len(msg.agents)
        fields = (msg.sources, msg.delivered, msg.latency_ms, msg.latency_max_ms)
        if any(len(f) != count for f in fields):
            return "links length"
        if count <= _FEW_ROWS:
            return _links_reason(msg.agents, *fields, n_agents=n_agents)
        lens = [np.fromiter(map(len, f), dtype=np.int64, count=count) for f in fields]
        uneven = np.flatnonzero((lens[1] != lens[0]) | (lens[2] != lens[0]) | (lens[3] != lens[0]))
        m = int(uneven[0]) if len(uneven) else count  # receivers before the first of uneven lengths
        try:
            return _links_values_reason(msg.agents[:m], *(f[:m] for f in fields), lens[0][:m],
                                        n_agents=n_agents) or ("links length" if m < count else None)
        except OverflowError:  # an integer beyond int64: judged one receiver at a time
            return _links_reason(msg.agents, *fields, n_agents=n_agents)

    return {
        # world/poses/<block>, block/<block>/state, block/<block>/cmd: the key names the block
        "poses": Channel(Poses, n_agents=n_agents, check=poses_ok, secret=secret, max_tick=last, key_block=1,
                         rows=pose_rows),
        "sensed": Channel(Sensed, n_agents=n_agents, check=lam_ok, secret=secret, max_tick=last, key_block=1,
                          rows=sensed_rows),
        "states": Channel(States, n_agents=n_agents, check=None if relative else poses_ok, secret=secret,
                          max_tick=last, key_block=2, rows=state_rows),
        "cmds": Channel(Cmds, n_agents=n_agents, secret=secret, max_tick=last, key_block=2, rows=cmd_rows),
        "tick": Channel(WorldTick, n_agents=n_agents, secret=secret, max_tick=last, rows=truth_rows),
        "links": Channel(LinkStats, n_agents=n_agents, check=links_ok, secret=secret, per_agent={}, max_tick=last,
                         key_block=1),  # links/<block>
        "control": Channel(Control, secret=secret),
        "fault": Channel(Fault, n_agents=n_agents, check=_fault_ok(n_agents), secret=secret),
        "event": Channel(Event, secret=secret),
    }


_FAULT_ACTIONS = {"fail", "heal", "partition", "rejoin", "link", "kill"}


def _fault_ok(n_agents: int):
    def check(msg: Fault) -> str | None:
        if msg.action not in _FAULT_ACTIONS:
            return "unknown fault action"
        ids = [*(msg.edge or ()), *(a for g in (msg.groups or ()) for a in g)]
        if msg.agent is not None:
            ids.append(msg.agent)
        if any(not 0 <= a < n_agents for a in ids):
            return "agent id"
        if msg.edge is not None and msg.edge[0] == msg.edge[1]:
            return "self-loop"
        if msg.action in ("fail", "link") and msg.edge is None:
            return f"{msg.action} needs an edge"
        if msg.action == "partition" and (not msg.groups or len(msg.groups) < 2):
            return "partition needs two groups"
        if msg.action == "kill" and msg.agent is None:
            return "kill needs an agent"
        for name in ("for_s", "loss", "delay_ms", "jitter_ms"):
            v = getattr(msg, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                return f"{name} must be ≥ 0"
        if msg.loss is not None and msg.loss > 1:
            return "loss must be ≤ 1"
        return None

    return check
