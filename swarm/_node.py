"""What every process of a run shares: its bus (swarm.bus: zenoh in a process, memory in a test), the run's keys
and decoders, the control channel, the event log and the start/stop handshake. A thin shell: the maths never
sees any of it, and it never sees zenoh."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from swarm._bus import Bus
from swarm._channels import Channel, channels_for
from swarm._keys import Keys, parse_block
from swarm._liveness import AgentTokens
from swarm._scenario import Scenario
from swarm._secret import run_secret
from swarm._text import alive_text
from swarm._trajectory import unique_ints
from swarm._wire import SCHEMA_VERSION, Control, Event

__all__ = ["Node", "publish_control", "wall_ns"]

_STOP_CHECK_S = 0.5  # a start-up wait looks at the stop this often


def wall_ns() -> int:
    return time.time_ns()


class Node:
    """One participant of a run (world, agent k or coordinator).

    Handshake: declare every subscriber, then the `alive` token; wait until the peers this process talks to
    are visible (their declarations precede their tokens on the same link, so once a token is seen, their
    subscribers are known and nothing published to them is lost); then declare the `ready` token. The
    coordinator starts the run once every `ready` token is up.
    """

    def __init__(self, sc: Scenario, *, role: str, index: int, run_id: str, bus: Bus,
                 secret: bytes | str | None = "env") -> None:
        self.scenario = sc
        self.role, self.index = role, index
        self.name = f"{role}/{index}" if role == "agent" else role
        self.keys = Keys(run_id)
        self.law = sc.build_law()
        self.group = sc.lie_group()
        self.secret = run_secret() if secret == "env" else secret
        self.channels: dict[str, Channel] = channels_for(self.group, n_agents=sc.n_agents,
                                                         aux_dim=self.law.aux_dim, secret=self.secret,
                                                         n_steps=sc.n_steps,
                                                         relative=sc.sensing.mode == "relative")
        self.counters: Counter = Counter()
        self.started = threading.Event()
        self.stopped = threading.Event()
        self.start_arg: dict = {}
        # what start-up waits for (said in the log if the run is stopped before it starts); a callable: it is asked
        # then, so it names what is still missing
        self.waiting_for: Callable[[], str] = lambda: "connecting"
        self.bus = bus  # the node's own from here: closed with it
        self._tokens: list = []
        # the agents alive, from the agent tokens (one per process: swarm/_liveness.py); `_alive_cond` wakes the
        # waits on them
        self.agents_alive = AgentTokens(self.keys.alive("agent", ""), sc.n_agents)
        self._alive_cond = threading.Condition()
        self._block_prefix = self.keys.alive("block", "")
        self._events = bus.publisher(self.keys.events, congestion="block")
        self._control_sub = bus.subscribe(self.keys.control("run"), self._on_control)
        self._watcher = bus.watch(self.keys.alive_all(), on_change=self._on_liveliness)

    # -- control ------------------------------------------------------------------------------------
    def _on_control(self, key: str, payload: bytes) -> None:
        msg = self.channels["control"].decode(payload, key=key)
        if msg is None:
            return
        if msg.command == "start":
            try:
                arg = json.loads(msg.arg) if msg.arg else {}
            except ValueError:
                arg = None
            if not isinstance(arg, dict):  # signed but not a JSON object: counted like any rejected message
                self.channels["control"].rejected[(key, "start argument not a JSON object")] += 1
                return
            self.start_arg = arg
            self.started.set()
        elif msg.command == "stop":
            self.stop()

    def stop(self) -> None:
        """Idempotent; safe from any thread (bus callbacks, signal handlers)."""
        self.stopped.set()
        self.started.set()  # release anyone still waiting for a start that will not come
        self.on_stop()

    def on_stop(self) -> None:
        """Subclass hook: wake whatever the process waits on."""

    def _on_liveliness(self, key: str, alive: bool) -> None:
        if not alive and key == self.keys.alive("coordinator"):
            # Without the coordinator nobody records or stops the run: stop instead of running on.
            self.stop()
        moved = self.agents_alive.update(key, alive)
        if moved is not None and (len(moved[0]) or len(moved[1])):
            self.on_agents(*moved)
        with self._alive_cond:
            self._alive_cond.notify_all()
        if key.startswith(self._block_prefix):
            block = parse_block(key[len(self._block_prefix):])
            if block is not None and block[1] < self.scenario.n_agents:
                self.on_block(block, alive)
        self.on_liveliness(key, alive)

    def on_liveliness(self, key: str, alive: bool) -> None:
        """Subclass hook; runs on the bus's callback thread."""

    def on_block(self, block: tuple[int, int], alive: bool) -> None:
        """Subclass hook: the `ready` token of agents block[0]..block[1] (`alive/block/LO-HI`, within the run's
        agents) came or went. Runs on the bus's callback thread."""

    def on_agents(self, joined: np.ndarray, left: np.ndarray) -> None:
        """Subclass hook: the agents whose tokens came (`joined`) and went (`left`) by one token change (sorted
        ids; a hosted block's agents come and go together). Runs on the bus's callback thread."""

    # -- handshake ------------------------------------------------------------------------------------
    def announce(self, *, peers: list[str], timeout_s: float, agents=()) -> None:
        self._tokens.append(self.bus.token(self.keys.alive(self.role, self.index)))
        self.wait_peers(peers, timeout_s=timeout_s, agents=agents)
        self._tokens.append(self.bus.token(self.keys.alive(f"{self.role}-ready", self.index)))
        self.waiting_for = lambda: "ready: waiting for the start signal"

    def missing_peers(self, peers: list[str], agents=()) -> str:
        """The peers' keys not alive and the `agents` no agent token names, in a line."""
        gone = self.agents_alive.missing(agents) if len(agents) else np.zeros(0, dtype=np.int64)
        return alive_text((set(peers) - self.alive_keys()) | {self.agent_key(int(k)) for k in gone})

    def wait_peers(self, peers: list[str], *, timeout_s: float, agents=()) -> None:
        """Wait for the peers' liveliness tokens and for agent tokens naming every one of `agents`, saying so in
        `waiting_for` while it lasts."""
        self.waiting_for = lambda: f"waiting for the liveliness tokens of {self.missing_peers(peers, agents)}"
        wanted = set(peers)
        ids = unique_ints(np.asarray(list(agents), dtype=np.int64))

        def up() -> bool:
            if self.stopped.is_set():
                return True
            return wanted <= self._watcher.alive() and not len(self.agents_alive.missing(ids))

        deadline = time.monotonic() + timeout_s
        with self._alive_cond:  # woken by every token change; in slices, so that a stop ends the wait too
            while not up():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"not alive after {timeout_s:.1f}s: {self.missing_peers(peers, ids)}")
                self._alive_cond.wait(min(_STOP_CHECK_S, remaining))

    def startup_text(self) -> str:
        """One line: how far start-up got (`waiting_for`), for a process stopped before the run started."""
        try:
            return self.waiting_for()
        except Exception as exc:  # what is said must never be what breaks the stop
            return f"start-up state unknown ({exc!r})"

    def leave(self) -> None:
        """Withdraw the liveliness tokens: to everyone else this process is gone."""
        for tok in self._tokens:
            tok.undeclare()
        self._tokens.clear()

    def alive_keys(self) -> frozenset[str]:
        return self._watcher.alive()

    def agent_key(self, k: int) -> str:
        """The liveliness key of a single agent K (`--id K`); a hosted block's token names its agents as `LO-HI`."""
        return self.keys.alive("agent", k)

    # -- events ---------------------------------------------------------------------------------------
    def event(self, kind: str, text: str, *, t_s: float = 0.0, source: str | None = None) -> None:
        """`source`: a process hosting many agents speaks for each of them as `agent/K`."""
        msg = Event(v=SCHEMA_VERSION, source=source or self.name, kind=kind, t_s=t_s, text=text)
        self._events.put(self.channels["event"].encode(msg, key=self.keys.events))

    def report_counters(self, extra: dict | None = None) -> None:
        rejected = {f"{key} [{reason}]": n for ch in self.channels.values() for (key, reason), n in ch.rejected.items()}
        body = {"counters": dict(self.counters), "rejected": rejected, **(extra or {})}
        self.event("counters", json.dumps(body))

    def close(self) -> None:
        self.leave()
        self._watcher.close()
        self.bus.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def publish_control(node: Node, command: str, arg: str = "") -> None:
    key = node.keys.control("run")
    msg = Control(v=SCHEMA_VERSION, command=command, t_wall_ns=wall_ns(), arg=arg)
    node.bus.put(key, node.channels["control"].encode(msg, key=key))
