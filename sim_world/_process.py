"""`swarm world SCENARIO`: the process that holds the true poses and integrates g ← g·exp(dt ξ).

It tells each agent its own pose, applies each agent's latest admissible command, and publishes the truth of
every tick in one batched message for the recorder. A command outside the agent's actuation set C, or
malformed, is rejected and counted, never integrated.

Relative sensing (`sensing.mode = "relative"`): the world plays the agents' relative sensors instead of their
localisation. Each tick it sends each block what its agents sensed (`Sensed`: the noisy λ̃_jk, topology.SensorModel)
and no pose: nothing absolute leaves the world but the truth feed to the recorder. With private frames in the
shared mode each agent is told its pose in its own frame, f_k·g_k.

Stale-command policy (realtime): an agent's last command is held for `runtime.stale_after_s`; after that the
world applies the rest point of the actuation set, ξ = a (u = 0: a steering vehicle goes straight at its
fixed speed, a fully actuated body stops), and counts every such tick.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np

from sim_world._commands import CommandTable
from sim_world._dynamics import world_step
from swarm.bus import Bus, Publisher
from swarm.node import Node
from swarm.scenario import Scenario, initial_state
from swarm.text import agents_text
from swarm.ticks import steps_ceil
from swarm.wire import PoseRows, SensedRows, TruthRows, format_block
from topology import SensorModel, build_schedule, frame_offsets

__all__ = ["WorldProcess", "run_world"]

_CHECKPOINT_EVERY_S = 0.2
_REBASE_AFTER_PERIODS = 5


def _ids(agents: set[int]) -> np.ndarray:
    """A set of agents as an increasing array."""
    return np.sort(np.fromiter(agents, dtype=np.int64, count=len(agents)))


class WorldProcess(Node):
    def __init__(self, sc: Scenario, *, run_id: str, bus: Bus, clock: str,
                 checkpoint: Path | None = None, resume: bool = False, secret: bytes | str | None = "env") -> None:
        self.clock = clock
        g0, _ = initial_state(sc)
        self.g = g0
        n = sc.n_agents
        self.n = n
        self._cond = threading.Condition()
        # per agent: the tick, seq, ξ, sources and receive time of its command (lockstep: this tick's; realtime:
        # its latest), under _cond
        self._cmds = CommandTable(n, sc.lie_group().dim)
        self._alive = set(range(n))
        self._alive_rev = 0  # bumped at every change of _alive (under _cond): _alive_ids is made once per change
        self._alive_ids_at: tuple[int, np.ndarray | None] = (-1, None)
        self._joined: set[int] = set()
        self.tick = 0
        self.checkpoint = checkpoint
        self.resumed = False
        if resume:
            if clock != "realtime":
                raise ValueError("--resume: only a realtime world can resume (a lockstep tick barrier cannot)")
            if checkpoint is None or not checkpoint.exists():
                raise ValueError(f"--resume: no checkpoint at {checkpoint}")
            with np.load(checkpoint) as z:
                self.tick, self.g, self._alive = int(z["tick"]), z["g"].copy(), {int(k) for k in z["alive"]}
            self.resumed = True
        self._last_checkpoint = 0.0
        self._stale_ticks = max(1, steps_ceil(sc.runtime.stale_after_s, sc.dt_s))
        self.schedule = build_schedule(sc)
        self.sensor = SensorModel(sc, self.schedule.union()) if sc.sensing.mode == "relative" else None
        self.frames = frame_offsets(sc)
        self._sensed_pairs = np.zeros((0, 2), dtype=np.int64)  # relative sensing: the tick's sensed pairs (k, j)
        self._blocks: set[tuple[int, int]] = set()  # before the session: liveliness callbacks start with it
        self._block_pubs: dict[tuple[int, int], tuple[str, Publisher]] = {}  # block → (key, publisher)
        super().__init__(sc, role="world", index=0, run_id=run_id, bus=bus, secret=secret)
        realtime = clock == "realtime"
        # Lockstep: a lost pose would stall the tick. Realtime: the next pose supersedes a dropped one.
        self._pose_congestion, self._express = ("drop" if realtime else "block"), realtime
        # The truth feed is what the recording is made of: it must not lose ticks.
        self._tick_pub = self.bus.publisher(self.keys.world_tick, congestion="block")
        # every process announces its block of agents with a token (a single agent is a block of one): the poses
        # go out as one message per block and tick, the commands come in the same way
        self._cmds_sub = self.bus.subscribe(self.keys.cmds("*"), self._on_cmds)
        self._act = self.law.actuation

    def _on_cmds(self, key: str, payload: bytes) -> None:
        """A block's commands: each entry is judged as that agent's own command."""
        rows = self.channels["cmds"].decode(payload, key=key)
        if rows is None or not len(rows.agents):
            return
        admitted = self._act.admits(rows.xi)
        if not admitted.all():
            self._reject_cmd(key, "outside actuation set C", int(np.count_nonzero(~admitted)))
        take = np.flatnonzero(admitted)
        agents, tick, seq = rows.agents[take], rows.tick, rows.seq
        with self._cond:
            if self.clock == "lockstep":
                if tick != self.tick:
                    self._reject_cmd(key, "not for the current tick", len(take))
                    return
                self._cond.notify_all()  # only lockstep's tick waits for commands
            else:
                if tick < self.tick - self._stale_ticks:
                    # computed from a pose long gone (an agent resuming from a stall works through its backlog)
                    self._reject_cmd(key, "computed from a stale pose", len(take))
                    return
                newer = seq > self._cmds.seq[agents]
                if not newer.all():
                    self.counters["commands out of order"] += int(np.count_nonzero(~newer))
                    take, agents = take[newer], agents[newer]
            # a later command of an agent for the tick replaces its row
            self._cmds.put(agents, rows.xi[take], rows.used_start[take], rows.used_count[take], rows.used,
                           tick=tick, seq=seq, at_s=time.monotonic())

    def _reject_cmd(self, key: str, reason: str, n: int = 1) -> None:
        if n:
            self.channels["cmds"].rejected[(key, reason)] += n

    def on_stop(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def on_block(self, block: tuple[int, int], alive: bool) -> None:
        with self._cond:
            (self._blocks.add if alive else self._blocks.discard)(block)

    def on_agents(self, joined: np.ndarray, left: np.ndarray) -> None:
        came, went = self.schedule.token_changes(joined, left)
        with self._cond:
            self._alive.update(came)
            self._joined.update(came)
            if self.tick < self.scenario.n_steps and not self.stopped.is_set():
                # while the run ticks: once the last tick is done, agents leave as the run stops
                self.counters["agents lost"] += len(self._alive.intersection(went))
            self._alive.difference_update(went)
            self._alive_rev += 1
            self._cond.notify_all()

    # -- one tick ----------------------------------------------------------------------------------
    def _alive_ids(self) -> np.ndarray:
        """Under _cond: the agents alive, increasing (shared: never written to)."""
        rev, ids = self._alive_ids_at
        if rev != self._alive_rev or ids is None:
            ids = _ids(self._alive)
            ids.flags.writeable = False
            self._alive_ids_at = (self._alive_rev, ids)
        return ids

    def _kill_scripted(self) -> None:
        """Under _cond: a scripted `kill` removes the agent at its tick, in the world as in every agent and the
        reference."""
        killed = self.schedule.killed_at(self.tick)
        if killed and not self._alive.isdisjoint(killed):
            self._alive -= killed
            self._alive_rev += 1

    def _publish_poses(self, alive: np.ndarray) -> None:
        """The tick's poses (or sensings) to each block, of its agents among `alive` (increasing ids)."""
        t_s = self.tick * self.scenario.dt_s
        with self._cond:
            blocks = sorted(self._blocks)
        served = 0
        sensed = None
        if self.sensor is not None:
            sensed = self.sensor.sense(self.g, self.tick, receivers=alive.astype(np.intp))
            self._sensed_pairs = sensed.edges[:, ::-1]  # (k, j), for the truth feed
        for lo, hi in blocks:
            ids = alive[np.searchsorted(alive, lo):np.searchsorted(alive, hi, side="right")].astype(np.intp)
            if not len(ids):
                continue
            served += len(ids)
            if (lo, hi) not in self._block_pubs:
                block = format_block(lo, hi)
                key = self.keys.sensed(block) if sensed is not None else self.keys.poses(block)
                self._block_pubs[(lo, hi)] = key, self.bus.publisher(
                    key, congestion=self._pose_congestion, express=self._express)
            key, pub = self._block_pubs[(lo, hi)]
            if sensed is not None:
                pub.put(self.channels["sensed"].encode(self._sensed_rows(sensed, ids, t_s), key=key))
                continue
            g = self.g[ids] if self.frames is None else self.frames[ids] @ self.g[ids]
            pub.put(self.channels["poses"].encode(PoseRows(self.tick, t_s, ids, g), key=key))
        if served < len(alive):  # an agent whose process announced no block: nobody to send its pose to
            self.counters["poses for agents in no block"] += len(alive) - served

    def _sensed_rows(self, sensed, ids: np.ndarray, t_s: float) -> SensedRows:
        """The sensings of receivers `ids` (increasing): the rows of `sensed` (by receiver) between theirs."""
        dst = sensed.edges[:, 1]
        start = np.searchsorted(dst, ids, side="left")
        stop = np.searchsorted(dst, ids, side="right")
        rows = np.concatenate([np.arange(a, b) for a, b in zip(start.tolist(), stop.tolist(), strict=True)])
        rows = rows.astype(np.intp)
        return SensedRows(self.tick, t_s, ids, stop - start, sensed.edges[rows, 0], sensed.lam[rows])

    def _advance(self, xi: np.ndarray, alive: np.ndarray, edges: np.ndarray) -> None:
        """Publish the tick's truth (`alive`: increasing ids; `edges`: (E, 2) (k, j), by k) and integrate it."""
        n = self.n
        tick = TruthRows(self.tick, self.tick * self.scenario.dt_s, self.g, xi, alive, edges, self._sensed_pairs)
        self._tick_pub.put(self.channels["tick"].encode(tick, key=self.keys.world_tick))
        # An agent that is gone does not move: its row keeps its last pose.
        moving = np.zeros(n, dtype=bool)
        moving[alive] = True
        self.g = world_step(self.group, self.g, xi, moving, dt_s=self.scenario.dt_s)
        self.tick += 1
        self._maybe_checkpoint(alive)

    def _maybe_checkpoint(self, alive: np.ndarray) -> None:
        """A few times a second, the state a restarted world resumes from (written atomically)."""
        now = time.monotonic()
        if self.checkpoint is None or now - self._last_checkpoint < _CHECKPOINT_EVERY_S:
            return
        self._last_checkpoint = now
        tmp = self.checkpoint.with_name(self.checkpoint.name + ".tmp.npz")
        np.savez(tmp, tick=self.tick, g=self.g, alive=alive.astype(np.int64))
        os.replace(tmp, self.checkpoint)

    def run_lockstep(self) -> None:
        sc = self.scenario
        stall = sc.runtime.stall_timeout_s
        while self.tick < sc.n_steps and not self.stopped.is_set():
            with self._cond:
                self._kill_scripted()
                alive = self._alive_ids()
            self._publish_poses(alive)
            with self._cond:
                ok = self._cond.wait_for(lambda: self._cmds.have[self._alive_ids()].all() or self.stopped.is_set(),
                                         timeout=stall)
                if self.stopped.is_set():
                    return
                if not ok:
                    ids = self._alive_ids()
                    missing = ids[~self._cmds.have[ids]]
                    self.counters["stalls"] += 1
                    self.event("stall", f"tick {self.tick}: no command from {agents_text(missing)} within {stall:g} s",
                               t_s=self.tick * sc.dt_s)
                    return
                ids = self._alive_ids()
                ids = ids[self._cmds.have[ids]]
                xi = np.zeros((self.n, self.group.dim))
                xi[ids] = self._cmds.xi[ids]
                edges = self._cmds.edges(ids)
                self._cmds.clear()
            self._advance(xi, ids, edges)
        self.event("done", f"{self.tick} ticks", t_s=self.tick * sc.dt_s)

    def run_realtime(self) -> None:
        sc = self.scenario
        period = sc.dt_s
        hold = sc.runtime.stale_after_s
        rest = np.broadcast_to(self._act.a, (self.n, self.group.dim))
        start = time.monotonic() - self.tick * period  # a resumed world keeps the run's tick pacing
        while self.tick < sc.n_steps and not self.stopped.is_set():
            with self._cond:
                self._kill_scripted()
                alive = self._alive_ids()
            self._publish_poses(alive)
            # The agents have the rest of the period to answer pose(t); their answers drive [t, t + 1), as in
            # lockstep, when they keep up.
            delay = start + (self.tick + 1) * period - time.monotonic()
            if delay > 0:
                if self.stopped.wait(delay):
                    # the stop came during the period: this tick is not taken. Agents leaving at the stop withdraw
                    # their tokens, and a tick that began after one of them went would record it as lost.
                    break
            else:
                self.counters["deadline misses"] += 1
                if delay < -_REBASE_AFTER_PERIODS * period:
                    # far behind (a starved host): pace from now on instead of bursting to catch up
                    start = time.monotonic() - (self.tick + 1) * period
                    self.counters["schedule re-based"] += 1
            ids = alive
            xi = np.array(rest, dtype=float)
            with self._cond:
                fresh = self._cmds.have[ids] & (time.monotonic() - self._cmds.at_s[ids] <= hold)
                self.counters["stale command ticks"] += int(np.count_nonzero(~fresh))
                ids = ids[fresh]
                xi[ids] = self._cmds.xi[ids]
                edges = self._cmds.edges(ids)  # the applied command carries j's information into this tick
            self._advance(xi, alive, edges)
        self.event("done", f"{self.tick} ticks", t_s=self.tick * sc.dt_s)

    def run(self) -> None:
        agents = range(self.n)  # every agent named by an agent token (one per process)
        if self.resumed:
            # the run is under way: no start signal will come, and agents that died meanwhile stay gone
            agents = range(0)
            self.started.set()
            self.event("resumed", f"from checkpoint tick {self.tick}", t_s=self.tick * self.scenario.dt_s)
        self.announce(peers=[self.keys.alive("coordinator")], agents=agents,
                      timeout_s=self.scenario.runtime.startup_timeout_s)
        self.started.wait()
        if not self.stopped.is_set():
            (self.run_realtime if self.clock == "realtime" else self.run_lockstep)()
        self.stopped.wait()
        self.report_counters({"ticks": self.tick})

    def close(self) -> None:
        self._cmds_sub.undeclare()
        super().close()


def run_world(sc: Scenario, *, run_id: str, bus: Bus, clock: str) -> int:
    with WorldProcess(sc, run_id=run_id, bus=bus, clock=clock) as world:
        world.run()
        return 1 if world.counters["stalls"] else 0
