"""10,000 hostile payloads spread over every key of a live run (a hosted block's keys and the fault channel
included): nothing crashes, every one is rejected and counted by every process that hears it, and the run still
coordinates."""

from __future__ import annotations

import json
import subprocess
import time
from collections import Counter

import msgspec
import numpy as np
import pytest

from swarm.transport import LivelinessWatcher, ZenohOptions, declare_publisher, free_tcp_endpoint, open_session
from swarm.wire import (
    SCHEMA_VERSION,
    Channel,
    CmdRows,
    Control,
    Event,
    Fault,
    Keys,
    PoseRows,
    StateRows,
    States,
    WorldTick,
)
from tests import _runs as R
from tests import _support as S

pytestmark = pytest.mark.integration  # real processes over real zenoh on loopback

V = SCHEMA_VERSION  # every message below is of the current schema unless a test says otherwise

SEED = 20261213
N_PAYLOADS = 10_000
print(f"test_fuzz seed {SEED}, {N_PAYLOADS} payloads")


def _hostile(rng: np.random.Generator, channel: str, key: str, signer: Channel, n_agents: int, n_steps: int,
             *, block: tuple[int, int]) -> bytes:
    """One malformed payload for `key` (carrying `channel`): random bytes, bad signatures, truncation, wrong tags,
    NaN/Inf, wrong lengths, non-orthogonal rotations, absurd counters, ids outside the key's block (the sender a
    key names) or not increasing, faults no agent could apply. `block` is the block of agents the key names (a
    single agent K: K-K)."""
    nan, inf = float("nan"), float("inf")
    lo, hi = block
    ids = np.arange(lo, hi + 1)
    count = len(ids)
    outside = np.array([(hi + 1) % n_agents])
    twice = np.array([lo, lo])  # not increasing
    eye = np.tile(np.eye(3), (count, 1, 1))
    flip = np.diag([1.0, 1.0, -1.0])  # orthogonal, det −1: not a rotation
    z = np.zeros((count, 3))
    kind = int(rng.integers(0, 11))

    def states(**kw):
        return StateRows(**(dict(tick=3, t_s=0.03, stamp_ns=0, agents=ids, seq=np.full(count, 3), g=eye, aux=z + 0.1,
                                 xi=z) | kw)).to_msg()

    def cmds(**kw):
        return CmdRows(**(dict(tick=3, seq=3, agents=ids, xi=z, used_count=np.zeros(count, int),
                               used=np.zeros(0, int)) | kw)).to_msg()

    def poses(**kw):
        return PoseRows(**(dict(tick=3, t_s=0.0, agents=ids, g=eye) | kw)).to_msg()

    good_state = states()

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
        wrong = {"poses": Event(v=V, source="x", kind="y", t_s=0.0, text="z"), "states": cmds(), "cmds": poses(),
                 "fault": Control(v=V, command="stop", t_wall_ns=0), "tick": good_state, "run": good_state,
                 "event": good_state}
        return sign(wrong[channel])  # a valid message of the wrong type for this channel
    bad = [nan, inf, -inf][int(rng.integers(0, 3))]
    if channel == "poses":
        variants = {5: poses(t_s=bad), 6: poses(g=eye[:, :2]), 7: poses(g=eye @ flip), 8: poses(tick=-4),
                    9: poses(agents=outside, g=eye[:1]), 10: poses(g=np.full_like(eye, bad))}
    elif channel == "states":
        variants = {5: states(aux=np.full_like(z, bad)), 6: states(seq=np.full(count + 1, 3)), 7: states(g=2 * eye),
                    8: states(agents=outside, g=eye[:1], aux=z[:1], xi=z[:1], seq=np.array([3])),
                    9: states(seq=np.full(count, 2**62)), 10: msgspec.structs.replace(good_state, v=7)}
    elif channel == "cmds":
        variants = {5: cmds(xi=np.full_like(z, bad)), 6: cmds(xi=np.zeros((count + 1, 3))),
                    7: cmds(used_count=np.ones(count, int), used=np.full(count, 99)), 8: cmds(tick=n_steps + 5),
                    9: cmds(agents=twice, xi=np.zeros((2, 3)), used_count=np.zeros(2, int)), 10: cmds(tick=-1)}
    elif channel == "fault":
        variants = {5: Fault(v=V, action="explode"), 6: Fault(v=V, action="kill", agent=99),
                    7: Fault(v=V, action="fail", edge=(1, 1)), 8: Fault(v=V, action="fail"),
                    9: Fault(v=V, action="fail", edge=(0, 1), for_s=bad), 10: Fault(v=V, action="link", edge=(0, 1),
                                                                                    loss=2.0)}
    elif channel == "tick":
        g0, xi0 = np.zeros(9 * n_agents).tobytes(), np.zeros(3 * n_agents).tobytes()
        variants = {k: WorldTick(v=V, tick=3, t_s=0.0, g=np.full(9 * n_agents, bad).tobytes(), xi=xi0, alive=b"",
                                 edges=b"") for k in (5, 6)}
        variants |= {7: WorldTick(v=V, tick=3, t_s=0.0, g=g0, xi=xi0, alive=np.array([2, 1], "<i4").tobytes(),
                                  edges=b""),
                     8: WorldTick(v=V, tick=3, t_s=0.0, g=g0, xi=xi0, alive=b"",
                                  edges=np.array([0, 99], "<i4").tobytes()),
                     9: WorldTick(v=V, tick=3, t_s=0.0, g=np.zeros(1).tobytes(), xi=b"", alive=b"", edges=b""),
                     10: WorldTick(v=V, tick=2**62, t_s=0.0, g=g0, xi=xi0, alive=b"", edges=b"")}
    elif channel == "run":
        variants = {k: Control(v=V + 1, command="stop", t_wall_ns=0) for k in range(5, 11)}  # a future schema
    else:
        variants = {k: Event(v=0, source="x", kind="lost", t_s=0.0, text="") for k in range(5, 11)}
    return sign(variants[kind])


def test_ten_thousand_hostile_payloads_are_each_rejected_and_counted(tmp_path, monkeypatch):
    """Every key of a live realtime run that mixes a hosted block (agents 0-1 in one process) with agents 2 and
    3 on their own, the fault channel included (as the agents hear it, and as queries to the coordinator)."""
    # At 50 Hz: what is judged is each payload's rejection, not the tick rate, and half the ticks cost half. Long
    # enough for the payloads on a loaded host (the puts block while receivers trail), and stopped by ^C once they
    # are all sent and answered and the world has run the 10 s the swarm needs to coordinate.
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=120.0, dt_s=0.02, seed=SEED)
    secret = "5a" * 32
    monkeypatch.setenv("LIESWARM_SECRET", secret)  # the children's, and the coordinator's (R.env copies it)
    run_id, endpoint = "fuzz10k", free_tcp_endpoint()
    path = R.write(sc, tmp_path)
    common = [str(path), "--run-id", run_id, "--clock", "realtime", "-m", "peer", "-e", endpoint, "-l",
              "tcp/127.0.0.1:0"]
    children = {name: subprocess.Popen(R.swarm_cmd(*cmd, *common), env=R.env(tmp_path), cwd=R.ROOT,
                                       stdout=open(tmp_path / f"{name.replace('/', '-')}.log", "w"),
                                       stderr=subprocess.STDOUT)
                for name, cmd in (("world", ["world"]), ("host/0-1", ["agent", "--ids", "0-1"]),
                                  ("agent/2", ["agent", "--id", "2"]), ("agent/3", ["agent", "--id", "3"]))}
    proc, out = S.spawn(sc, tmp_path, "--external", "--run-id", run_id, "--listen", endpoint, "--clock", "realtime",
                       "--no-ghost")
    lines = S.Lines(proc)
    keys = Keys(run_id)
    fault = keys.control("fault")
    everyone = ["world", "coordinator", "host/0-1", "agent/2", "agent/3"]
    # (key, how it is sent) → (channel, the processes that hear it); ring 0 ⇄ 1 ⇄ 2 ⇄ 3 ⇄ 0
    targets = {(keys.poses("2-2"), "put"): ("poses", ["agent/2"]),
               (keys.states("2-2"), "put"): ("states", ["coordinator", "agent/3", "host/0-1"]),
               (keys.cmds("2-2"), "put"): ("cmds", ["world", "coordinator"]),
               (keys.poses("0-1"), "put"): ("poses", ["host/0-1"]),
               (keys.states("0-1"), "put"): ("states", ["coordinator", "agent/2", "agent/3"]),
               (keys.cmds("0-1"), "put"): ("cmds", ["world", "coordinator"]),
               (keys.world_tick, "put"): ("tick", ["coordinator"]),
               (keys.control("run"), "put"): ("run", everyone),
               (fault, "put"): ("fault", ["host/0-1", "agent/2", "agent/3"]),
               (fault, "get"): ("fault", ["coordinator"]),  # `swarm fail` and co. query the coordinator
               (keys.events, "put"): ("event", ["coordinator"])}
    rng = np.random.default_rng(SEED)
    sent: Counter = Counter()
    replies: Counter = Counter()
    queries: list = []
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=120)
        ticks = S.Ticks(sc, json.loads((out / "run.json").read_text()))
        signer = Channel(States, secret=bytes.fromhex(secret))
        with open_session(ZenohOptions(mode="peer", connect=[endpoint])) as s:
            with LivelinessWatcher(s, keys.alive_all()) as watcher:
                watcher.wait_alive([keys.alive("world"), keys.alive("coordinator"), keys.alive("block", "0-1"),
                                    keys.alive("agent", 2), keys.alive("agent", 3)], timeout=20)
            pubs = {key: declare_publisher(s, key, congestion="block") for key, how in targets if how == "put"}
            order = list(targets)
            for i in range(N_PAYLOADS):
                key, how = order[i % len(order)]
                channel = targets[key, how][0]
                block = (0, 1) if "/0-1" in key else (2, 2)
                payload = _hostile(rng, channel, key, signer, sc.n_agents, sc.n_steps, block=block)
                if how == "put":
                    pubs[key].put(payload)  # lose none of them
                else:
                    # not awaited here: a round trip per query would let the run end before the last one is sent on a
                    # loaded host (a query nobody serves any more ends at once, unanswered); a generous timeout, as the
                    # coordinator's callbacks can trail by seconds there
                    queries.append((i, s.get(key, payload=payload, timeout=60.0)))
                sent[key, how] += 1
            for i, handler in queries:
                got = [(r.ok or r.err).payload.to_bytes().decode().split(" (")[0] for r in handler]
                replies.update(got or ["no reply within 60 s"])
                if not got:
                    print(f"no reply to query {i} at {time.monotonic():.3f}")
            for p in pubs.values():
                p.undeclare()
        ticks.wait(round(10.0 / sc.dt_s), timeout=120)
        S.interrupt(proc, lines, timeout=90)
        # the run's last lines say what it rejected, without opening summary.json
        lines.thread.join(timeout=30)  # the reader has the whole output once the pipe closes
        assert "counted (summary.json): " in lines.text() and " messages rejected (" in lines.text(), lines.text()
        codes = {name: c.wait(timeout=30) for name, c in children.items()}
        assert set(codes.values()) == {0}, (codes, [p.read_text()[-2000:] for p in tmp_path.glob("*.log")])
    finally:
        if ticks is not None:
            ticks.close()
        for p in (proc, *children.values()):
            if p.poll() is None:
                p.kill()
    _, summary = R.load(out)
    assert summary["convergence"]["coordinated"], summary["convergence"]
    assert summary["counters_missing"] == [], summary["counters_missing"]
    assert replies == {"error: rejected": sent[fault, "get"]}, replies  # every query answered, none obeyed
    rejected = summary["rejected"]
    reasons: Counter = Counter()
    for (key, how), (_, who) in targets.items():
        for process in who:
            # the world also drops genuine commands computed from a stale pose: a policy, not fuzz
            counts = {k: n for k, n in rejected.get(process, {}).items()
                      if k.startswith(key + " [") and "stale pose" not in k}
            reasons.update({k.split(" [", 1)[1].rstrip("]"): n for k, n in counts.items()})
            # the fault key is heard both ways: the agents count the puts, the coordinator the queries
            assert sum(counts.values()) == sent[key, how], (process, key, how, sent[key, how], counts)
    print(f"sent {sum(sent.values())} over {len(targets)} keys and ways; rejections by reason: {dict(reasons)}")
    for reason in ("bad signature", "malformed", "wrong type", "non-finite", "length", "invalid pose",
                   "counter beyond the run", "schema version",
                   "agent id outside the key's block", "agent ids not increasing", "neighbour id",
                   "negative counter", "unknown fault action", "self-loop", "fail needs an edge", "loss must be ≤ 1"):
        assert any(reason in r for r in reasons), f"no payload was rejected for {reason!r}"
