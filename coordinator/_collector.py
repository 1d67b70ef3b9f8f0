"""The coordinator's view of a run: every world tick, agent state and command it hears, in per-tick arrays for the
whole run (spilled to files under the run directory, coordinator/_spill.py), the run's events and each process's
counters, and its liveliness: who was lost, whether the run is done or failed. The trajectory is assembled here.

It is the run's one tick store: a sink that writes ticks as they come (the recorder) reads them from here
(`ticks_after`, `rows`, `heard_through`) instead of keeping a copy of its own."""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator._spill import SpillArrays, SpillEdges
from swarm.node import Node
from swarm.report import target_error
from swarm.scenario import Scenario, initial_state
from swarm.text import agents_text
from swarm.ticks import steps_ceil
from swarm.trajectory import DeliveredEdges, TickBatch, Trajectory

__all__ = ["Collector", "HeldTicks", "carry_aux"]


@dataclass(frozen=True)
class HeldTicks:
    """The ticks the collector holds after a given one, in increasing order."""

    ticks: np.ndarray  # (B,) int64
    complete: np.ndarray  # (B,) bool: every agent the world integrated at the tick has its state and command in
    arrived_s: np.ndarray  # (B,) time.monotonic() when the world's tick first arrived


def carry_aux(aux: np.ndarray, alive: np.ndarray, before: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """aux (B, N, m), NaN where no state came, in place: a live agent's gap holds its value of the row before
    (`before` ahead of the first row; None: the first row's gaps stay), and a dead agent's row is NaN. Returns it
    and its last row before the dead were masked: the `before` of the rows that follow."""
    prev = before
    for i in range(len(aux)):
        if prev is not None:
            gap = np.isnan(aux[i]) & alive[i][:, None]
            aux[i][gap] = prev[gap]
        prev = aux[i]
    last = None if prev is None else prev.copy()
    aux[~alive] = np.nan
    return aux, last


def _agents_source(ids: list[int]) -> str:
    """An event's source for some agents: `agent/K` for one, `agents 0–2499` (swarm.text.agents_text) for more."""
    return f"agent/{ids[0]}" if len(ids) == 1 else agents_text(ids)


class Collector:
    """The coordinator's view of the run, filled from zenoh callbacks."""

    def __init__(self, node: Node, sc: Scenario, *, echo, realtime: bool = False,
                 spill_dir: Path | None = None) -> None:
        self.realtime = realtime
        self.node, self.sc, self.echo = node, sc, echo
        G = sc.lie_group()
        self.d, self.n_alg, self.m = G.matrix_dim, G.dim, node.law.aux_dim
        self._act = node.law.actuation  # a command the world refuses (outside C) delivered nothing either
        self.lock = threading.Lock()
        self._tick_in = threading.Condition(self.lock)
        # Preallocated for the whole run: a long run's memory must not grow with Python objects per message. In
        # files under spill_dir (coordinator/_spill.py): rows the run has moved past leave resident memory.
        T, n = sc.n_steps, sc.n_agents
        self._spill = SpillArrays(spill_dir)
        zeros = self._spill.zeros
        self._have = zeros((T,), bool)
        self._g = zeros((T, n, self.d, self.d), np.float64)
        self._xi = zeros((T, n, self.n_alg), np.float64)
        self._alive = zeros((T, n), bool)
        self._aux = self._spill.full((T, n, self.m), np.nan, np.float64)
        # the delivered graph, O(E) a tick (8 bytes an edge): each tick's admitted commands as (their agents, their
        # edges k ⇐ j) in the order they came, a later command of an agent for the tick replacing its row; the ticks
        # the run has moved past merged into a file (coordinator/_spill.py SpillEdges)
        self._edges = SpillEdges(n, T, self._spill)
        # relative sensing: s[t, k, j] = 1 when k's sensors reported j at tick t (the world's truth feed says)
        self._sensed = zeros((T, n, n), np.uint8) if sc.sensing.mode == "relative" else None
        # when each tick came, whose state and command for it came, and how late each state reached us
        self._tick_at = zeros((T,), np.float64)
        self._state_in = zeros((T, n), bool)
        self._cmd_in = zeros((T, n), bool)
        self._states_heard = zeros((T,), np.int32)
        self._latency_ms = self._spill.full((T, n), np.nan, np.float64)
        # rows this far behind the newest tick are released; a later write to one is still kept (see _spill.py)
        self._resident_ticks = max(2 * steps_ceil(sc.runtime.stale_after_s, sc.dt_s), steps_ceil(5.0, sc.dt_s))
        self.latest_tick = -1
        self.n_ticks = 0
        self.events: list[dict] = []
        self.counters: dict[str, dict] = {}
        self.done = threading.Event()
        self.failed = threading.Event()
        self.world_lost = threading.Event()
        self.world_alive = False  # the world's token as this stream last heard it (PUT then DELETE, in order)
        self.failure = ""
        self.lost: set[int] = set()
        self.ever_lost: set[int] = set()  # agents whose token went mid-run (see failed_children)
        self.stale_ticks = max(1, steps_ceil(sc.runtime.stale_after_s, sc.dt_s))
        self.n_messages = 0
        self.t0 = time.monotonic()  # the start: the supervisor sets it when it sends it
        self._last_tick_at: float | None = None
        self._n_steps = sc.n_steps
        bus = node.bus
        self.subs = [
            bus.subscribe(node.keys.world_tick, self._on_tick),
            bus.subscribe(node.keys.states("*"), self._on_states),
            bus.subscribe(node.keys.cmds("*"), self._on_cmds),
            bus.subscribe(node.keys.events, self._on_event),
        ]

    def _on_tick(self, key: str, payload: bytes) -> None:
        msg = self.node.channels["tick"].decode(payload, key=key)
        if msg is None:
            return
        t = msg.tick
        if t >= self.sc.n_steps:
            return
        with self.lock:
            self._note_tick(t)
            self.n_ticks += not self._have[t]
            self._have[t] = True
            self._g[t] = msg.g
            self._xi[t] = msg.xi
            self._alive[t] = False
            self._alive[t, msg.alive] = True
            if self._sensed is not None:
                s = msg.sensed
                self._sensed[t] = 0
                self._sensed[t, s[:, 0], s[:, 1]] = 1
            self.latest_tick = max(self.latest_tick, t)
            self.n_messages += 1
            self._tick_in.notify_all()
        if msg.tick >= self.sc.n_steps - 1:
            self.done.set()

    def wait_all_ticks(self, timeout_s: float) -> bool:
        """The world's `done` event and its last ticks travel on different keys: wait for the ticks still on
        their way, so what is shown and written at the end is the whole run."""
        with self._tick_in:
            return self._tick_in.wait_for(lambda: self.n_ticks >= self.sc.n_steps, timeout=timeout_s)

    def _on_states(self, key: str, payload: bytes) -> None:
        rows = self.node.channels["states"].decode(payload, key=key)
        if rows is None:
            return
        if rows.tick >= self.sc.n_steps or not len(rows.agents):
            return
        with self.lock:
            self._aux[rows.tick, rows.agents] = rows.aux
            self._note_states(rows.tick, rows.agents, len(rows.agents), rows.stamp_ns)
            self.n_messages += 1

    def _on_cmds(self, key: str, payload: bytes) -> None:
        rows = self.node.channels["cmds"].decode(payload, key=key)
        if rows is None or not len(rows.agents):
            return
        # a command the world refuses (outside C) delivered nothing either
        ok = self._act.admits(rows.xi)
        edges = rows.edges()[np.repeat(ok, rows.used_count)]
        with self.lock:
            t = rows.tick
            if t >= self._n_steps or (self.realtime and t < self.latest_tick - self.stale_ticks):
                return  # realtime: the world rejects it too, computed from a pose long gone
            self._cmd_in[t, rows.agents] = True
            self._edges.add(t, rows.agents[ok], edges)

    def _note_tick(self, t: int) -> None:
        """Under the lock: when the world's tick t first came."""
        if not self._have[t]:
            self._tick_at[t] = self._last_tick_at = time.monotonic()

    def _note_states(self, t: int, agents, rows: int, stamp_ns: int) -> None:
        """Under the lock: the states of `agents` for tick t came, published at `stamp_ns` (wall clock)."""
        self._state_in[t, agents] = True
        self._states_heard[t] += rows
        self._latency_ms[t, agents] = (time.time_ns() - stamp_ns) / 1e6

    def _on_event(self, key: str, payload: bytes) -> None:
        msg = self.node.channels["event"].decode(payload, key=key)
        if msg is None:
            return
        self.record(msg.source, msg.kind, msg.text, t_s=msg.t_s)
        # the first stall or non-finite state names the cause; others follow from it
        if msg.kind in ("stall", "non-finite") and not self.failed.is_set():
            self.failure = f"{msg.source}: {msg.text}"
            self.failed.set()
        if msg.kind == "done" and msg.source == "world":
            self.done.set()

    def record(self, source: str, kind: str, text: str, *, t_s: float | None = None) -> None:
        wall = time.monotonic() - self.t0
        with self.lock:
            if kind == "counters":
                try:
                    body = json.loads(text)
                except ValueError:
                    body = {"unreadable": text}
                # a host's event carries its agents' reports: each filed as the agent's own (agent/K)
                per_agent = body.pop("per_agent", None) if isinstance(body, dict) else None
                if isinstance(per_agent, dict):
                    self.counters.update({k: v for k, v in per_agent.items() if isinstance(k, str)
                                          and k.startswith("agent/") and isinstance(v, dict)})
                self.counters[source] = body
                return
            self.events.append({"wall_s": round(wall, 4), "t_s": t_s, "source": source, "kind": kind, "text": text})
        if kind not in ("done",):
            self.echo(f"[{wall:7.2f} s] {source}: {kind}: {text}")

    def on_agents(self, joined: np.ndarray, left: np.ndarray) -> None:
        """Agents whose token came back rejoined, agents no token names any more are lost: one event for all the
        agents of one token change (a hosted block's: `agents 0–2499`), `agent/K` for one."""
        if self.node.stopped.is_set():
            return
        back = [k for k in joined.tolist() if k in self.lost]
        gone = [k for k in left.tolist() if k not in self.lost]
        self.lost.difference_update(back)
        self.lost.update(gone)
        self.ever_lost.update(gone)
        if back:
            self.record(_agents_source(back), "rejoined", "liveliness token back", t_s=self.latest_t())
        if gone:
            self.record(_agents_source(gone), "lost", "liveliness token gone (process died or disconnected)",
                        t_s=self.latest_t())

    def on_liveliness(self, key: str, alive: bool) -> None:
        keys = self.node.keys
        if key != keys.alive("world"):
            return
        lost = not alive and not self.node.stopped.is_set()
        if lost:
            # before world_alive: the supervisor that reads it False (the DELETE is in) clears world_lost to
            # restart the world, and a set still to come would read as the restarted world lost too
            self.world_lost.set()
        self.world_alive = alive
        if lost:
            self.record("world", "lost", "liveliness token gone")

    def release_settled(self) -> None:
        """Rows well behind the newest tick leave resident memory (they stay in the spill files)."""
        before = self.latest_tick - self._resident_ticks
        self._spill.release(before)
        with self.lock:
            self._edges.settle(before)

    def ticking_s(self) -> float:
        """Wall seconds from the start to the last tick heard (0 without a tick)."""
        with self.lock:
            return 0.0 if self._last_tick_at is None else max(0.0, self._last_tick_at - self.t0)

    def since_last_tick_s(self) -> float:
        """Wall seconds since the last tick heard (since the start without a tick): the end of the run so far."""
        with self.lock:
            return time.monotonic() - (self.t0 if self._last_tick_at is None else self._last_tick_at)

    def latest_t(self) -> float | None:
        with self.lock:
            return self.latest_tick * self.sc.dt_s if self.latest_tick >= 0 else None

    def current_error(self) -> tuple[str, float] | None:
        """For the status line; a large swarm's errors (O(N) each) are recomputed less often, not every 0.1 s."""
        n = self.sc.n_agents
        # and never more than a tenth of a core: the exact error is O(N²) at worst (3 s a call at 10,000 SE(3)
        # agents far from coordination), and its thread is the one the run's callbacks share the GIL with
        every_s = max(0.1 * max(1, math.ceil(n / 200)), 10 * getattr(self, "_err_cost_s", 0.0))
        now = time.monotonic()
        if now - getattr(self, "_err_at", -math.inf) >= every_s:
            self._err = self._current_error()
            self._err_at = time.monotonic()
            self._err_cost_s = self._err_at - now
        return self._err

    def _current_error(self) -> tuple[str, float] | None:
        """The verdict's own target error (swarm.report.target_error) at the newest tick, over the agents alive."""
        with self.lock:
            t = self.latest_tick
            if t < 0:
                return None
            alive = self._alive[t].copy()
            g, xi, aux = self._g[t][None].copy(), self._xi[t][None].copy(), self._aux[t][None].copy()
        sc, law, n = self.sc, self.node.law, self.sc.n_agents
        if not alive.any():
            return None
        gap = np.isnan(aux[0]) & alive[:, None]
        if gap.any():  # a state not in yet: the scenario's initial aux stands in, as trajectory() does at tick 0
            aux[0][gap] = initial_state(sc, law)[1][gap]
        one = Trajectory(t=np.array([t * sc.dt_s]), g=g, xi=xi, aux=aux, edges=DeliveredEdges.empty(1, n),
                         group=sc.group, law=law.name, dt_s=sc.dt_s, alive=alive[None])
        return target_error(sc, one)

    def trajectory(self) -> Trajectory:
        sc = self.sc
        with self.lock:
            ticks = np.flatnonzero(self._have)
            g, xi, edges = self._g[ticks], self._xi[ticks], self._edges.of(ticks)
            aux, alive = self._aux[ticks], self._alive[ticks]
        # realtime: a tick may pass without a fresh state from a live agent; carry its last one forward, from
        # the scenario's initial value (what every agent starts with) at tick 0
        aux, _ = carry_aux(aux, alive, self.initial_aux() if len(ticks) and ticks[0] == 0 else None)
        law = self.node.law
        return Trajectory(t=ticks.astype(float) * sc.dt_s, g=g, xi=xi, aux=aux, edges=edges,
                          group=sc.group, law=law.name, dt_s=sc.dt_s, aux_labels=tuple(law.aux_labels),
                          scenario_toml=sc.to_toml(), alive=alive)

    # -- reading: what a sink writes as the run goes (the recorder), from the arrays above --------------------
    def initial_aux(self) -> np.ndarray:
        """(N, m): the scenario's initial aux, what every agent starts with (the aux before tick 0)."""
        return np.asarray(initial_state(self.sc, self.node.law)[1], dtype=float)

    def ticks_after(self, tick: int) -> HeldTicks:
        """The ticks held after `tick`, up to the newest, with their completeness and arrival time."""
        with self.lock:
            lo, hi = max(0, tick + 1), self.latest_tick + 1
            ticks = lo + np.flatnonzero(self._have[lo:hi]) if hi > lo else np.zeros(0, dtype=np.int64)
            missing = self._alive[ticks] & ~(self._state_in[ticks] & self._cmd_in[ticks])
            arrived = self._tick_at[ticks]
        return HeldTicks(ticks.astype(np.int64), ~missing.any(axis=1), arrived)

    def rows(self, ticks: np.ndarray, *,
             aux_before: np.ndarray | None) -> tuple[TickBatch, np.ndarray, np.ndarray | None]:
        """Copies of these held ticks' rows, aux carried from `aux_before` (see carry_aux); returns them, the state
        rows heard for each tick so far (repeats included) and the carry for the ticks after them."""
        ticks = np.asarray(ticks, dtype=np.int64)
        with self.lock:
            g, xi, aux, alive = self._g[ticks], self._xi[ticks], self._aux[ticks], self._alive[ticks]
            edges, lat, states = self._edges.of(ticks), self._latency_ms[ticks], self._states_heard[ticks]
            sensed = None if self._sensed is None else self._sensed[ticks]
        aux, carry = carry_aux(aux, alive, aux_before)
        return TickBatch(ticks, g, xi, aux, alive, edges, lat, sensed), states.astype(np.int64), carry

    def heard_through(self, tick: int) -> tuple[int, int]:
        """(ticks held, state rows heard for them) over ticks 0..tick."""
        with self.lock:
            end = max(0, tick + 1)
            return int(np.count_nonzero(self._have[:end])), int(self._states_heard[:end].sum())

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
