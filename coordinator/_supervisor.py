"""The supervisor: the children of one run, from their start to their exit codes, as a `with` block.

It starts the plan's children through a launcher (coordinator/_launch.py: processes, or threads on a memory bus),
waits for every `ready` liveliness token, starts the run, watches it to its end (the status line; a realtime world
that died is restarted from its checkpoint), and stops everything: the control `stop`, a grace period for each
process's counters and exit, then terminate, then kill; a process whose counters did not come within their grace
(stopped, hung) is terminated at once. Its waits are on one condition, woken by token changes,
events, children's exits and an interrupt; the run loop itself refreshes the status line every 0.1 s.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import numpy as np

from coordinator._collector import Collector
from coordinator._launch import Launcher
from coordinator._plan import RunPlan
from coordinator._spill import trim_heap
from coordinator._status import Status, bar, status_line
from swarm.node import Node, publish_control
from swarm.text import agents_text
from swarm.wire import parse_block

__all__ = ["MAX_WORLD_RESTARTS", "Interrupt", "Supervisor", "ready_agents"]

MAX_WORLD_RESTARTS = 3
_COUNTERS_GRACE_S = 5.0  # for every process's counters after the stop
_EXITED_GRACE_S = 0.5  # once every child has exited: what they sent last may still be on its way
_STOP_GRACE_S = 10.0  # for each child to exit by itself after the stop
_TERM_GRACE_S = 3.0  # after SIGTERM, before SIGKILL
_OLD_TOKEN_GRACE_S = 2.0  # for a dead world's token to go before its successor starts (the DELETE takes ms)
# Between the last `ready` token and the start, over zenoh: the last process to declare ready is often still taking
# in the links gossip dials to it (their declarations, on a loaded host for a few hundred ms); started at once, it
# heard the start and its first poses late and lost its first realtime ticks (tests/test_faults.py, the fail/heal
# window test: 3 runs in 8 on a loaded 2-core host, none with this grace). The memory bus has no mesh to form.
_ZENOH_START_GRACE_S = 0.05


def ready_agents(alive, *, keys, n_agents: int) -> np.ndarray:
    """(N,) bool: the agents of the blocks whose `block-ready` token is among the `alive` keys (any split into
    blocks: the processes of an --external run are not known in advance)."""
    out = np.zeros(n_agents, dtype=bool)
    prefix = keys.alive("block-ready", "")
    for key in alive:
        if key.startswith(prefix):
            block = parse_block(key[len(prefix):])
            if block is not None and block[1] < n_agents:
                out[block[0]:block[1] + 1] = True
    return out


class Interrupt:
    """Ctrl-C or SIGTERM for the run: `set` from a signal handler; it wakes whatever the supervisor waits on."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._wakers: list[Callable[[], None]] = []

    def set(self) -> None:
        self._event.set()
        for wake in list(self._wakers):
            # a handler runs between two bytecodes of the thread it interrupts: it must not take that thread's locks
            threading.Thread(target=wake, daemon=True).start()

    def is_set(self) -> bool:
        return self._event.is_set()

    def on_set(self, wake: Callable[[], None]) -> None:
        self._wakers.append(wake)


class Supervisor:
    def __init__(self, plan: RunPlan, launcher: Launcher, *, node: Node, collector: Collector, status: Status,
                 interrupt: Interrupt) -> None:
        self.plan, self.launcher, self.node, self.collector = plan, launcher, node, collector
        self.status, self.interrupt = status, interrupt
        self.codes: dict[str, int] = {}
        self.stop_failure = ""  # the stop itself could not be sent
        self.restarts = 0
        self._stopped = False
        self._cond = threading.Condition()
        launcher.on_exit = lambda _name: self.wake()
        interrupt.on_set(self.wake)
        keys = node.keys
        self._watcher = node.bus.watch(keys.alive_all(), on_change=lambda _key, _alive: self.wake())
        # after the collector's own subscription: on one bus, it has taken each event in before this wakes anyone
        self._events = node.bus.subscribe(keys.events, lambda _key, _payload: self.wake())

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    # -- start ------------------------------------------------------------------------------------------
    def spawn(self) -> None:
        if self.plan.spawn:  # --external: the world and the agents were started elsewhere
            for child in self.plan.children:
                self.launcher.start(child)

    def wait_ready(self) -> None:
        """Until every `ready` token is up; RuntimeError when a child exits first or the start-up timeout passes,
        KeyboardInterrupt on an interrupt."""
        sc, keys = self.plan.scenario, self.node.keys
        world_ready = keys.alive("world-ready")
        timeout_s = sc.runtime.startup_timeout_s
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                up = self._watcher.alive()
                agents = ready_agents(up, keys=keys, n_agents=sc.n_agents)
                n_up, total = int(agents.sum()) + (world_ready in up), sc.n_agents + 1
                self.status.update(f"starting {bar(n_up, total)} {n_up}/{total} ready (the world and the agents)")
                if n_up == total:
                    break
                dead = {name: code for name in self.launcher.names()
                        if (code := self.launcher.exit_code(name)) is not None}
                if dead:
                    raise RuntimeError(f"process(es) exited during start-up: {dead}{self.launcher.logs_hint}")
                if self.interrupt.is_set():
                    raise KeyboardInterrupt
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    missing = (["the world"] if world_ready not in up else []) + (
                        [agents_text(np.flatnonzero(~agents), sc.n_agents)] if not agents.all() else [])
                    raise RuntimeError(f"not ready after {timeout_s:g} s: {', '.join(missing)} "
                                       f"(no readiness token){self.launcher.logs_hint}")
                self._cond.wait(remaining)
        self.status.update("", force=True)

    def start(self) -> None:
        sc, plan = self.plan.scenario, self.plan
        if plan.network == "zenoh":
            with self._cond:  # an interrupt cuts it short
                self._cond.wait_for(self.interrupt.is_set, timeout=_ZENOH_START_GRACE_S)
        self.collector.t0 = time.monotonic()
        publish_control(self.node, "start", json.dumps({"clock": plan.clock}))
        how = f"zenoh {plan.topology.zenoh_topology}" if plan.network == "zenoh" else "in-process memory bus"
        self.collector.record("coordinator", "start", f"{sc.n_agents} agents, clock {plan.clock}, {how}", t_s=0.0)

    # -- the run ----------------------------------------------------------------------------------------
    def supervise(self) -> str:
        """Watch the run to its end; returns why it failed, or ""."""
        sc, col, node = self.plan.scenario, self.collector, self.node
        failure = ""
        last_msgs, last_t = 0, time.monotonic()
        last_trim = last_t
        rate = 0.0
        while not col.done.is_set():
            if col.failed.is_set():
                failure = col.failure
                break
            if self.interrupt.is_set():
                failure = "interrupted"
                break
            failure = self._mind_the_world()
            if failure:
                break
            now = time.monotonic()
            if now - last_t > 0.5:
                rate = (col.n_messages - last_msgs) / (now - last_t)
                last_msgs, last_t = col.n_messages, now
                col.release_settled()
                if now - last_trim > 10.0:
                    trim_heap()
                    last_trim = now
            self.status.update(lambda rate=rate: status_line(sc, col, node, rate))  # made only when shown
            col.done.wait(0.1)
        # the end (100 % when it completed), at the run's mean rate: a run shorter than a rate window has no other
        if col.done.is_set() and not failure:
            col.wait_all_ticks(timeout_s=2.0)
        mean_rate = col.n_messages / max(time.monotonic() - col.t0, 1e-9)
        self.status.update(status_line(sc, col, node, mean_rate), force=True)
        self.status.finish()
        return failure

    def _mind_the_world(self) -> str:
        """Realtime: a world that died is restarted from its last checkpoint (the agents held their commands
        meanwhile: no pose, no command). Lockstep cannot resume a tick barrier: the run fails."""
        plan, col, launcher = self.plan, self.collector, self.launcher
        world_code = launcher.exit_code("world") if plan.spawn else None
        if not (col.world_lost.is_set() or world_code is not None):
            return ""
        checkpoint = plan.layout.checkpoint if plan.layout is not None else None
        if (plan.clock != "realtime" or not plan.spawn or self.restarts >= MAX_WORLD_RESTARTS
                or checkpoint is None or not checkpoint.exists()):
            return (f"the world exited with code {world_code}" if world_code is not None
                    else "the world process is gone")
        if world_code is None:
            launcher.kill("world")
            launcher.wait("world", None)
        if col.world_alive:
            # its exit came first and its token's DELETE is still on the way: heard after the restart, it would
            # read as the restarted world lost (and restart it again)
            col.world_lost.wait(_OLD_TOKEN_GRACE_S)
        self.restarts += 1
        col.world_lost.clear()
        launcher.start(plan.child("world"), resume=True)
        col.record("coordinator", "restart", f"world restarted from its checkpoint ({self.restarts})",
                   t_s=col.latest_t())
        return ""

    # -- stop -------------------------------------------------------------------------------------------
    def stop(self) -> dict[str, int]:
        """The control `stop`; each process's counters (a grace period); then each child's exit, by itself, on
        SIGTERM, or on SIGKILL. Returns the exit codes (also in `codes`); idempotent."""
        if self._stopped:
            return self.codes
        self._stopped = True
        node, col = self.node, self.collector
        node.stopped.set()
        try:
            publish_control(node, "stop")
        except Exception as exc:  # the session itself may be what failed; the processes are still ours to end
            self.stop_failure = f"could not publish stop: {exc}"
        expected = {"world"} | {f"agent/{k}" for k in range(self.plan.scenario.n_agents) if k not in col.lost}
        names = self.launcher.names()
        self._wait_for_counters(expected, names)
        self.codes = self._stop_children(names, silent=self._silent(names))
        self._events.undeclare()
        self._watcher.close()
        return self.codes

    def _wait_for_counters(self, expected: set[str], names: list[str]) -> None:
        deadline = time.monotonic() + _COUNTERS_GRACE_S
        exited_at = None
        with self._cond:
            while True:
                with self.collector.lock:
                    if expected <= set(self.collector.counters):
                        return
                if exited_at is None and names and all(self.launcher.exit_code(n) is not None for n in names):
                    exited_at = time.monotonic()
                    deadline = min(deadline, exited_at + _EXITED_GRACE_S)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._cond.wait(remaining)

    def _silent(self, names: list[str]) -> set[str]:
        """The children still running whose counters did not come within the grace: stopped or hung (SIGSTOP, a
        wedged interpreter), they are not waited for to exit by themselves."""
        col = self.collector
        with col.lock:
            heard = set(col.counters)
        out = set()
        for name in names:
            child = self.plan.child(name)
            # what `stop` waited for from it: a lost agent's counters are not expected
            sources = {"world"} if child.role == "world" else {f"agent/{k}" for k in child.ids if k not in col.lost}
            if self.launcher.exit_code(name) is None and sources and not sources <= heard:
                out.add(name)
        return out

    def _stop_children(self, names: list[str], *, silent: set[str] = frozenset()) -> dict[str, int]:
        launcher = self.launcher
        for name in silent:
            launcher.terminate(name)
        deadline = time.monotonic() + _STOP_GRACE_S
        for name in names:
            launcher.wait(name, max(0.0, deadline - time.monotonic()))
        for name in names:
            if launcher.exit_code(name) is None:
                launcher.terminate(name)
        for name in names:
            if launcher.wait(name, _TERM_GRACE_S) is None:
                launcher.kill(name)
                launcher.wait(name, None)
        return {name: launcher.exit_code(name) for name in names}
