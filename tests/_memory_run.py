"""A run of the world and agent nodes inside this process, on a `swarm.bus.MemoryNetwork` (threads, no
processes, no zenoh), with a minimal coordinator stand-in: announce, wait for every ready token, publish start,
collect the world's ticks, publish stop. For node logic; the real runtime's tests run processes over zenoh."""

from __future__ import annotations

import threading

import numpy as np

from agent import AgentNode
from sim_world import WorldProcess
from swarm._node import Node, publish_control
from swarm.bus import MemoryNetwork
from swarm.scenario import Scenario


def blocks_of(n_agents: int, sizes: list[int]) -> list[range]:
    """Consecutive blocks of the given sizes, covering 0..n_agents-1."""
    out, lo = [], 0
    for size in sizes:
        out.append(range(lo, lo + size))
        lo += size
    assert lo == n_agents, (sizes, n_agents)
    return out


def run_in_memory(sc: Scenario, *, blocks: list[range], clock: str = "lockstep", run_id: str = "mem",
                  timeout_s: float = 60.0) -> dict:
    """Run `sc` with one agent node per block (a block of one is a single agent, `swarm agent --id K`). Returns
    {"g", "xi", "adjacency", "alive"} per tick as the world published them (WorldTick), "counters" (the `counters`
    events by source) and "errors" (what any bus callback raised)."""
    net = MemoryNetwork()
    world = WorldProcess(sc, run_id=run_id, bus=net.open("world"), clock=clock)
    agents = [AgentNode(sc, ids=ids, run_id=run_id, bus=net.open(f"agents-{ids.start}"), clock=clock,
                        single=len(ids) == 1) for ids in blocks]
    coord = Node(sc, role="coordinator", index=0, run_id=run_id, bus=net.open("coordinator"))
    n, T, d = sc.n_agents, sc.n_steps, sc.lie_group().matrix_dim
    got = {"g": np.full((T, n, d, d), np.nan), "xi": np.full((T, n, sc.lie_group().dim), np.nan),
           "adjacency": np.zeros((T, n, n), dtype=np.uint8), "alive": np.zeros((T, n), dtype=bool), "counters": {}}
    ticks, done, lock = [0], threading.Event(), threading.Condition()

    def on_tick(key: str, payload: bytes) -> None:
        msg = coord.channels["tick"].decode(payload, key=key)
        if msg is None or msg.tick >= T:
            return
        with lock:
            got["g"][msg.tick] = np.asarray(msg.g).reshape(n, d, d)
            got["xi"][msg.tick] = np.asarray(msg.xi).reshape(n, -1)
            got["alive"][msg.tick, list(msg.alive)] = True
            e = np.asarray(msg.edges, dtype=np.intp).reshape(-1, 2)
            got["adjacency"][msg.tick, e[:, 0], e[:, 1]] = 1
            ticks[0] += 1

    def on_event(key: str, payload: bytes) -> None:
        import json

        msg = coord.channels["event"].decode(payload, key=key)
        if msg is None:
            return
        if msg.kind == "counters":
            with lock:
                body = json.loads(msg.text)
                got["counters"] |= body.pop("per_agent", {})  # a host's event carries its agents' reports
                got["counters"][msg.source] = body
                lock.notify_all()
        if msg.kind in ("done", "stall"):
            got.setdefault("end", f"{msg.source}: {msg.kind}: {msg.text}")
            done.set()

    subs = [coord.bus.subscribe(coord.keys.world_tick, on_tick), coord.bus.subscribe(coord.keys.events, on_event)]
    nodes = [world, *agents]
    threads = [threading.Thread(target=node.run, name=node.name, daemon=True) for node in nodes]
    try:
        coord.announce(peers=[], timeout_s=1.0)
        for t in threads:
            t.start()
        blocks = sorted({node.block for node in agents})
        ready = [coord.keys.alive("world-ready")] + [coord.keys.alive("block-ready", b) for b in blocks]
        coord._watcher.wait_alive(ready, timeout=timeout_s)
        publish_control(coord, "start")
        assert done.wait(timeout_s), "the run did not end"
        expected = {"world"} | {node.name for node in agents}
        publish_control(coord, "stop")
        for t in threads:
            t.join(timeout_s)
        assert not any(t.is_alive() for t in threads), "a node did not stop"
        with lock:  # the counters events are on their way through the callback thread
            lock.wait_for(lambda: expected <= set(got["counters"]), timeout=timeout_s)
    finally:
        for s in subs:
            s.undeclare()
        for node in nodes:
            node.close()
        coord.close()
    got["errors"] = [e for bus in [node.bus for node in nodes] + [coord.bus] for e in bus.errors]
    got["ticks"] = ticks[0]
    return got
