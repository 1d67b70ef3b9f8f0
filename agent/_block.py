"""The block controller: the control of agents LO..HI of a scenario, pure.

One object computes what a block of agents does in a tick, whoever runs it: a single agent (`swarm agent --id K`
is the block K..K), a host (`swarm agent --ids LO-HI`), or the reference swarm (the block 0..N-1, its states
handed over in memory). No bus, no threads, no clock: the shell that runs it passes the states it heard and the
times it heard them (`now_ns`, wall clock; `now_s`, monotonic) in, and publishes what comes out. Calls are not
thread-safe: one thread (the shell's control loop) makes them all.

What it holds per agent of the block: its auxiliary state and last applied velocity, its counters; per in-link
j ⇝ k: the receiving end (`topology.InLink`, seeded channel model, scripted `link` events), its counters and
latency sums; per sender: the newest state heard. Live faults are queued and apply from the tick they name.

A tick, in order: `begin(tick)` (due faults, agents that leave), `states_for` (what to send), `receive` (what was
heard, the block's own states included, `local=True`), `missing` (lockstep: whom to wait for), `step` (the
neighbourhoods through the one rule `topology.neighbour_states`, one batched `Law.step`).

Relative sensing (`sensing.mode = "relative"`): the block is given no pose. States carry none, and `step` takes the
tick's sensed relative poses (`topology.SensedEdges`, the world's sensors) instead: a link is used when its state
arrived (the channel, as ever) and its sender was sensed, with the sensed λ̃_jk; a state that arrived from an agent
not sensed is counted `not used: not sensed` on its link, and every sensing on the link `sensed`.

Two paths: with a perfect channel (no loss, delay, range, compensation, scripted `link`) every message arrives at
once, unchanged, and the neighbourhoods are gathered with array operations over every edge; otherwise every
link's receiving end decides on every message (per-link Python). Both give what `topology.receive` gives.
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter
from dataclasses import dataclass

import numpy as np

from agent._links import LinkLatency
from agent._rejoin import Rejoin
from agent._reports import Reports
from agent._step import NonFiniteStateError, Step
from swarm.laws import Law, Neighbourhood
from swarm.scenario import Scenario, initial_state
from swarm.ticks import steps_floor
from swarm.trajectory import unique_ints
from swarm.wire import StateRows
from topology import (
    InLink,
    LinkFaults,
    Schedule,
    SensedEdges,
    apply_live_fault,
    before_states,
    build_in_links,
    build_schedule,
    is_fresh,
    max_in_degree,
    needs_channel,
    neighbour_states,
    relative_poses,
)

__all__ = ["BlockController"]

_LATENCY_SAMPLES = 4000
# Up to this many edges (a single agent's in-links, a small block's) freshness is judged over Python scalars:
# numpy's set-up per call costs more than the arithmetic there.
_FEW_EDGES = 8


@dataclass(frozen=True, eq=False)
class _Edges:
    """One edge array of the schedule, restricted to the links into the block and prepared once."""

    source: np.ndarray  # the schedule's array it was made from (kept: its id is the cache key)
    edges: np.ndarray  # (E, 2) (j, k) into the block, by k then j
    link: np.ndarray  # (E,) each edge's position in the block's link table
    local: np.ndarray  # (E,) each edge's receiver, counted from the block's first agent

    def take(self, keep: np.ndarray) -> _Edges:
        return _Edges(self.source, self.edges[keep], self.link[keep], self.local[keep])


class BlockController(Reports, Rejoin):
    """Agents `ids` (a range) of scenario `sc`; `clock` lockstep or realtime (module docstring)."""

    def __init__(self, sc: Scenario, ids: range, *, clock: str = "lockstep", law: Law | None = None,
                 schedule: Schedule | None = None, measure_latency: bool = True) -> None:
        if len(ids) == 0 or ids.start < 0 or ids.stop > sc.n_agents:
            raise ValueError(f"agents {ids.start}..{ids.stop - 1}: the scenario has agents 0..{sc.n_agents - 1}")
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock: lockstep or realtime, not {clock!r}")
        self.scenario, self.clock = sc, clock
        self.law = law or sc.build_law()
        self.group = G = self.law.group
        self.schedule = schedule or build_schedule(sc)
        n = self.n = sc.n_agents
        self.ids = np.arange(ids.start, ids.stop)
        self.lo, self.hi = ids.start, ids.stop - 1
        self._rows = slice(ids.start, ids.stop)  # the block's rows of the per-agent tables
        mine = self.mine = np.zeros(n, dtype=bool)
        mine[self.ids] = True
        union = np.asarray(self.schedule.union(), dtype=np.intp).reshape(-1, 2)
        into = np.unique(union[mine[union[:, 1]]], axis=0)
        into = into[np.lexsort((into[:, 0], into[:, 1]))]  # by receiver, then sender
        self.link_edges = into
        self._link_keys = into[:, 1] * n + into[:, 0]  # increasing: a link's position is its key's rank
        self._link_pos = {(j, k): e for e, (j, k) in enumerate(into.tolist())}  # the rank, without a searchsorted
        self.in_neighbours = {int(k): [] for k in self.ids}
        for j, k in into.tolist():
            self.in_neighbours[k].append(j)
        self._outs: dict[int, list[int]] = {}
        for j, k in into.tolist():
            self._outs.setdefault(j, []).append(k)
        self.sources = sorted({int(j) for j in into[:, 0] if not mine[j]})  # senders outside the block
        self._sources = np.array(self.sources, dtype=np.intp)
        out_of = union[mine[union[:, 0]]]
        self.sinks = sorted({int(k) for k in out_of[:, 1] if not mine[k]})  # receivers outside the block
        self._senders = unique_ints(into[:, 0])
        self._need = np.zeros(n, dtype=bool)  # whose states the block keeps
        self._need[self._senders] = True
        self._need[self.ids] = True
        _, aux0 = initial_state(sc, self.law)
        d, m, na = G.matrix_dim, self.law.aux_dim, G.dim
        self.relative = sc.sensing.mode == "relative"
        d_pose = 0 if self.relative else d  # the pose a state carries: none with relative sensing
        self.aux = np.array(aux0, dtype=float)  # rows of the block's agents are theirs; the others are never read
        self.xi_prev = np.zeros((n, na))
        # the newest state heard from each agent (and the block's own), by sequence number
        self._g = np.tile(np.eye(d_pose), (n, 1, 1))
        self._aux_j = np.zeros((n, m))
        self._xi_j = np.zeros((n, na))
        self._tick_j = np.full(n, -1, dtype=np.int64)
        self._seq_j = np.full(n, -1, dtype=np.int64)
        self._rx_ns = np.zeros(n, dtype=np.int64)
        self._received = np.zeros(n, dtype=np.int64)  # states heard per sender (each feeds every link it has here)
        self._zenoh_dropped = np.zeros(n, dtype=np.int64)  # sequence gaps per sender
        self._transit_ms = np.zeros(n)  # of the newest state heard from each agent
        n_links = len(into)
        self._used = np.zeros(n_links, dtype=np.int64)
        self._sensed = np.zeros(n_links, dtype=np.int64)  # relative sensing: ticks the sender was sensed
        self._not_sensed = np.zeros(n_links, dtype=np.int64)  # perfect path: arrived, up, its sender not sensed
        # the perfect path's channel counts (the per-link path's are in each InLink's `counts`): per link the states
        # that arrived on ticks some sender missed, per receiver the ticks every sender's arrived; per sender the
        # realtime states older than one already heard
        self._p_arrived = np.zeros(n_links, dtype=np.int64)
        self._p_full_ticks = np.zeros(n, dtype=np.int64)
        # a block that is the whole swarm, every agent handing its state over at once: its ticks counted once
        # (`_everyone_at`: the last such tick), spread onto every sender and link when read
        self._everyone_at = -1
        self._everyone_ticks = 0  # states handed over per sender that way
        self._everyone_full = 0  # ticks every link of the block had its sender's state that way
        self._p_out_of_order = np.zeros(n, dtype=np.int64)
        self._p_used: np.ndarray | None = None  # `_used` when the block left the perfect path
        self.perfect = not needs_channel(sc)
        # realtime: the most ticks one step may span when ticks were skipped (see step): keeping dt·gain·d_max ≤ 1,
        # and no longer than a neighbour's state stays fresh (runtime.neighbour_timeout_s)
        bound = max((b.value(sc.dt_s, max_in_degree(self.schedule, n)) for b in self.law.step_bounds()), default=0.0)
        fresh = steps_floor(sc.runtime.neighbour_timeout_s, sc.dt_s)
        self.max_span = max(1, min(int(1.0 / bound) if bound > 0 else fresh, fresh))
        self.in_links: dict[tuple[int, int], InLink] = {} if self.perfect else self._build_links()
        self._radius = sc.graph.radius_m if sc.graph.kind == "range" else None
        self.latency = LinkLatency(into, n_senders=n)
        self._measure = measure_latency  # the reference swarm has no clock to measure by
        self._borrowed = False  # the tables are a whole-swarm block's own states of the tick (see _hold)
        self.latencies_ms: list[float] = []  # state transit times, a sample of the first ones heard from elsewhere
        self.faults = LinkFaults()
        self._pending: list[tuple[int, object]] = []  # (from tick, Fault)
        self.gone: set[int] = set()  # agents of the block that left (scripted kill, `swarm kill`)
        self._delayed: list[tuple] = []  # realtime, per-link path: (release s, order, seq, j, k, payload, tick)
        self._order = itertools.count()
        self._latest_link: dict[tuple[int, int], tuple] = {}  # (j, k) → (payload, tick, seq, rx ns)
        # realtime, per-link path: (j, k) → (tick, payload) of the state held before the latest (delay compensation)
        self._before_link: dict[tuple[int, int], tuple] = {}
        self.agent_counters = {int(k): Counter() for k in self.ids}
        # the counters `count` adds to a whole block's agents each tick: name → (per-agent counts, counted at all),
        # rows by agent − lo (a Python loop over 2,500 Counters a tick cost more than the tick's pose check)
        self._bulk: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.counters: Counter = Counter()  # the block's own (not any agent's)
        self._prepared: dict[int, _Edges] = {}
        self._uses: dict[int, tuple[_Edges, int]] = {}  # id → (prepared edge set, ticks it was used whole)

    def _build_links(self) -> dict[tuple[int, int], InLink]:
        sc = self.scenario
        return {(j, int(k)): link for k in self.ids
                for j, link in build_in_links(sc, int(k), sources=self.in_neighbours[int(k)]).items()}

    # -- a tick ---------------------------------------------------------------------------------------
    def queue_fault(self, msg, *, from_tick: int) -> None:
        """A live fault (`swarm fail|heal|partition|rejoin|link|kill`), applied from `from_tick` on: a tick in
        progress may have read its links already."""
        self._pending.append((from_tick, msg))

    def begin(self, tick: int) -> list[tuple[int, str, str]]:
        """Apply what is due at `tick`: queued live faults, scripted kills and `swarm kill` of the block's agents.
        Returns the events (agent, kind, text); an agent that left is in `gone` from here on."""
        events: list[tuple[int, str, str]] = []
        if self._pending:
            due = [(t, f) for t, f in self._pending if t <= tick]
            self._pending = [(t, f) for t, f in self._pending if t > tick]
            for _, f in due:
                if f.action == "kill":
                    if f.agent is not None and self.mine[f.agent] and f.agent not in self.gone:
                        self.gone.add(int(f.agent))
                        events.append((int(f.agent), "left", f"killed (swarm kill) at tick {tick}"))
                    continue
                done = apply_live_fault(f, tick=tick, dt_s=self.scenario.dt_s, faults=self.faults,
                                        receives=lambda k: 0 <= k < self.n and bool(self.mine[k]),
                                        link_of=self._link_of)
                events += [(k, "fault", f"{text} from tick {tick}") for k, text in done]
        for k in sorted(self.schedule.killed_at(tick)):
            if self.mine[k] and k not in self.gone:
                self.gone.add(k)
                events.append((k, "left", f"scripted kill at tick {tick}"))
        return events

    @property
    def all_gone(self) -> bool:
        return len(self.gone) == len(self.ids)

    def active(self, agents: np.ndarray) -> np.ndarray:
        """Which of `agents` (ids of the block) compute: those that have not left."""
        if not self.gone:
            return np.ones(len(agents), dtype=bool)
        return ~np.isin(agents, list(self.gone))

    def count(self, agents, name: str, n: int = 1) -> None:
        """Add `n` to counter `name` of each of `agents`, distinct ids of the block (a batch's, increasing): what the
        shell sees, deadline misses, …"""
        rows = np.asarray(agents, dtype=np.intp).reshape(-1) - self.lo
        got = self._bulk.get(name)
        if got is None:
            got = self._bulk[name] = (np.zeros(len(self.ids), dtype=np.int64), np.zeros(len(self.ids), dtype=bool))
        # distinct rows: a plain indexed add (np.add.at, for repeated rows, costs ~60 µs a call at any size)
        got[0][rows] += n
        got[1][rows] = True

    def states_for(self, tick: int, agents: np.ndarray, g_k: np.ndarray, *, stamp_ns: int = 0) -> StateRows:
        """The states `agents` send at `tick` from their poses `g_k`; seq is the tick (the shell numbers what it
        puts)."""
        agents = np.asarray(agents, dtype=np.intp)
        if len(agents) == self.n:  # the whole swarm: `step` replaces these arrays, it never writes into them
            aux, xi = self.aux, self.xi_prev
        elif len(agents) == len(self.ids):  # the whole block: its rows (copied: `step` writes into them)
            aux, xi = self.aux[self._rows].copy(), self.xi_prev[self._rows].copy()
        else:
            aux, xi = self.aux[agents], self.xi_prev[agents]
        g = np.zeros((len(agents), 0, 0)) if self.relative else np.asarray(g_k, dtype=float)
        return StateRows(tick, tick * self.scenario.dt_s, stamp_ns, agents, np.full(len(agents), tick, np.int64),
                         g, aux, xi)

    def receive(self, states: StateRows, *, now_ns: int, now_s: float, local: bool = False) -> None:
        """States heard (`local`: the block's own, handed over in memory: nothing lost, in tick order). Lockstep
        keeps them by tick; realtime runs each through its links' channel models (per-link path) or keeps the
        newest by sequence number."""
        agents = np.asarray(states.agents, dtype=np.intp)
        if len(agents) == 1:
            self._receive_one(states, now_ns=now_ns, now_s=now_s, local=local)
            return
        if len(agents) == 0:
            return
        everyone = len(agents) == self.n  # the block is the whole swarm, every agent active
        if local:
            newer = None
            if everyone:
                self._everyone_ticks += 1
            else:
                self._received[agents] += 1
            transit_ms = 0.0
        else:
            keep = self._need[agents]
            if not keep.all():
                if not keep.any():
                    return
                states, agents = states.take(keep), agents[keep]
            seq = np.asarray(states.seq, dtype=np.int64)
            last = self._seq_j[agents]
            newer = seq > last
            # a gap in a sender's sequence numbers is a message the network lost (the first one seen sets the base)
            self._zenoh_dropped[agents] += np.where((last >= 0) & newer, seq - last - 1, 0)
            self._received[agents] += 1
            transit_ms = max(0.0, (now_ns - states.stamp_ns) / 1e6)
            if len(self.latencies_ms) < _LATENCY_SAMPLES:
                self.latencies_ms.append(transit_ms)
            if newer.all():
                newer = None
        if not everyone:
            self._transit_ms[agents] = transit_ms
        tick = states.tick
        if self.perfect or self.clock == "lockstep":
            if self.perfect and self._measure:
                self.latency.add_senders(agents, transit_ms)
            if newer is not None:
                if self.perfect and self.clock == "realtime":
                    self._p_out_of_order[agents[~newer]] += 1
                states, agents = states.take(newer), agents[newer]
            self._hold(states, agents, now_ns, everyone)
            return
        self._seq_j[agents] = np.maximum(self._seq_j[agents], states.seq)
        self._tick_j[agents if newer is None else agents[newer]] = tick
        for i, j in enumerate(agents.tolist()):
            self._decide(states, i, j, transit_ms, now_s)

    def _receive_one(self, states: StateRows, *, now_ns: int, now_s: float, local: bool) -> None:
        """`receive` for one row (every state of a single agent, and its own): the same bookkeeping, on scalars —
        numpy's set-up per call would cost more than the arithmetic."""
        j = int(states.agents[0])
        if not self._need[j]:
            return
        seq, last = int(states.seq[0]), int(self._seq_j[j])
        newer = local or seq > last  # the block's own state is its state now (a resumed world may repeat a tick)
        self._received[j] += 1
        transit_ms = 0.0
        if not local:
            if last >= 0 and newer:
                self._zenoh_dropped[j] += seq - last - 1
            transit_ms = max(0.0, (now_ns - states.stamp_ns) / 1e6)
            if len(self.latencies_ms) < _LATENCY_SAMPLES:
                self.latencies_ms.append(transit_ms)
        self._transit_ms[j] = transit_ms
        if self.perfect or self.clock == "lockstep":
            if self.perfect and self._measure:
                self.latency.add_sender(j, transit_ms)
            if not newer:
                if self.perfect and self.clock == "realtime" and not local:
                    self._p_out_of_order[j] += 1
                return
            if self._borrowed:
                self._hold(states, states.agents, now_ns, False)
                return
            self._g[j], self._aux_j[j], self._xi_j[j] = states.g[0], states.aux[0], states.xi[0]
            self._tick_j[j], self._seq_j[j], self._rx_ns[j] = states.tick, seq, now_ns
            return
        if newer:
            self._seq_j[j], self._tick_j[j] = seq, states.tick
        self._decide(states, 0, j, transit_ms, now_s)

    def _decide(self, states: StateRows, i: int, j: int, transit_ms: float, now_s: float) -> None:
        """Realtime, per link: each link's own model decides on row i (sender j), by its sequence number (scripted
        `link` events by the send tick); a delivered one is held back for its delay, in the receiver's time."""
        outs = self._outs.get(j, ())
        if not outs:
            return
        payload = (states.g[i].copy(), states.aux[i].copy(), states.xi[i].copy())
        q, tick = int(states.seq[i]), states.tick
        for k in outs:
            link = self.in_links[(j, k)]
            link.advance(tick)
            decision = link.model.decide(q, t_send_s=states.t_s)
            if not decision.delivered:
                link.counts[f"dropped: {decision.reason}"] += 1
                continue
            heapq.heappush(self._delayed, (now_s + decision.delay_s, next(self._order), q, j, k, payload, tick))
            if self._measure:
                self.latency.add(self._link_at(j, k), transit_ms + 1e3 * decision.delay_s)

    def _hold(self, states: StateRows, agents: np.ndarray, now_ns: int, everyone: bool) -> None:
        """Keep these states as each sender's newest. A block that is the whole swarm holds its own tick's
        states as given (they are not written to after: the caller's arrays, replaced each tick, never mutated)."""
        if everyone:
            self._g, self._aux_j, self._xi_j = states.g, states.aux, states.xi
            self._borrowed = True
            self._tick_j[:] = states.tick
            self._everyone_at = states.tick
            if self.clock == "realtime":  # lockstep reads neither: a whole swarm hears only itself, by tick
                self._seq_j[:] = states.seq
                self._rx_ns[:] = now_ns
            return
        if self._borrowed:  # from here on the rows are written one by one: own them
            self._g, self._aux_j, self._xi_j = self._g.copy(), self._aux_j.copy(), self._xi_j.copy()
            self._borrowed = False
        self._g[agents], self._aux_j[agents], self._xi_j[agents] = states.g, states.aux, states.xi
        self._tick_j[agents], self._seq_j[agents], self._rx_ns[agents] = states.tick, states.seq, now_ns

    def heard_any(self) -> bool:
        """Whether any in-neighbour's state has been heard (the rejoin waits for one)."""
        return bool(self._delayed or self._latest_link or (self._tick_j[self._senders] >= 0).any())

    def missing(self, tick: int, agents: np.ndarray, dead=frozenset()) -> list[int]:
        """The senders outside the block whose tick-`tick` state `agents` wait for and have not had (lockstep waits
        for them; realtime for a bounded time, runtime.same_tick_wait_periods) — every in-neighbour's, whatever its
        link does to it (the channel decides per message, in order, as the
        reference does); not a dead one's (its token is gone) nor one a scripted kill removed."""
        if not self.sources:
            return []
        if len(agents) == len(self.ids):
            senders = self._sources
        else:
            active = np.zeros(self.n, dtype=bool)
            active[np.asarray(agents, dtype=np.intp)] = True
            e = self.link_edges
            senders = unique_ints(e[active[e[:, 1]] & ~self.mine[e[:, 0]], 0])
        late = senders[self._tick_j[senders] < tick].tolist()
        if not late:
            return []
        skip = set(dead) | self.schedule.killed_at(tick)
        return [j for j in late if j not in skip] if skip else late

    def step(self, tick: int, agents: np.ndarray, g_k: np.ndarray | None, *, now_ns: int = 0, now_s: float = 0.0,
             dead=frozenset(), increment: bool = False, sensed: SensedEdges | None = None,
             span_ticks: int = 1) -> Step:
        """One batched law step for `agents` (increasing ids of the block, at least one, poses `g_k`) at `tick`,
        from what their links delivered; their own states of the tick handed over first (`receive(local=True)`).
        Realtime: `dead` (agents whose token is gone) are not used; a neighbour's state is used while fresh
        (topology.is_fresh). `increment`: also return h = exp(dt ξ) as the law took it (for a caller that
        integrates the world: the reference swarm). Relative sensing: no `g_k` (None), the tick's `sensed`.
        `span_ticks` (realtime): the ticks since the block's last step; when it skipped some, the world held its last
        command over them, and one step of span·dt (at most `max_span` ticks: inside the law's step bound and the
        neighbour timeout) takes the consensus they missed and the frame they moved, to first order in the change of
        ξ. NonFiniteStateError, the state left as it was, when the step gives an agent a non-finite command or
        auxiliary state."""
        agents = np.asarray(agents, dtype=np.intp)
        if self.relative:
            if sensed is None:
                raise ValueError(f"tick {tick}: relative sensing steps from the sensed relative poses (sensed=)")
            self._count_sensed(agents, sensed)
        else:
            g_k = np.asarray(g_k, dtype=float)
        up = self._up(tick, agents)
        ages = None  # per edge (age (s), span (ticks)), where the receiver compensates delay
        if self.perfect:
            if self._tick_j[agents[0]] != tick:  # the receivers' rows of the pose table are their poses now
                raise ValueError(f"tick {tick}: the block's own states were not handed over (receive local=True)")
            usable = self._perfect_edges(tick, agents, up, now_ns, dead)
            if self.relative:
                found, lam = self._sensed_lam(sensed, usable.edges[:, 0], usable.edges[:, 1])
                if not found.all():
                    self._not_sensed[usable.link[~found]] += 1
                    usable = usable.take(found)
            used = usable.edges
            src, dst = used[:, 0], used[:, 1]
            if not self.relative:
                lam, _ = relative_poses(self.group, self._g, dst, self._g, src)
            aux_j = np.take(self._aux_j, src, axis=0)
            self._count_used(usable)
        else:
            src, dst, lam, aux_j, used_links, ages = self._link_edges(tick, agents, g_k, up, now_ns, now_s, dead,
                                                                      sensed)
            used = np.stack([src, dst], axis=1) if len(src) else np.zeros((0, 2), dtype=np.intp)
            self._used[used_links] += 1
        whole = len(agents) == len(self.ids)  # agents are increasing ids of the block: then all of them
        if whole and self.perfect:
            local = usable.local
        else:
            local = dst - self.lo if whole else np.searchsorted(agents, dst)
        age_s, span = (None, None) if ages is None else ages
        nb = Neighbourhood(len(agents), local, lam, aux_j, age_s=age_s, span=span)
        aux = self.aux[self._rows] if whole else self.aux[agents]  # a view: the law does not write into it
        dt_s = self.scenario.dt_s * min(max(span_ticks, 1), self.max_span)
        # an overflow is found and said below, by agent and variable, instead of numpy's warning
        with np.errstate(over="ignore", invalid="ignore"):
            if increment:
                xi, aux_next, h = self.law.step_with_increment(aux, nb, dt_s=dt_s)
            else:
                (xi, aux_next), h = self.law.step(aux, nb, dt_s=dt_s), None
        NonFiniteStateError.check(tick, agents, xi, aux_next, self.law)
        if whole and len(agents) == self.n:
            self.aux, self.xi_prev = aux_next, xi
        elif whole:
            self.aux[self._rows], self.xi_prev[self._rows] = aux_next, xi
        else:
            self.aux[agents], self.xi_prev[agents] = aux_next, xi
        return Step(xi, h, used)

    # -- relative sensing -----------------------------------------------------------------------------
    def _sensed_lam(self, sensed: SensedEdges, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the edges (src[e] ⇝ dst[e]): whether the receiver sensed the sender this tick, and the λ̃ of those
        that were (in order)."""
        n, e = self.n, sensed.edges
        keys = e[:, 1] * n + e[:, 0]  # increasing: the sensors report by receiver, then source
        want = np.asarray(dst, dtype=np.intp) * n + np.asarray(src, dtype=np.intp)
        if not len(keys):
            return np.zeros(len(want), dtype=bool), sensed.lam[:0]
        pos = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
        found = keys[pos] == want
        return found, sensed.lam[pos[found]]

    def _count_sensed(self, agents: np.ndarray, sensed: SensedEdges) -> None:
        """One more `sensed` on each link into `agents` whose sender the sensors reported."""
        e = sensed.edges
        if not len(e) or not len(self._link_keys):
            return
        keys = e[:, 1] * self.n + e[:, 0]
        pos = np.minimum(np.searchsorted(self._link_keys, keys), len(self._link_keys) - 1)
        ok = self._link_keys[pos] == keys
        if len(agents) < len(self.ids):
            ok &= np.isin(e[:, 1], agents)
        self._sensed[pos[ok]] += 1

    # -- the two paths --------------------------------------------------------------------------------
    def _up(self, tick: int, agents: np.ndarray) -> _Edges:
        """The links into the block up at `tick`: schedule (scripted events included), minus live faults."""
        self.faults.expire(tick)
        edges = self.schedule.edges_at(tick, dt_s=self.scenario.dt_s)
        got = self._prepared.get(id(edges))
        if got is None or got.source is not edges:
            e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
            e = e[self.mine[e[:, 1]]]
            e = e[np.lexsort((e[:, 0], e[:, 1]))]
            got = _Edges(edges, e, np.searchsorted(self._link_keys, e[:, 1] * self.n + e[:, 0]), e[:, 1] - self.lo)
            if len(self._prepared) > 64:  # a schedule whose arrays are new every tick (Markov, scripted)
                self._flush_used()
                self._prepared.clear()
            self._prepared[id(edges)] = got
        f = self.faults
        if f.failed or f.partition is not None or f.killed:
            got = got.take(f.mask(got.edges))
        return got

    def _count_used(self, usable: _Edges) -> None:
        """One more use of each edge of `usable`. A prepared edge set used whole (every tick of a perfect
        schedule) is counted once per tick and spread onto its links when the counts are read (`_flush_used`)."""
        if self._prepared.get(id(usable.source)) is usable:
            uses = self._uses.get(id(usable))
            self._uses[id(usable)] = (usable, 1 if uses is None else uses[1] + 1)
        else:
            self._used[usable.link] += 1

    def _flush_used(self) -> None:
        for usable, count in self._uses.values():
            self._used[usable.link] += count
        self._uses.clear()

    def _perfect_edges(self, tick: int, agents: np.ndarray, up: _Edges, now_ns: int, dead) -> _Edges:
        """Perfect path: the up edges into `agents` whose sender's state is the one to use (lockstep: this tick's;
        realtime: the newest, while fresh), with the counts the per-link path keeps."""
        e = up.edges
        whole = len(agents) == len(self.ids)
        keep = None
        if not whole:
            active = np.zeros(self.n, dtype=bool)
            active[agents] = True
            keep = active[e[:, 1]]
        if self.clock == "lockstep":
            if whole and self._everyone_at == tick:  # every state of the tick handed over at once
                self._everyone_full += 1
                return up
            have = self._tick_j == tick
            if whole and have[self._senders].all():
                self._p_full_ticks[self.lo:self.hi + 1] += 1
                return up
            else:
                active = np.zeros(self.n, dtype=bool)
                active[agents] = True
                links = self.link_edges
                self._p_arrived[active[links[:, 1]] & have[links[:, 0]]] += 1
            ok = have[e[:, 0]]
            keep = ok if keep is None else keep & ok
        else:
            src_fresh = self._fresh(e, tick, now_ns, dead, keep)
            if src_fresh is not None:
                keep = src_fresh if keep is None else keep & src_fresh
        if keep is None or keep.all():
            return up
        return up.take(keep)

    def _fresh(self, e: np.ndarray, tick: int, now_ns: int, dead, active: np.ndarray | None) -> np.ndarray | None:
        """Realtime, perfect path: per edge of `e`, whether its sender's newest state is usable (heard, its token not
        gone, fresh by topology.is_fresh); one heard but too old is counted on its receiver (if `active`, only on
        active receivers). None: every edge's is."""
        rt = self.scenario.runtime
        timeout_s, dt_s = rt.neighbour_timeout_s, self.scenario.dt_s
        if len(e) <= _FEW_EDGES:  # the same rule on Python scalars
            fresh = []
            for j, k in e.tolist():
                t_j = int(self._tick_j[j])
                heard = t_j >= 0 and j not in dead
                ok = heard and bool(is_fresh(now_ns, int(self._rx_ns[j]), tick, t_j, timeout_s=timeout_s, dt_s=dt_s))
                if heard and not ok and (active is None or active[len(fresh)]):
                    self.agent_counters[k]["neighbour states too old"] += 1
                fresh.append(ok)
            return None if all(fresh) else np.array(fresh, dtype=bool)
        src = e[:, 0]
        t_j = self._tick_j[src]
        heard = t_j >= 0
        if dead:
            heard &= ~np.isin(src, list(dead))
        src_fresh = is_fresh(now_ns, self._rx_ns[src], tick, t_j, timeout_s=timeout_s, dt_s=dt_s) & heard
        stale = ~src_fresh & heard
        if active is not None:
            stale &= active
        for k in e[stale, 1].tolist():
            self.agent_counters[k]["neighbour states too old"] += 1
        return None if src_fresh.all() else src_fresh

    def _link_edges(self, tick, agents, g_k, up: _Edges, now_ns, now_s, dead, sensed=None):
        """Per-link path: each link's receiving end decides; what reaches the law goes through neighbour_states."""
        sc = self.scenario
        up_set = set(map(tuple, up.edges.tolist()))
        got: list[tuple[int, int, int, tuple]] = []  # (j, k, sent tick, payload)
        before: list[tuple | None] = []  # per entry of got: (sent tick, payload) of the link's state before it
        if self.clock == "lockstep":
            have = (self._tick_j == tick).tolist()
            payloads: dict[int, tuple] = {}  # j's state of the tick, copied once for all its links (read only)
            for k in agents.tolist():
                for j in self.in_neighbours[k]:
                    if have[j]:
                        link = self.in_links[(j, k)]
                        payload = payloads.get(j)
                        if payload is None:
                            payload = payloads[j] = (self._g[j].copy(), self._aux_j[j].copy(), self._xi_j[j].copy())
                        delay_s = link.offer(tick, payload, up=(j, k) in up_set)
                        if delay_s is not None:
                            self.latency.add(self._link_at(j, k), self._transit_ms[j] + 1e3 * delay_s)
                for j in self.in_neighbours[k]:
                    link = self.in_links[(j, k)]
                    m = link.take(tick)
                    if m is not None:
                        got.append((j, k, m[0], m[1]))
                        before.append(link.before)
        else:
            self._release(now_ns, now_s)
            rt = sc.runtime
            for k in agents.tolist():
                for j in self.in_neighbours[k]:
                    held = self._latest_link.get((j, k))
                    if held is None or (j, k) not in up_set or j in dead:
                        continue
                    payload, t_j, _, t_rx = held
                    if not is_fresh(now_ns, t_rx, tick, t_j, timeout_s=rt.neighbour_timeout_s, dt_s=sc.dt_s):
                        self.agent_counters[k]["neighbour states too old"] += 1
                        continue
                    got.append((j, k, t_j, payload))
                    before.append(self._before_link.get((j, k)))
        d = self.group.matrix_dim
        if not got:
            return (np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, d, d)),
                    np.zeros((0, self.law.aux_dim)), np.zeros(0, np.intp), None)
        src = np.array([x[0] for x in got], dtype=np.intp)
        dst = np.array([x[1] for x in got], dtype=np.intp)
        aux_j = np.array([x[3][1] for x in got], dtype=float).reshape(len(got), -1)
        seen, age_s, span = None, None, None
        if self.relative:
            seen, lam_seen = self._sensed_lam(sensed, src, dst)
            lam = np.tile(np.eye(d), (len(got), 1, 1))
            lam[seen] = lam_seen
            near = None if self._radius is None else \
                np.linalg.norm(self.group.translation(lam), axis=-1) < self._radius
        else:
            g_j = np.array([x[3][0] for x in got], dtype=float).reshape(-1, d, d)
            xi_j = np.array([x[3][2] for x in got], dtype=float).reshape(len(got), -1)
            age = tick - np.array([x[2] for x in got], dtype=np.int64)
            compensate = sc.channel.compensate_delay
            prev = before_states([(x[2], b) for x, b in zip(got, before, strict=True)], g_j, aux_j) \
                if compensate else None
            lam, aux_j, near = neighbour_states(self.law, g_k, np.searchsorted(agents, dst), g_j, aux_j, xi_j,
                                                age_ticks=age, dt_s=sc.dt_s, compensate_delay=compensate,
                                                radius_m=self._radius, before=prev)
            if compensate:  # the law may weigh a delayed message by its age (`Neighbourhood.age_s`)
                age_s, span = age * sc.dt_s, np.maximum(prev[2], 1)
        keep = np.ones(len(got), dtype=bool) if near is None else near
        if seen is not None:
            keep = keep & seen
        lockstep = self.clock == "lockstep"
        for i, ((j, k, _, _), ok) in enumerate(zip(got, keep.tolist(), strict=True)):
            counts = self.in_links[(j, k)].counts
            if not ok:
                counts["not used: not sensed" if seen is not None and not seen[i] else "not used: out of range"] += 1
            elif lockstep:
                counts["used"] += 1
        links = np.searchsorted(self._link_keys, dst * self.n + src)
        ages = None if age_s is None else (age_s[keep], span[keep])
        return src[keep], dst[keep], lam[keep], aux_j[keep], links[keep], ages

    def _release(self, now_ns: int, now_s: float) -> None:
        """Realtime, per-link path: messages whose emulated delay has passed become their link's latest state;
        never an older one in place of a newer (counted out of order)."""
        while self._delayed and self._delayed[0][0] <= now_s:
            _, _, seq, j, k, payload, tick = heapq.heappop(self._delayed)
            prev = self._latest_link.get((j, k))
            if prev is not None and seq <= prev[2]:
                self.in_links[(j, k)].counts["dropped: out of order"] += 1
            else:
                if prev is not None:
                    self._before_link[(j, k)] = (prev[1], prev[0])
                self._latest_link[(j, k)] = (payload, tick, seq, now_ns)

    def _link_at(self, j: int, k: int) -> int:
        return self._link_pos[(j, k)]

    def _link_of(self, j: int, k: int) -> InLink | None:
        """k's receiving end of j ⇝ k, for a live `swarm link`: the perfect path leaves for the per-link one."""
        key = k * self.n + j
        pos = int(np.searchsorted(self._link_keys, key))
        if pos >= len(self._link_keys) or self._link_keys[pos] != key:
            return None
        if self.perfect:
            self._use_link_models()
        return self.in_links[(j, k)]

    def _use_link_models(self) -> None:
        """From the perfect path to every link's own receiving end. A perfect model's decisions depend on the
        message alone, so links built now decide as they would have all along; in realtime each link starts from
        the newest state the block holds."""
        self.in_links = self._build_links()
        for j, k in self.link_edges.tolist():
            if self._tick_j[j] >= 0:
                payload = (self._g[j].copy(), self._aux_j[j].copy(), self._xi_j[j].copy())
                self._latest_link[(j, k)] = (payload, int(self._tick_j[j]), int(self._seq_j[j]), int(self._rx_ns[j]))
        self._flush_used()
        self._p_used = self._used.copy()
        self.perfect = False
        self.counters["switched to per-link channel models"] += 1
