"""`swarm agent --id K SCENARIO`: one agent as its own process.

It hears its own pose from the world (its localisation) and its in-neighbours' states over zenoh, forms the
relative poses λ_jk = g_k⁻¹ g_j itself, runs the scenario's law — the very `Law.step` the reference swarm
runs — and publishes its state to its peers and its command to the world. Nothing absolute enters the law.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import zenoh

from swarm._node import Node, wall_ns
from swarm.laws import Neighbourhood
from swarm.scenario import Scenario, initial_state
from swarm.transport import SequenceTracker, ZenohOptions, declare_publisher
from swarm.wire import Cmd, Pose, State, flat
from topology import build_schedule

__all__ = ["AgentProcess", "run_agent"]

_LATENCY_SAMPLES = 4000


class AgentProcess(Node):
    def __init__(self, sc: Scenario, *, agent_id: int, run_id: str, zenoh_options: ZenohOptions,
                 clock: str) -> None:
        if not 0 <= agent_id < sc.n_agents:
            raise ValueError(f"--id {agent_id}: the scenario has agents 0..{sc.n_agents - 1}")
        self.k = agent_id
        self.clock = clock
        self.schedule = build_schedule(sc)
        union = self.schedule.union()
        self.in_neighbours = sorted({int(j) for j, k in union if k == agent_id})
        self.out_neighbours = sorted({int(k) for j, k in union if j == agent_id})
        law = sc.build_law()
        _, aux0 = initial_state(sc, law)
        self.aux = aux0[agent_id].copy()
        self.xi_prev = np.zeros(sc.lie_group().dim)
        self._cond = threading.Condition()
        self._poses: dict[int, Pose] = {}
        self._states: dict[int, dict[int, State]] = defaultdict(dict)  # tick → j → state (lockstep)
        self._latest: dict[int, tuple[State, int]] = {}  # j → (state, receive wall ns) (realtime)
        self._dead: set[int] = set()
        self._seq = SequenceTracker()
        self.latencies_ms: list[float] = []
        self.link = {j: {"delivered": 0, "used": 0, "zenoh_dropped": 0, "stale": 0} for j in self.in_neighbours}
        super().__init__(sc, role="agent", index=agent_id, run_id=run_id, zenoh_options=zenoh_options)
        realtime = clock == "realtime"
        # Lockstep must lose nothing (a lost state would stall a tick): block. Realtime prefers the freshest
        # state to a complete history: drop under congestion, and count the gaps by sequence number.
        self._state_pub = declare_publisher(self.session, self.keys.state(agent_id),
                                            congestion="drop" if realtime else "block", express=realtime)
        self._cmd_pub = declare_publisher(self.session, self.keys.cmd(agent_id), congestion="block",
                                          express=realtime)
        self._subs = [self.session.declare_subscriber(self.keys.pose(agent_id), self._on_pose)]
        self._subs += [self.session.declare_subscriber(self.keys.state(j), self._on_state) for j in self.in_neighbours]
        self._seq_out = 0

    # -- zenoh callbacks (zenoh threads: store and notify, nothing more) ----------------------------
    def _on_pose(self, sample: zenoh.Sample) -> None:
        msg = self.channels["pose"].decode(sample.payload.to_bytes(), key=str(sample.key_expr))
        if msg is None or msg.agent != self.k:
            self.counters["pose rejected"] += msg is not None
            return
        with self._cond:
            self._poses[msg.tick] = msg
            self._cond.notify_all()

    def _on_state(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        msg = self.channels["state"].decode(sample.payload.to_bytes(), key=key)
        if msg is None:
            return
        j = msg.agent
        if j not in self.link or key != self.keys.state(j):
            self.counters["state from unexpected sender"] += 1
            return
        now = wall_ns()
        with self._cond:
            link = self.link[j]
            link["zenoh_dropped"] += self._seq.observe(j, msg.seq)
            link["delivered"] += 1
            if len(self.latencies_ms) < _LATENCY_SAMPLES:
                self.latencies_ms.append((now - msg.stamp_ns) / 1e6)
            if self.clock == "lockstep":
                self._states[msg.tick][j] = msg
            else:
                prev = self._latest.get(j)
                if prev is not None and msg.seq <= prev[0].seq:
                    link["stale"] += 1  # out of order: never let an older state replace a newer one
                else:
                    self._latest[j] = (msg, now)
            self._cond.notify_all()

    def on_stop(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def on_liveliness(self, key: str, alive: bool) -> None:
        prefix = self.keys.alive("agent", "")
        if key.startswith(prefix):
            j = self.keys.last_segment_int(key)
            if j is not None:
                with self._cond:
                    (self._dead.discard if alive else self._dead.add)(j)
                    self._cond.notify_all()

    # -- one tick ----------------------------------------------------------------------------------
    def _publish_state(self, pose: Pose) -> None:
        msg = State(v=1, agent=self.k, tick=pose.tick, t_s=pose.t_s, stamp_ns=wall_ns(), seq=self._seq_out,
                    g=pose.g, aux=flat(self.aux), xi=flat(self.xi_prev))
        self._seq_out += 1
        self._state_pub.put(self.channels["state"].encode(msg))
        self.counters["states sent"] += 1

    def _compute(self, pose: Pose, states: list[State]) -> Cmd:
        G = self.group
        d = G.matrix_dim
        g_k = np.asarray(pose.g).reshape(d, d)
        states = sorted(states, key=lambda s: s.agent)  # the reference sums in-edges in this order
        if states:
            g_j = np.asarray([s.g for s in states]).reshape(-1, d, d)
            lam = G.inverse(np.broadcast_to(g_k, g_j.shape)) @ g_j
            aux_j = np.asarray([s.aux for s in states])
        else:
            lam, aux_j = np.zeros((0, d, d)), np.zeros((0, self.law.aux_dim))
        nb = Neighbourhood(1, np.zeros(len(states), dtype=np.intp), lam, aux_j)
        xi, aux_next = self.law.step(self.aux[None], nb, dt_s=self.scenario.dt_s)
        self.aux = aux_next[0]
        self.xi_prev = xi[0]
        used = tuple(s.agent for s in states)
        for j in used:
            self.link[j]["used"] += 1
        cmd = Cmd(v=1, agent=self.k, tick=pose.tick, seq=pose.tick, xi=flat(xi[0]), used=used)
        return cmd

    def _expected(self, tick: int) -> set[int]:
        edges = self.schedule.edges_at(tick, dt_s=self.scenario.dt_s)
        return {int(j) for j, k in edges if k == self.k}

    def run_lockstep(self) -> None:
        stall = self.scenario.runtime.stall_timeout_s
        tick = 0
        while not self.stopped.is_set():
            with self._cond:
                if not self._cond.wait_for(lambda t=tick: t in self._poses or self.stopped.is_set(), timeout=stall):
                    self._stall(f"no pose for tick {tick} from the world within {stall:g} s")
                    return
                if self.stopped.is_set():
                    return
                pose = self._poses.pop(tick)
            self._publish_state(pose)
            expected = self._expected(tick)
            with self._cond:
                ok = self._cond.wait_for(
                    lambda t=tick, e=expected: e - self._dead <= set(self._states[t]) or self.stopped.is_set(),
                    timeout=stall)
                if self.stopped.is_set():
                    return
                if not ok:
                    missing = sorted(expected - self._dead - set(self._states[tick]))
                    self._stall(f"tick {tick}: no state from agents {missing} within {stall:g} s")
                    return
                got = self._states.pop(tick)
                for old in [t for t in self._states if t < tick]:
                    del self._states[old]
            states = [got[j] for j in sorted(expected) if j in got]
            self._cmd_pub.put(self.channels["cmd"].encode(self._compute(pose, states)))
            tick += 1

    def run_realtime(self) -> None:
        rt = self.scenario.runtime
        period = self.scenario.dt_s
        next_t = time.monotonic()
        last_tick = -1
        while not self.stopped.is_set():
            with self._cond:
                if not self._poses:
                    self._cond.wait(timeout=period)
                    continue
                pose = self._poses[max(self._poses)]
                self._poses.clear()
                latest = dict(self._latest)
            if pose.tick == last_tick:
                self.counters["control ticks without a new pose"] += 1
            last_tick = pose.tick
            self._publish_state(pose)
            now = wall_ns()
            expected = self._expected(pose.tick)
            fresh = [s for j, (s, t_rx) in latest.items()
                     if j in expected and (now - t_rx) / 1e9 <= rt.neighbour_timeout_s and j not in self._dead]
            self.counters["neighbour states too old"] += sum(
                1 for j, (_, t_rx) in latest.items() if j in expected and (now - t_rx) / 1e9 > rt.neighbour_timeout_s)
            self._cmd_pub.put(self.channels["cmd"].encode(self._compute(pose, fresh)))
            self.counters["commands sent"] += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self.stopped.wait(delay)
            else:
                self.counters["deadline misses"] += 1
                next_t = time.monotonic()

    def _stall(self, why: str) -> None:
        self.counters["stalls"] += 1
        self.event("stall", why)

    def run(self) -> None:
        peers = [self.keys.alive("world"), self.keys.alive("coordinator")]
        peers += [self.agent_key(j) for j in sorted(set(self.in_neighbours) | set(self.out_neighbours))]
        self.announce(peers=peers, timeout_s=self.scenario.runtime.startup_timeout_s)
        self.started.wait()
        if not self.stopped.is_set():
            (self.run_realtime if self.clock == "realtime" else self.run_lockstep)()
        self.stopped.wait()
        lat = np.asarray(self.latencies_ms)
        self.report_counters({"links": {str(j): v for j, v in self.link.items()},
                              "latency_ms": lat.tolist()[:_LATENCY_SAMPLES]})

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        super().close()


def run_agent(sc: Scenario, *, agent_id: int, run_id: str, zenoh_options: ZenohOptions, clock: str) -> int:
    with AgentProcess(sc, agent_id=agent_id, run_id=run_id, zenoh_options=zenoh_options, clock=clock) as agent:
        agent.run()
        return 1 if agent.counters["stalls"] else 0

