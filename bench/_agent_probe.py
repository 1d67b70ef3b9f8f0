"""One realtime agent process against a driver, thread by thread: CPU µs per tick, without a swarm around it.

`python -m bench._agent_probe [--ticks 500] [--agent 3] [--scenario tc-biinvariant-so3-ring] [--n 20]` starts a
driver process (the seed peer) and one `AgentNode` process on real zenoh over loopback (multicast off, a free
port). The driver plays everyone else: it declares the tokens of the world, the coordinator and the agent's
neighbours, starts the run, and each tick (50 Hz) puts the agent's signed pose and its in-neighbours' signed
states of the tick, each `--state-offset-ms` after the one before; it hears the agent's commands. Between tick 50
and tick 50 + `--ticks` it reads the agent's threads from /proc/<pid>/task/*/schedstat and status (named as
bench/runtime.py names them) and prints each thread's CPU µs and voluntary context switches (wake-ups) per tick,
the agent's counters and the commands heard. With two processes instead of a swarm's N + 2 the figure moves less
with the host's load: a quick A/B of the agent's threading structure, not the benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

import numpy as np

_WARMUP_TICKS = 50


def _scenario(args):
    from bench.runtime import _scenario as scenario

    return scenario(args.scenario, n_agents=args.n, duration_s=3600.0)


def _agent(args) -> int:
    from agent import AgentNode
    from swarm.transport import ZenohBus, ZenohOptions

    sc = _scenario(args)
    bus = ZenohBus.open(ZenohOptions(mode="peer", connect=[args.endpoint], listen=["tcp/127.0.0.1:0"]))
    with AgentNode(sc, ids=range(args.agent, args.agent + 1), run_id=args.run_id, bus=bus, clock="realtime",
                   single=True) as node:
        if args.profile:  # the control loop's thread under cProfile: where its Python goes, by function
            import cProfile

            cProfile.runctx("node.run()", globals(), {"node": node}, args.profile)
        else:
            node.run()
        print(json.dumps({k: v for k, v in node.counters.items()}), flush=True)
    return 0


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of a process's threads by name (bench/runtime.py's names), from schedstat (ns, not clock ticks)."""
    import re

    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            ns = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except OSError:
            continue
        name = "main" if tid == str(pid) else re.sub(r"-+", "-", re.sub(r"\d+", "", comm)).strip("-") or comm
        out[name] = out.get(name, 0.0) + ns / 1e9
        switches = int(status.split("voluntary_ctxt_switches:")[1].split()[0])
        out[f"{name} wake-ups"] = out.get(f"{name} wake-ups", 0.0) + switches
    return out


def _driver(args) -> int:
    from swarm.node import publish_control
    from swarm.scenario import Scenario
    from swarm.transport import ZenohBus, ZenohOptions
    from swarm.wire import PoseRows, StateRows
    from topology import build_schedule

    sc: Scenario = _scenario(args)
    k = args.agent
    edges = {(int(j), int(kk)) for j, kk in build_schedule(sc).union()}
    sources = sorted(j for j, kk in edges if kk == k)
    sinks = sorted(kk for j, kk in edges if j == k)
    bus = ZenohBus.open(ZenohOptions(mode="peer", listen=[args.endpoint]))

    from swarm.node import Node

    node = Node(sc, role="coordinator", index=0, run_id=args.run_id, bus=bus)
    keys, ch = node.keys, node.channels
    neighbours = sorted(set(sources) | set(sinks))
    tokens = [bus.token(keys.alive("block", f"{j}-{j}")) for j in neighbours]
    tokens += [bus.token(keys.alive("agent", j)) for j in neighbours]
    tokens += [bus.token(keys.alive("world")), bus.token(keys.alive("coordinator"))]
    cmds = [0]
    lock = threading.Lock()

    def on_cmd(key: str, payload: bytes) -> None:
        if ch["cmds"].decode(payload, key=key) is not None:
            with lock:
                cmds[0] += 1

    bus.subscribe(keys.cmds(f"{k}-{k}"), on_cmd)
    pose_key = keys.poses(f"{k}-{k}")
    pose_pub = bus.publisher(pose_key, congestion="drop", express=True)
    state_pubs = {j: (keys.states(f"{j}-{j}"), bus.publisher(keys.states(f"{j}-{j}"), congestion="block",
                                                               express=True)) for j in sources}
    node.wait_peers([keys.alive("block-ready", f"{k}-{k}")], timeout_s=60.0)
    publish_control(node, "start")
    G, law = sc.lie_group(), node.law
    rng = np.random.default_rng(20261218)
    print(f"probe seed 20261218, agent {k}, in-neighbours {sources}", file=sys.stderr)
    g = {j: np.asarray(G.exp(0.3 * rng.standard_normal(G.dim))) for j in [k, *sources]}
    aux = {j: 0.1 * rng.standard_normal(law.aux_dim) for j in sources}
    period = sc.dt_s
    t0 = time.monotonic()
    cpu0 = cpu1 = None
    t_a = t_b = 0.0
    for tick in range(_WARMUP_TICKS + args.ticks + 10):
        delay = t0 + tick * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if tick == _WARMUP_TICKS:
            cpu0, t_a = _thread_cpu_s(args.agent_pid), time.monotonic()
        if tick == _WARMUP_TICKS + args.ticks:
            cpu1, t_b = _thread_cpu_s(args.agent_pid), time.monotonic()
        t_s = tick * period
        pose_pub.put(ch["poses"].encode(PoseRows(tick, t_s, np.array([k]), g[k][None]), key=pose_key))
        for j in sources:  # each in-neighbour's state `--state-offset-ms` after the one before
            if args.state_offset_ms > 0:
                time.sleep(args.state_offset_ms / 1e3)
            key, pub = state_pubs[j]
            rows = StateRows(tick, t_s, time.time_ns(), np.array([j]), np.array([tick], dtype=np.int64),
                             g[j][None], aux[j][None], np.zeros((1, G.dim)))
            pub.put(ch["states"].encode(rows, key=key))
    publish_control(node, "stop")
    ticks_hz = args.ticks / (t_b - t_a)
    per_tick = {name: round(1e6 * (cpu1[name] - cpu0.get(name, 0.0)) / args.ticks, 1) for name in cpu1
                if not name.endswith("wake-ups")}
    per_tick["all threads"] = round(sum(per_tick.values()), 1)
    # voluntary context switches: how often each thread went to sleep and was woken
    wakes = {name.split()[0]: round((cpu1[name] - cpu0.get(name, 0.0)) / args.ticks, 2) for name in cpu1
             if name.endswith("wake-ups") and cpu1[name] > cpu0.get(name, 0.0)}
    print(json.dumps({"cpu_us_per_tick": per_tick, "wake_ups_per_tick": wakes, "ticks_per_s": round(ticks_hz, 2),
                      "commands": cmds[0], "load": os.getloadavg()}), flush=True)
    time.sleep(1.0)  # the agent's last counters event before this seed peer goes
    for tok in tokens:
        tok.undeclare()
    node.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", nargs="?", default="probe", choices=["probe", "agent", "driver"])
    p.add_argument("--scenario", default="tc-biinvariant-so3-ring")
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--agent", type=int, default=3)
    p.add_argument("--ticks", type=int, default=500)
    p.add_argument("--state-offset-ms", type=float, default=2.0)
    p.add_argument("--run-id", default="probe")
    p.add_argument("--endpoint")
    p.add_argument("--agent-pid", type=int)
    p.add_argument("--profile", help="write a cProfile of the agent's control loop to this file")
    args = p.parse_args(argv)
    if args.role == "agent":
        return _agent(args)
    if args.role == "driver":
        return _driver(args)
    from swarm.transport import free_tcp_endpoint
    from swarm.wire import new_secret

    env = {**os.environ, "LIESWARM_SECRET": new_secret(), "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    endpoint = free_tcp_endpoint()
    common = ["--scenario", args.scenario, "--n", str(args.n), "--agent", str(args.agent), "--ticks", str(args.ticks),
              "--state-offset-ms", str(args.state_offset_ms), "--run-id", f"probe-{os.getpid()}",
              "--endpoint", endpoint]
    me = [sys.executable, "-m", "bench._agent_probe"]
    profile = ["--profile", args.profile] if args.profile else []
    agent = subprocess.Popen([*me, "agent", *common, *profile], env=env, stdout=subprocess.PIPE, text=True)
    driver = subprocess.run([*me, "driver", *common, "--agent-pid", str(agent.pid)], env=env, stdout=subprocess.PIPE,
                            text=True, timeout=600)
    out, _ = agent.communicate(timeout=60)
    print(driver.stdout.strip())
    print(out.strip())
    return driver.returncode or agent.returncode


if __name__ == "__main__":
    sys.exit(main())
