"""`swarm agent --id K` and `swarm agent --ids LO-HI`: a block controller on a bus.

The node hears its agents' poses from the world (their localisation) and their in-neighbours' states, hands them
to its `BlockController` (agent/_block.py: the control, pure), and publishes what comes out: each agent's state to
its peers and its command to the world. One agent (`--id K`) is the block K..K and speaks as `agent/K`; a block
(`--ids LO-HI`, "a host") speaks as `host/LO-HI`, and each of its agents keeps its own identity: its id, its
liveness (the process's one agent token names its agents: `alive/agent/K`, a block's `alive/agent/LO-HI`, and
swarm/_liveness.py the runs still there once some left; besides, the block's `alive/block/LO-HI` and, once every
agent of it is ready, its `alive/block-ready/LO-HI`), its in-links with their own seeded channel models, its
sequence numbers and counters (reported as `agent/K`). A state from an agent of the block to another of the same
block is handed over in memory, through the same link model a message from elsewhere goes through. Nothing
absolute enters the law: each agent forms λ_jk = g_k⁻¹ g_j itself. With relative sensing the node hears what its
agents sensed instead of their poses (`Sensed`, world/sensed/LO-HI) and its states carry no pose.

Threads: the bus's callback thread decodes and queues (poses, states, faults, liveliness) and wakes the control
loop when what it waits for is in (a pose; the last missing state of the tick it waits on, not each state); the
loop alone calls the controller. Realtime puts go through an outbox thread (swarm/_outbox.py).
"""

from __future__ import annotations

import threading
import time

import msgspec
import numpy as np

from agent._block import BlockController
from agent._links import LinkReporter
from agent._step import NonFiniteStateError, Step
from swarm.bus import Bus
from swarm.node import Node, Outbox, wall_ns
from swarm.scenario import Scenario
from swarm.text import agents_text
from swarm.wire import CmdRows, StateRows, agent_token_ids, format_block
from topology import SensedEdges

__all__ = ["AgentNode", "parse_ids", "run_agent"]


def parse_ids(text: str, n_agents: int) -> range:
    """'LO-HI' (inclusive) or 'K' → range; a clear error for anything else."""
    lo, sep, hi = text.strip().partition("-")
    if not lo.isdigit() or (sep and not hi.isdigit()):
        raise ValueError(f"--ids {text!r}: a block of agents like 0-99 (inclusive) or a single id")
    first, last = int(lo), int(hi) if sep else int(lo)
    if first > last:
        raise ValueError(f"--ids {text!r}: the first id is larger than the last")
    if last >= n_agents:
        raise ValueError(f"--ids {text!r}: the scenario has agents 0..{n_agents - 1}")
    return range(first, last + 1)


class AgentNode(Node):
    """Agents `ids` of scenario `sc` on `bus`. `single`: one agent that is a process of its own (`--id K`)."""

    def __init__(self, sc: Scenario, *, ids: range, run_id: str, bus: Bus, clock: str, single: bool = False,
                 rejoin: bool = False, secret: bytes | str | None = "env") -> None:
        if len(ids) == 0 or ids.start < 0 or ids.stop > sc.n_agents:
            raise ValueError(f"--ids: the scenario has agents 0..{sc.n_agents - 1}")
        if single and len(ids) != 1:
            raise ValueError("a single agent is a block of one")
        if rejoin and not single:
            raise ValueError("--rejoin: a hosted block cannot rejoin; restart its agents one by one with --id")
        self.ctrl = ctrl = BlockController(sc, ids, clock=clock)
        self.ids, self.lo, self.hi = ctrl.ids, ids.start, ids.stop - 1
        self.block = format_block(self.lo, self.hi)
        self.single, self.clock, self.rejoin = single, clock, rejoin
        self._cond = threading.Condition()
        self._inbox: list[tuple] = []  # what the bus heard, for the loop: ("states", rows, ns, s), ("fault", msg, t)
        # tick → (agents, g, sensed): their poses (shared mode) or what they sensed (relative sensing)
        self._poses: dict[int, tuple[np.ndarray, np.ndarray | None, SensedEdges | None]] = {}
        self._dead: set[int] = set()  # agents elsewhere whose token is gone
        self._dead_changes = 0
        self._agent_tokens: dict[str, object] = {}  # <ids> → the token alive/agent/<ids> (swarm/_liveness.py)
        self._tick = 0  # the tick being computed: live faults apply from the next one
        self._seq_out = np.zeros(len(ids), dtype=np.int64)  # each agent's next state's sequence number
        self._sent = np.zeros(len(ids), dtype=np.int64)  # states put per agent
        # realtime: how long a tick waits for its in-neighbours' states of the same tick (docs/reliability.md)
        self._same_tick_wait_s = sc.runtime.same_tick_wait_periods * sc.dt_s if clock == "realtime" else 0.0
        # The senders whose tick-`_awaiting_tick` states the loop waits for (lockstep's tick, realtime's same-tick
        # wait), None when it waits for none: the bus's thread strikes off each sender it hears of that tick and
        # wakes the loop once, when the last is in, rather than for every state to re-check
        self._awaiting: set[int] | None = None
        self._awaiting_tick = 0
        self._wake_on_any_state = False  # a rejoining agent waits for any in-neighbour's state
        self._blocks: set[tuple[int, int]] = set()  # the blocks whose tokens are up (alive/block/LO-HI)
        if single:
            super().__init__(sc, role="agent", index=self.lo, run_id=run_id, bus=bus, secret=secret)
        else:
            super().__init__(sc, role="host", index=self.block, run_id=run_id, bus=bus, secret=secret)
            self.name = f"host/{self.block}"
        realtime = clock == "realtime"
        keys = self.keys
        self._state_key, self._cmd_key = keys.states(self.block), keys.cmds(self.block)
        # Nothing is dropped by the network: every loss of a state is the channel model's decision. Lockstep puts
        # from the loop (it waits for its neighbours anyway). Realtime puts from the outbox's thread: a congested
        # link cannot stall the control loop, and a message replaced before it could be put is counted as
        # superseded — the freshest state wins, by decision. (DROP lost 20 of 1,055,530 states in the soak.)
        self._state_pub = self.bus.publisher(self._state_key, congestion="block", express=realtime)
        self._cmd_pub = self.bus.publisher(self._cmd_key, congestion="block", express=realtime)
        self._outbox = (Outbox({"state": self._state_pub, "cmd": self._cmd_pub},
                               name=f"{self.name.replace('/', '-')}-outbox") if realtime else None)
        self._links = LinkReporter(ctrl.latency, bus=self.bus, key=keys.link_stats(self.block),
                                   channel=self.channels["links"], dt_s=sc.dt_s)
        view = (keys.sensed(self.block), self._on_sensed) if ctrl.relative else (keys.poses(self.block), self._on_poses)
        self._subs = [self.bus.subscribe(*view),
                      self.bus.subscribe(keys.control("fault"), self._on_fault)]
    # -- bus callbacks (the bus's thread: decode, queue, notify) -------------------------------------
    def _on_poses(self, key: str, payload: bytes) -> None:
        rows = self.channels["poses"].decode(payload, key=key)  # the key's block is this one: checked there
        if rows is None:
            return
        with self._cond:
            self._poses[rows.tick] = (rows.agents, rows.g, None)
            self._cond.notify_all()

    def _on_sensed(self, key: str, payload: bytes) -> None:
        rows = self.channels["sensed"].decode(payload, key=key)
        if rows is None:
            return
        with self._cond:
            self._poses[rows.tick] = (rows.agents, None, SensedEdges(rows.edges(), rows.lam))
            self._cond.notify_all()

    def _on_states(self, key: str, payload: bytes) -> None:
        rows = self.channels["states"].decode(payload, key=key)
        if rows is not None and len(rows.agents):
            self._heard(rows)

    def _heard(self, rows: StateRows) -> None:
        now_ns, now_s = wall_ns(), time.monotonic()
        with self._cond:
            self._inbox.append(("states", rows, now_ns, now_s))
            awaiting = self._awaiting
            if awaiting and rows.tick >= self._awaiting_tick:
                if len(rows.agents) == 1:
                    awaiting.discard(int(rows.agents[0]))
                else:
                    awaiting.difference_update(rows.agents.tolist())
                if not awaiting:
                    self._cond.notify_all()
            elif self._wake_on_any_state:
                self._cond.notify_all()

    def _on_fault(self, key: str, payload: bytes) -> None:
        msg = self.channels["fault"].decode(payload, key=key)
        if msg is None:
            return
        with self._cond:
            # The tick in progress may already have read its links: the fault applies from the next one, exactly,
            # so the recorded window is the true one.
            self._inbox.append(("fault", msg, self._tick + 1))

    def on_stop(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def on_block(self, block: tuple[int, int], alive: bool) -> None:
        with self._cond:
            (self._blocks.add if alive else self._blocks.discard)(block)
            self._cond.notify_all()

    def on_agents(self, joined: np.ndarray, left: np.ndarray) -> None:
        mine = self.ctrl.mine  # the block's own agents leave by its controller, not by their tokens
        came, went = self.ctrl.schedule.token_changes(joined[~mine[joined]], left[~mine[left]])
        if came or went:
            with self._cond:
                self._dead.difference_update(came)
                self._dead.update(went)
                self._dead_changes += 1
                self._cond.notify_all()

    # -- identity ----------------------------------------------------------------------------------
    def announce(self, *, peers: list[str], timeout_s: float, all_sources: bool = True, agents=()) -> None:
        """The handshake, in an order that cannot deadlock and loses nothing: the block's token first (the world
        batches poses by block; peers learn where this block's states are put); then, once every in-neighbour is
        covered by a block token, a subscription to exactly those blocks' states (not to every block's: a ring of
        100 single agents would hear 10,000 states a tick instead of 200); then the agent token naming this
        process's agents (a peer waits for its neighbours to be named, and a token follows the subscriptions declared
        before it on the same link); the peers'; ready.
        `all_sources` False (a rejoin: some in-neighbours may be gone for good): the peers first, then the blocks of
        the in-neighbours there are."""
        self._tokens.append(self.bus.token(self.keys.alive("block", self.block)))
        sources = self.ctrl.sources
        deadline = time.monotonic() + timeout_s
        if not all_sources:
            self.wait_peers(peers, timeout_s=timeout_s, agents=agents)

        def covered() -> bool:
            return all(any(lo <= j <= hi for lo, hi in self._blocks) for j in sources)

        def uncovered() -> list[int]:
            return [j for j in sources if not any(lo <= j <= hi for lo, hi in self._blocks)]

        self.waiting_for = lambda: f"waiting for a block token naming in-neighbours {agents_text(uncovered())}"
        with self._cond:
            if all_sources and not self._cond.wait_for(lambda: covered() or self.stopped.is_set(), timeout=timeout_s):
                raise TimeoutError(f"no block token after {timeout_s:.1f}s for in-neighbours "
                                   f"{agents_text(uncovered())}")
            blocks = sorted(b for b in self._blocks if any(b[0] <= j <= b[1] for j in sources))
        for lo, hi in blocks:
            self._subs.append(self.bus.subscribe(self.keys.states(format_block(lo, hi)), self._on_states))
        self._name_agents()
        self.wait_peers(peers, timeout_s=max(0.0, deadline - time.monotonic()), agents=agents)
        # one readiness token for the whole block: start-up costs a token per process, not per agent
        self._tokens.append(self.bus.token(self.keys.alive("block-ready", self.block)))
        self.waiting_for = lambda: "ready: waiting for the start signal"

    def _name_agents(self) -> None:
        """Declare the agent tokens naming exactly the agents here (swarm/_liveness.py): `K` for a single agent,
        one `LO-HI` per run of a block's agents still here. The new ones first, then the ones that named an agent
        that left: to everyone else the others never went."""
        present = np.array([k for k in self.ids.tolist() if k not in self.ctrl.gone], dtype=np.int64)
        want = agent_token_ids(present, single=self.single)
        for ids in want:
            if ids not in self._agent_tokens:
                self._agent_tokens[ids] = self.bus.token(self.keys.alive("agent", ids))
        for ids in [i for i in self._agent_tokens if i not in want]:
            self._agent_tokens.pop(ids).undeclare()

    def _leave_agent(self, k: int) -> None:
        """Agent k stops as if its robot had died: no token names it any more, nothing more is sent for it."""
        if self._agent_tokens:
            self._name_agents()

    # -- the loop's side ---------------------------------------------------------------------------
    def _drain(self) -> None:
        """Hand what the bus queued to the controller (on the loop's thread: the controller is not shared)."""
        with self._cond:
            items, self._inbox = self._inbox, []
        for item in items:
            if item[0] == "states":
                self.ctrl.receive(item[1], now_ns=item[2], now_s=item[3])
            else:
                self.ctrl.queue_fault(item[1], from_tick=item[2])

    def _begin(self, tick: int) -> bool:
        """Start `tick`: due faults and leaves (tokens withdrawn, said); False once every agent here has left."""
        with self._cond:
            self._tick = tick
        self._drain()
        t_s = tick * self.scenario.dt_s
        for k, kind, text in self.ctrl.begin(tick):
            if kind == "left":
                self._leave_agent(k)
            self.event(kind, text, t_s=t_s, source=f"agent/{k}")
        return not self.ctrl.all_gone

    def _take_pose(self, tick: int) -> tuple[np.ndarray, np.ndarray | None, SensedEdges | None]:
        """This tick's poses (or sensings) of the agents that compute (the world's batch, minus those that left)."""
        agents, g, sensed = self._poses.pop(tick)
        if not self.ctrl.gone:
            return agents, g, sensed
        keep = self.ctrl.active(agents)
        return agents[keep], None if g is None else g[keep], sensed

    def _send_states(self, tick: int, agents: np.ndarray, g: np.ndarray | None) -> None:
        stamp_ns = wall_ns()
        rows = self.ctrl.states_for(tick, agents, g, stamp_ns=stamp_ns)
        msg = rows.to_msg()  # the payload's bytes once; each put numbers the agents' states anew
        ch, key, idx = self.channels["states"], self._state_key, agents - self.lo

        def encode(_slot_seq: int) -> bytes:
            # each agent's own sequence numbers, assigned when put (realtime: on the outbox's thread), so a
            # receiver's gap is the network's loss alone, never a state this side replaced by a fresher one
            seq = self._seq_out[idx]
            self._seq_out[idx] += 1
            self._sent[idx] += 1
            return ch.encode(msgspec.structs.replace(msg, seq=seq.astype("<i8").tobytes()), key=key)

        if self._outbox is not None:
            self._outbox.offer("state", encode)
        else:
            self._state_pub.put(encode(0))
        # to the agents of this block: in memory, through the same bookkeeping as a state heard from elsewhere
        self.ctrl.receive(rows, now_ns=stamp_ns, now_s=time.monotonic(), local=True)

    def _send_cmds(self, tick: int, agents: np.ndarray, out: Step) -> None:
        # out.used is by receiver: each agent's sources are one run of it
        counts = [len(out.used)] if len(agents) == 1 else np.bincount(np.searchsorted(agents, out.used[:, 1]),
                                                                       minlength=len(agents))
        payload = self.channels["cmds"].encode(CmdRows(tick, tick, agents, out.xi, counts, out.used[:, 0]),
                                               key=self._cmd_key)
        if self._outbox is not None:
            self._outbox.offer("cmd", lambda _seq: payload)
        else:
            self._cmd_pub.put(payload)
        self.ctrl.count(agents, "commands sent")

    def _step(self, tick: int, agents: np.ndarray, g: np.ndarray, **kw) -> Step | None:
        """The controller's step; None when it gave an agent a non-finite state: said in one event (tick, agent,
        variable) that fails the run, and the loop ends (nothing more is commanded from a state that overflowed)."""
        try:
            return self.ctrl.step(tick, agents, g, **kw)
        except NonFiniteStateError as exc:
            self.counters["non-finite states"] += 1
            self.event("non-finite", str(exc), t_s=tick * self.scenario.dt_s, source=f"agent/{exc.agent}")
            return None

    def _stall(self, why: str) -> None:
        self.counters["stalls"] += 1
        self.event("stall", why)

    def _await_states(self, tick: int, agents: np.ndarray, timeout_s: float) -> list[int] | None:
        """Until every in-neighbour's tick-`tick` state is in, or `timeout_s`: the in-neighbours still missing
        (empty: all in), None when stopped. Woken once the bus's thread has heard every missing sender of the tick
        (`_heard`), by tokens that go (the dead are not waited for) and by the stop; the controller then judges
        what came (a state it takes as no newer than the one it holds leaves its sender missing: the wait goes on)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._drain()
            with self._cond:
                dead, seen = set(self._dead), self._dead_changes
            missing = self.ctrl.missing(tick, agents, dead)
            if not missing:
                return None if self.stopped.is_set() else []
            with self._cond:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return missing
                awaiting = set(missing)
                for item in self._inbox:  # queued since the drain: heard already
                    if item[0] == "states" and item[1].tick >= tick:
                        awaiting.difference_update(item[1].agents.tolist())
                if awaiting:
                    self._awaiting, self._awaiting_tick = awaiting, tick
                    self._cond.wait_for(lambda s=seen: not self._awaiting or self._dead_changes != s
                                        or self.stopped.is_set(), timeout=remaining)
                    self._awaiting = None
            if self.stopped.is_set():
                return None

    def _wait_states(self, tick: int, agents: np.ndarray) -> bool:
        """Lockstep: until every in-neighbour's tick-`tick` state is in (False: stopped, or a stall said)."""
        stall = self.scenario.runtime.stall_timeout_s
        missing = self._await_states(tick, agents, stall)
        if missing:
            self._stall(f"tick {tick}: no state from {agents_text(missing)} within {stall:g} s")
        return missing == []

    def _wait_same_tick(self, tick: int, agents: np.ndarray) -> None:
        """Realtime: until every in-neighbour's state of `tick` is in (then this tick's step uses its neighbours'
        states of the tick, as lockstep and the reference do), at most `same_tick_wait_periods` of the period.
        Counted per agent: `ticks with every neighbour's state of the tick`, or `same-tick waits timed out` (the
        step then takes the newest states held, some of an earlier tick)."""
        all_in = self._await_states(tick, agents, self._same_tick_wait_s) == []
        self.ctrl.count(agents, "ticks with every neighbour's state of the tick" if all_in
                        else "same-tick waits timed out")

    # -- the two loops -----------------------------------------------------------------------------
    def run_lockstep(self) -> None:
        stall = self.scenario.runtime.stall_timeout_s
        tick = 0
        while not self.stopped.is_set():
            if not self._begin(tick):
                return  # every agent here has left
            with self._cond:
                # twice the stall timeout: when the world is waiting for some agent, the world names it first
                if not self._cond.wait_for(lambda t=tick: t in self._poses or self.stopped.is_set(),
                                           timeout=2 * stall):
                    self._stall(f"no pose for tick {tick} from the world within {2 * stall:g} s")
                    return
                if self.stopped.is_set():
                    return
                agents, g, sensed = self._take_pose(tick)
            if len(agents):
                self._send_states(tick, agents, g)
                # every in-neighbour's tick-t state, whatever the link does to it
                if not self._wait_states(tick, agents):
                    return
                out = self._step(tick, agents, g, sensed=sensed)
                if out is None:
                    return
                self._send_cmds(tick, agents, out)
                self._links.maybe_report(tick)
            tick += 1

    def run_realtime(self) -> None:
        # Paced by the world: a step starts when the world's pose of a tick is heard (the newest, if several came
        # while the last step ran), so every tick's command has the world's whole period to reach it. A timer of
        # the agent's own would sit at an arbitrary phase of the world's period and leave its command that much
        # less time: late, the world applies the previous one (docs/reliability.md#clocks).
        period = self.scenario.dt_s
        last_tick = -1
        while not self.stopped.is_set():
            self._drain()
            with self._cond:
                if not self._poses:
                    self._cond.wait(timeout=period)
                    continue
                heard_s = time.monotonic()
                tick = max(self._poses)
                agents, g, sensed = self._poses[tick]
                self._poses.clear()
            if not self._begin(tick):
                return
            if self.ctrl.gone:
                keep = self.ctrl.active(agents)
                agents, g = agents[keep], None if g is None else g[keep]
            if not len(agents):
                continue
            if tick == last_tick:
                self.ctrl.count(agents, "control ticks without a new pose")
            # ticks the block did not step (it was late: the world held its command): this step takes them in
            span = tick - last_tick if last_tick >= 0 else 1
            if span > 1:
                self.ctrl.count(agents, "steps spanning skipped ticks")
            last_tick = tick
            self._send_states(tick, agents, g)
            if self._same_tick_wait_s > 0:
                self._wait_same_tick(tick, agents)
            with self._cond:
                dead = frozenset(self._dead)
            out = self._step(tick, agents, g, now_ns=wall_ns(), now_s=time.monotonic(), dead=dead, sensed=sensed,
                             span_ticks=span)
            if out is None:
                return
            self._send_cmds(tick, agents, out)
            self._links.maybe_report(tick)
            if time.monotonic() > heard_s + period:  # the command went out after the world's next tick
                self.counters["deadline misses"] += 1
                self.ctrl.count(agents, "deadline misses")

    def _adopt(self) -> None:
        """Rejoin (a single agent, realtime): once a pose and, within 2·neighbour_timeout_s, an in-neighbour's state
        are in, the controller's rejoin rule (BlockController.adopt) sets the agent's auxiliary state."""
        rt = self.scenario.runtime
        with self._cond:
            # the world takes it back on seeing its token: wait for its pose, then for a neighbour's state
            self._cond.wait_for(lambda: bool(self._poses) or self.stopped.is_set(), timeout=rt.stall_timeout_s)
            self._wake_on_any_state = True
        deadline = time.monotonic() + 2 * rt.neighbour_timeout_s
        while not self.stopped.is_set():
            self._drain()
            remaining = deadline - time.monotonic()
            if self.ctrl.heard_any() or remaining <= 0:
                break
            with self._cond:
                self._cond.wait_for(lambda: bool(self._inbox) or self.stopped.is_set(), timeout=remaining)
        with self._cond:
            self._wake_on_any_state = False
            if not self._poses:
                return
            tick = max(self._poses)
            _, g, sensed = self._poses[tick]
            g = None if g is None else g[0]
        # receivers drop states whose seq is not newer than the last one they had from this agent
        self._seq_out[:] = tick  # before the first offer: the outbox's thread reads it at its first put
        how = self.ctrl.adopt(self.lo, g, now_ns=wall_ns(), now_s=time.monotonic(), sensed=sensed)
        self.event("rejoined", f"at tick {tick}: {how}", t_s=tick * self.scenario.dt_s)

    def run(self) -> None:
        ctrl, keys = self.ctrl, self.keys
        if self.rejoin:
            if self.clock != "realtime":
                raise ValueError("--rejoin: only a realtime run can be rejoined (lockstep ticks wait for no one)")
            # the run is under way: no start signal will come, and some peers may be gone for good
            self.announce(peers=[keys.alive("world"), keys.alive("coordinator")],
                          timeout_s=self.scenario.runtime.startup_timeout_s, all_sources=False)
            self.started.set()
            self._adopt()
        else:
            # the in- and out-neighbours named by agent tokens: their subscriptions to what this block sends are in
            self.announce(peers=[keys.alive("world"), keys.alive("coordinator")],
                          agents=sorted(set(ctrl.sources) | set(ctrl.sinks)),
                          timeout_s=self.scenario.runtime.startup_timeout_s)
        self.started.wait()
        if not self.stopped.is_set():
            (self.run_realtime if self.clock == "realtime" else self.run_lockstep)()
        self.stopped.wait()
        self._close_outbox()
        self._links.maybe_report(self._tick, final=True)
        self.report_counters()

    def _close_outbox(self) -> None:
        """Realtime: what the outbox put, superseded, or had not put yet when the run stopped, into the counters."""
        if self._outbox is None:
            return
        names = {"state": "states", "cmd": "commands"} if self.single else \
            {"state": "state batches", "cmd": "command batches"}
        self._outbox.close_into(self.counters, names=names)
        self._outbox = None

    def report_counters(self, extra: dict | None = None) -> None:
        """A single agent reports as `agent/K`; a block as itself, in one event that carries each of its agents'
        report as `agent/K` (`per_agent`: the collector files each under its agent), not an event per agent:
        thousands of them at the end of a run arrived after the coordinator had stopped waiting."""
        ctrl = self.ctrl
        self.counters.update(ctrl.counters)
        latency = ctrl.latencies_ms[:]
        per_agent = {}
        for i, k in enumerate(self.ids.tolist()):
            report = ctrl.agent_report(k)
            report["counters"]["states sent"] = int(self._sent[i])
            if self.single:
                counters = {**report["counters"], **self.counters}
                self.counters.clear()
                self.counters.update(counters)
                super().report_counters({"links": report["links"], "latency_ms": latency, **(extra or {})})
                return
            if k in ctrl.gone:
                continue
            per_agent[f"agent/{k}"] = {"counters": report["counters"], "links": report["links"], "host": self.block}
        super().report_counters({"agents": self.block, "latency_ms": latency, **(extra or {}), "per_agent": per_agent})

    def close(self) -> None:
        self._close_outbox()
        for s in self._subs:
            s.undeclare()
        for tok in self._agent_tokens.values():
            tok.undeclare()
        self._agent_tokens.clear()
        super().close()


def run_agent(sc: Scenario, *, agent_id: int, run_id: str, bus: Bus, clock: str) -> int:
    with AgentNode(sc, ids=range(agent_id, agent_id + 1), run_id=run_id, bus=bus, clock=clock,
                   single=True) as node:
        node.run()
        return 1 if node.counters["stalls"] or node.counters["non-finite states"] else 0
