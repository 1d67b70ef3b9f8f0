"""Bare zenoh publish/subscribe with the message pattern of a realtime lieswarm run, and nothing else.

`python bench/_zenoh_baseline.py recorder SCENARIO.toml --run-id ID --out DIR` plays the coordinator's part
(the seed endpoint; subscribes to every state, every command and the world tick, and decodes them: lieswarm's
coordinator hears each agent's command too, for the delivered graph), spawns one `world`
and N `agent` processes of this same script in its own process group, starts them together once every
one is ready and stops them when the world has run the scenario's ticks. Per tick, as in lieswarm:

* the world publishes one `Poses` per agent (a block of one, on its block key; drop, express) and one batched
  `WorldTick` (block);
* each agent publishes one `States` (drop, express) to its out-neighbours' subscriptions (the scenario's
  graph, by the same `topology.build_schedule`) and one `Cmds` to the world (block, express), rows as arrays in
  bytes as lieswarm's;
* message sizes are those of the scenario's group and law (d·d pose, n-vector velocity, m auxiliary);
* the zenoh topology is the same: peers meshed by gossip from one seed endpoint, multicast scouting off.

There is no law, no integration and no validation beyond msgspec's typed decode: this is the floor of what
the transport and the serialisation cost. Each process writes `DIR/<name>.json` with its counters.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path[0] = str(Path(__file__).resolve().parent.parent)  # the project, not bench/

import msgspec
import numpy as np
import zenoh

from swarm.scenario import Scenario, load_scenario
from swarm.transport import LivelinessWatcher, ZenohOptions, declare_publisher, declare_token, open_session
from swarm.wire import SCHEMA_VERSION, AnyMsg, Cmds, Control, Keys, Poses, States, WorldTick
from topology import build_schedule

V = SCHEMA_VERSION  # every message below is of the current schema unless a test says otherwise

_LATENCY_SAMPLES = 4000


class _Proc:
    def __init__(self, sc: Scenario, *, role: str, index: int, run_id: str, opts: ZenohOptions) -> None:
        self.sc, self.role, self.index = sc, role, index
        self.keys = Keys(run_id)
        G = sc.lie_group()
        self.d, self.n_alg, self.m = G.matrix_dim, G.dim, sc.build_law().aux_dim
        union = build_schedule(sc).union()
        self.edges = sorted({(int(j), int(k)) for j, k in union})
        self.decoder = msgspec.msgpack.Decoder(AnyMsg)
        self.encoder = msgspec.msgpack.Encoder()
        self.cond = threading.Condition()
        self.started = threading.Event()
        self.stopped = threading.Event()
        self.counters: dict[str, int] = {}
        self.session = open_session(opts)
        self._tokens: list = []
        self._subs = [self.session.declare_subscriber(self.keys.control("run"), self._on_control)]
        self._watcher = LivelinessWatcher(self.session, self.keys.alive_all())

    def count(self, what: str, n: int = 1) -> None:
        self.counters[what] = self.counters.get(what, 0) + n

    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = self.decoder.decode(sample.payload.to_bytes())
        if isinstance(msg, Control):
            if msg.command == "start":
                self.started.set()
            elif msg.command in ("stop", "done"):
                self.on_control(msg.command)

    def on_control(self, command: str) -> None:
        if command == "stop":
            self.stopped.set()
            self.started.set()
            with self.cond:
                self.cond.notify_all()

    def control(self, command: str) -> None:
        msg = Control(v=V, command=command, t_wall_ns=time.time_ns())
        self.session.put(self.keys.control("run"), self.encoder.encode(msg),
                         congestion_control=zenoh.CongestionControl.BLOCK)

    def announce(self, peers: list[str], timeout_s: float) -> None:
        """Subscribers first, then `alive`; once the peers' tokens are seen, `ready` (lieswarm's handshake)."""
        self._tokens.append(declare_token(self.session, self.keys.alive(self.role, self.index)))
        self._watcher.wait_alive(peers, timeout=timeout_s)
        self._tokens.append(declare_token(self.session, self.keys.alive(f"{self.role}-ready", self.index)))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for t in self._tokens:
            t.undeclare()
        self._watcher.close()
        self.session.close()


class _World(_Proc):
    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        n = self.sc.n_agents
        self._latest: dict[int, tuple[Cmds, float]] = {}
        self._pose_pubs = [declare_publisher(self.session, self.keys.poses(f"{k}-{k}"), congestion="drop",
                                             express=True) for k in range(n)]
        self._tick_pub = declare_publisher(self.session, self.keys.world_tick, congestion="block")
        self._subs.append(self.session.declare_subscriber(self.keys.cmds("*"), self._on_cmd))
        d2 = self.d * self.d
        eye = tuple(1.0 if i % (self.d + 1) == 0 else 0.0 for i in range(d2))
        self.g = [tuple(x + 1e-3 * k if i % (self.d + 1) else x for i, x in enumerate(eye)) for k in range(n)]
        self._g_bytes = [np.array(gk, dtype="<f8").tobytes() for gk in self.g]
        self._ids = [np.array([k], dtype="<i4").tobytes() for k in range(n)]
        self.ticks = 0

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        msg = self.decoder.decode(sample.payload.to_bytes())
        if isinstance(msg, Cmds):
            k = int(np.frombuffer(msg.agents, dtype="<i4")[0])
            with self.cond:
                self._latest[k] = (msg, time.monotonic())
            self.count("commands received")

    def run(self) -> None:
        sc, n = self.sc, self.sc.n_agents
        self.announce([self.keys.alive("recorder")] + [self.keys.alive("agent", k) for k in range(n)],
                      sc.runtime.startup_timeout_s)
        self.started.wait()
        period = sc.dt_s
        start = time.monotonic()
        zero_xi = (0.0,) * self.n_alg
        while self.ticks < sc.n_steps and not self.stopped.is_set():
            with self.cond:
                latest = dict(self._latest)
            t_s = self.ticks * period
            for k in range(n):
                self._pose_pubs[k].put(self.encoder.encode(Poses(v=V, tick=self.ticks, t_s=t_s, agents=self._ids[k],
                                                                 g=self._g_bytes[k])))
            now = time.monotonic()
            xi: list[float] = []
            edges: list[int] = []
            for k in range(n):
                got = latest.get(k)
                if got is None or now - got[1] > sc.runtime.stale_after_s:
                    self.count("stale command ticks")
                    xi.extend(zero_xi)
                    continue
                xi.extend(np.frombuffer(got[0].xi, dtype="<f8").tolist())
                for j in np.frombuffer(got[0].used, dtype="<i4").tolist():
                    edges += (k, j)
            tick = WorldTick(v=V, tick=self.ticks, t_s=t_s, g=np.asarray(self.g, dtype="<f8").tobytes(),
                             xi=np.asarray(xi, dtype="<f8").tobytes(), alive=np.arange(n, dtype="<i4").tobytes(),
                             edges=np.asarray(edges, dtype="<i4").tobytes())
            self._tick_pub.put(self.encoder.encode(tick))
            self.ticks += 1
            delay = start + self.ticks * period - time.monotonic()
            if delay > 0:
                self.stopped.wait(delay)
            else:
                self.count("deadline misses")
        self.wall_s = time.monotonic() - start
        self.control("done")
        self.stopped.wait()

    def result(self) -> dict:
        return {"ticks": self.ticks, "run_wall_s": self.wall_s, "counters": self.counters}


class _Agent(_Proc):
    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        k = self.index
        self.in_nb = sorted({j for j, kk in self.edges if kk == k})
        self.out_nb = sorted({kk for j, kk in self.edges if j == k})
        self._poses: dict[int, Poses] = {}
        self._latest: dict[int, tuple[States, int]] = {}
        self.latencies_ms: list[float] = []
        block = f"{k}-{k}"  # a single agent is a block of one
        self._state_pub = declare_publisher(self.session, self.keys.states(block), congestion="drop", express=True)
        self._cmd_pub = declare_publisher(self.session, self.keys.cmds(block), congestion="block", express=True)
        self._subs.append(self.session.declare_subscriber(self.keys.poses(block), self._on_pose))
        self._subs += [self.session.declare_subscriber(self.keys.states(f"{j}-{j}"), self._on_state)
                       for j in self.in_nb]
        self._id = np.array([k], dtype="<i4").tobytes()
        self.aux = np.array([0.1 * (i + 1) for i in range(self.m)], dtype="<f8").tobytes()
        self.xi = np.array([0.01 * (i + 1) for i in range(self.n_alg)], dtype="<f8").tobytes()

    def _on_pose(self, sample: zenoh.Sample) -> None:
        msg = self.decoder.decode(sample.payload.to_bytes())
        if isinstance(msg, Poses):
            with self.cond:
                self._poses[msg.tick] = msg
                self.cond.notify_all()

    def _on_state(self, sample: zenoh.Sample) -> None:
        msg = self.decoder.decode(sample.payload.to_bytes())
        if not isinstance(msg, States):
            return
        now = time.time_ns()
        j = int(np.frombuffer(msg.agents, dtype="<i4")[0])
        with self.cond:
            if len(self.latencies_ms) < _LATENCY_SAMPLES:
                self.latencies_ms.append((now - msg.stamp_ns) / 1e6)
            self._latest[j] = (msg, now)
            self.count("states received")

    def run(self) -> None:
        sc = self.sc
        peers = [self.keys.alive("world"), self.keys.alive("recorder")]
        peers += [self.keys.alive("agent", j) for j in sorted(set(self.in_nb) | set(self.out_nb))]
        self.announce(peers, sc.runtime.startup_timeout_s)
        self.started.wait()
        period = sc.dt_s
        timeout_ns = sc.runtime.neighbour_timeout_s * 1e9
        next_t = time.monotonic()
        seq = 0
        while not self.stopped.is_set():
            with self.cond:
                if not self._poses:
                    self.cond.wait(timeout=period)
                    continue
                pose = self._poses[max(self._poses)]
                self._poses.clear()
                latest = dict(self._latest)
            state = States(v=V, tick=pose.tick, t_s=pose.t_s, stamp_ns=time.time_ns(), agents=self._id,
                           seq=np.array([seq], dtype="<i8").tobytes(), g=pose.g, aux=self.aux, xi=self.xi)
            seq += 1
            self._state_pub.put(self.encoder.encode(state))
            now = time.time_ns()
            used = [j for j, (_, t_rx) in sorted(latest.items()) if now - t_rx <= timeout_ns]
            cmd = Cmds(v=V, tick=pose.tick, seq=pose.tick, agents=self._id, xi=self.xi,
                       used_count=np.array([len(used)], dtype="<i4").tobytes(),
                       used=np.array(used, dtype="<i4").tobytes())
            self._cmd_pub.put(self.encoder.encode(cmd))
            self.count("commands sent")
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self.stopped.wait(delay)
            else:
                self.count("deadline misses")
                next_t = time.monotonic()

    def result(self) -> dict:
        return {"counters": self.counters, "latency_ms": self.latencies_ms}


class _Recorder(_Proc):
    """The seed peer; decodes every state, command and tick like lieswarm's coordinator, and runs the others."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.done = threading.Event()
        self._subs.append(self.session.declare_subscriber(self.keys.world_tick, self._on_msg))
        self._subs.append(self.session.declare_subscriber(self.keys.states("*"), self._on_msg))
        self._subs.append(self.session.declare_subscriber(self.keys.cmds("*"), self._on_msg))

    def _on_msg(self, sample: zenoh.Sample) -> None:
        msg = self.decoder.decode(sample.payload.to_bytes())
        with self.cond:
            self.count("ticks recorded" if isinstance(msg, WorldTick) else "commands recorded" if isinstance(msg, Cmds)
                       else "states recorded")

    def on_control(self, command: str) -> None:
        if command == "done":
            self.done.set()
        super().on_control(command)

    def run(self, scenario_path: str, seed: str, out: Path, run_id: str) -> int:
        sc, n = self.sc, self.sc.n_agents
        self.announce([], 1.0)
        script = str(Path(__file__).resolve())
        common = [scenario_path, "--run-id", run_id, "--out", str(out), "--connect", seed]
        cmds = {"world": [sys.executable, script, "world", *common]}
        for k in range(n):
            cmds[f"agent-{k}"] = [sys.executable, script, "agent", *common, "--id", str(k)]
        # Same process group as this recorder: whoever launched it can end everything with one killpg.
        procs = {name: subprocess.Popen(cmd, stdin=subprocess.DEVNULL) for name, cmd in cmds.items()}
        try:
            ready = [self.keys.alive("world-ready")] + [self.keys.alive("agent-ready", k) for k in range(n)]
            self._watcher.wait_alive(ready, timeout=sc.runtime.startup_timeout_s)
            self.control("start")
            print("START", flush=True)
            while not self.done.wait(0.5):
                dead = {name: p.returncode for name, p in procs.items() if p.poll() is not None}
                if dead:
                    raise RuntimeError(f"baseline process(es) exited early: {dead}")
            print("END", flush=True)
        finally:
            self.control("stop")
            codes = {}
            for name, p in procs.items():
                try:
                    codes[name] = p.wait(timeout=20.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    codes[name] = p.wait()
        (out / "recorder.json").write_text(json.dumps({"counters": self.counters, "exit_codes": codes}))
        return 0 if all(c == 0 for c in codes.values()) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", choices=["recorder", "world", "agent"])
    p.add_argument("scenario")
    p.add_argument("--run-id", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--connect", help="seed endpoint (world, agent)")
    p.add_argument("--listen", help="seed endpoint (recorder)")
    args = p.parse_args(argv)
    sc = load_scenario(args.scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.role == "recorder":
        opts = ZenohOptions(mode="peer", listen=[args.listen])
        rec = _Recorder(sc, role="recorder", index=0, run_id=args.run_id, opts=opts)
        try:
            return rec.run(args.scenario, args.listen, out, args.run_id)
        finally:
            rec.close()
    opts = ZenohOptions(mode="peer", connect=[args.connect], listen=["tcp/127.0.0.1:0"])
    cls = _World if args.role == "world" else _Agent
    proc = cls(sc, role=args.role, index=args.id, run_id=args.run_id, opts=opts)
    try:
        proc.run()
        name = "world" if args.role == "world" else f"agent-{args.id}"
        (out / f"{name}.json").write_text(json.dumps(proc.result()))
    finally:
        proc.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
