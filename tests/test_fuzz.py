"""10,000 hostile payloads on every key of a live run: nothing crashes, every one is rejected and counted by
every process that hears it, and the run still coordinates."""

from __future__ import annotations

import json
from collections import Counter

import msgspec
import numpy as np

from swarm.transport import LivelinessWatcher, ZenohOptions, declare_publisher, free_tcp_endpoint, open_session
from swarm.wire import SCHEMA_VERSION, Channel, Cmd, Control, Event, Keys, Pose, State, WorldTick
from tests import _runs as R
from tests.test_runtime import _Lines, _spawn

V = SCHEMA_VERSION  # every message below is of the current schema unless a test says otherwise

SEED = 20261213
N_PAYLOADS = 10_000
print(f"test_fuzz seed {SEED}, {N_PAYLOADS} payloads")


def _hostile(rng: np.random.Generator, key: str, signer: Channel, n_agents: int, n_steps: int) -> bytes:
    """One malformed payload for `key`: random bytes, bad signatures, truncation, wrong tags, NaN/Inf, wrong
    lengths, non-orthogonal rotations, absurd counters, a sender id that does not match the key."""
    nan, inf = float("nan"), float("inf")
    eye = tuple(np.eye(3).ravel().tolist())
    kind = int(rng.integers(0, 11))
    agent = 1
    good_state = State(v=V, agent=agent, tick=3, t_s=0.03, stamp_ns=0, seq=3, g=eye, aux=(0.1, 0.2, 0.3),
                       xi=(0.0,) * 3)

    def sign(msg) -> bytes:
        return signer.encode(msg, key=key)

    if kind == 0:
        return rng.bytes(int(rng.integers(0, 200)))  # unsigned noise
    if kind == 1:
        body = rng.bytes(int(rng.integers(1, 200)))
        return body + signer._tag(key, body)  # signed noise: malformed msgpack
    if kind == 2:
        whole = sign(good_state)
        return whole[: int(rng.integers(1, len(whole) - 1))]  # truncated in flight
    if kind == 3:
        body = msgspec.msgpack.encode(good_state)
        cut = body[: int(rng.integers(1, len(body) - 1))]
        return cut + signer._tag(key, cut)  # truncated, then signed: malformed
    if kind == 4:
        wrong = {"pose": Event(v=V, source="x", kind="y", t_s=0.0, text="z"),
                 "state": Cmd(v=V, agent=agent, tick=1, seq=1, xi=(0.0,) * 3, used=()),
                 "cmd": Pose(v=V, agent=agent, tick=1, t_s=0.0, g=eye),
                 "tick": good_state, "run": good_state, "events": good_state}
        channel = "pose" if "/pose/" in key else key.rsplit("/", 1)[-1]
        return sign(wrong[channel])  # a valid message of the wrong type for this channel
    bad = [nan, inf, -inf][int(rng.integers(0, 3))]
    if key.endswith("/state"):
        variants = {
            5: State(v=V, agent=agent, tick=3, t_s=0.0, stamp_ns=0, seq=3, g=eye, aux=(bad, 0.0, 0.0), xi=(0.0,) * 3),
            6: State(v=V, agent=agent, tick=3, t_s=0.0, stamp_ns=0, seq=3, g=eye, aux=(0.0,) * 7, xi=(0.0,) * 3),
            7: State(v=V, agent=agent, tick=3, t_s=0.0, stamp_ns=0, seq=3, g=tuple((2 * np.eye(3)).ravel().tolist()),
                     aux=(0.0,) * 3, xi=(0.0,) * 3),
            8: State(v=V, agent=agent, tick=3, t_s=0.0, stamp_ns=0, seq=2**62, g=eye, aux=(0.0,) * 3, xi=(0.0,) * 3),
            9: State(v=V, agent=(agent + 1) % n_agents, tick=3, t_s=0.0, stamp_ns=0, seq=3, g=eye, aux=(0.0,) * 3,
                     xi=(0.0,) * 3),
            10: State(v=7, agent=agent, tick=3, t_s=0.0, stamp_ns=0, seq=3, g=eye, aux=(0.0,) * 3, xi=(0.0,) * 3)}
    elif key.endswith("/cmd"):
        variants = {5: Cmd(v=V, agent=agent, tick=3, seq=3, xi=(bad, 0.0, 0.0), used=()),
                    6: Cmd(v=V, agent=agent, tick=3, seq=3, xi=(0.0,) * 6, used=()),
                    7: Cmd(v=V, agent=agent, tick=3, seq=3, xi=(0.0,) * 3, used=(99,)),
                    8: Cmd(v=V, agent=agent, tick=n_steps + 5, seq=3, xi=(0.0,) * 3, used=()),
                    9: Cmd(v=V, agent=2, tick=3, seq=3, xi=(0.0,) * 3, used=()),
                    10: Cmd(v=V, agent=-1, tick=3, seq=3, xi=(0.0,) * 3, used=())}
    elif "/pose/" in key:
        variants = {5: Pose(v=V, agent=agent, tick=3, t_s=bad, g=eye),
                    6: Pose(v=V, agent=agent, tick=3, t_s=0, g=eye[:4]),
                    7: Pose(v=V, agent=agent, tick=3, t_s=0.0, g=tuple(np.diag([1.0, 1.0, -1.0]).ravel().tolist())),
                    8: Pose(v=V, agent=agent, tick=-4, t_s=0.0, g=eye), 9: Pose(v=V, agent=3, tick=3, t_s=0.0, g=eye),
                    10: Pose(v=V, agent=agent, tick=3, t_s=0.0, g=(bad,) * 9)}
    elif key.endswith("/tick"):
        variants = {k: WorldTick(v=V, tick=3, t_s=0.0, g=(bad,) * (9 * n_agents), xi=(0.0,) * (3 * n_agents),
                                 alive=(), edges=()) for k in (5, 6, 7, 8)}
        variants |= {9: WorldTick(v=V, tick=3, t_s=0.0, g=(0.0,), xi=(), alive=(), edges=()),
                     10: WorldTick(v=V, tick=2**62, t_s=0.0, g=eye * n_agents, xi=(0.0,) * (3 * n_agents),
                                   alive=(), edges=())}
    elif key.endswith("/run"):
        variants = {k: Control(v=V + 1, command="stop", t_wall_ns=0) for k in range(5, 11)}  # a future schema
    else:
        variants = {k: Event(v=0, source="x", kind="lost", t_s=0.0, text="") for k in range(5, 11)}
    return sign(variants[kind])


def test_ten_thousand_hostile_payloads_are_each_rejected_and_counted(tmp_path):
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=10.0, seed=SEED)
    endpoint = free_tcp_endpoint()
    proc, out = _spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fuzz10k", "--listen", endpoint)
    lines = _Lines(proc)
    keys = Keys("fuzz10k")
    targets = [keys.pose(1), keys.state(1), keys.cmd(1), keys.world_tick, keys.control("run"), keys.events]
    listeners = {keys.pose(1): ["agent/1"], keys.state(1): ["coordinator", "agent/0", "agent/2"],
                 keys.cmd(1): ["world", "coordinator"], keys.world_tick: ["coordinator"],
                 keys.control("run"): ["world", "coordinator", "agent/0", "agent/1", "agent/2", "agent/3"],
                 keys.events: ["coordinator"]}
    rng = np.random.default_rng(SEED)
    sent: Counter = Counter()
    try:
        lines.wait_for("coordinator: start", timeout=60)
        signer = Channel(State, secret=bytes.fromhex(json.loads((out / "run.json").read_text())["secret"]))
        with open_session(ZenohOptions(mode="peer", connect=[endpoint])) as s:
            with LivelinessWatcher(s, keys.alive_all()) as watcher:
                watcher.wait_alive([keys.alive("world")] + [keys.alive("agent", k) for k in range(4)], timeout=20)
            pubs = {key: declare_publisher(s, key, congestion="block") for key in targets}  # lose none of them
            for i in range(N_PAYLOADS):
                key = targets[i % len(targets)]
                pubs[key].put(_hostile(rng, key, signer, sc.n_agents, sc.n_steps))
                sent[key] += 1
            for p in pubs.values():
                p.undeclare()
        assert proc.wait(timeout=90) == 0, lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    _, summary = R.load(out)
    assert set(summary["exit_codes"].values()) == {0}, summary["exit_codes"]
    assert summary["convergence"]["coordinated"], summary["convergence"]
    rejected = summary["rejected"]
    reasons: Counter = Counter()
    for key, who in listeners.items():
        for process in who:
            # the world also drops genuine commands of agent 1 computed from a stale pose: a policy, not fuzz
            counts = {k: n for k, n in rejected.get(process, {}).items()
                      if k.startswith(key + " [") and "stale pose" not in k}
            reasons.update({k.split(" [", 1)[1].rstrip("]"): n for k, n in counts.items()})
            assert sum(counts.values()) == sent[key], (process, key, sent[key], counts)
    print(f"sent {sum(sent.values())}; rejections by reason: {dict(reasons)}")
    for reason in ("bad signature", "malformed", "wrong type", "non-finite", "length", "invalid pose",
                   "counter beyond the run", "agent id does not match key", "schema version"):
        assert any(reason in r for r in reasons), f"no payload was rejected for {reason!r}"
