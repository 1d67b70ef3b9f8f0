"""Live fault injection into a running swarm (real processes, real zenoh)."""

from __future__ import annotations

import json
import re
import subprocess
import threading

import msgspec
import numpy as np
import pytest

from swarm._scenario import ChannelSpec, LinkOverrideSpec
from swarm.scenario import EventSpec
from swarm.wire import Keys, channels_for
from tests import _runs as R
from tests import _support as S

pytestmark = pytest.mark.integration  # real processes over real zenoh on loopback

SEED = 20261213
DELAY_MS = 50.0


@pytest.mark.realtime
def test_live_fail_and_heal_change_the_delivered_adjacency_over_the_window(tmp_path):
    # Longer than the commands can take on a loaded host (each `swarm fail|heal` is a process of its own), and
    # stopped by ^C (summary, trajectory and recording still written) once the healed link has delivered a while
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=120.0, seed=SEED)
    # 3 ⇝ 2, away from the links judged below, is delayed by the channel model: its latency as agent 2 saw it
    sc = msgspec.structs.replace(sc, channel=ChannelSpec(links=[LinkOverrideSpec(edge=(3, 2), delay_ms=DELAY_MS,
                                                                                 delay_dist="constant")]))
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fault-test", "--no-ghost")
    lines = S.Lines(proc)
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        info = json.loads((out / "run.json").read_text())
        ticks = S.Ticks(sc, info)
        assert S.acked(tmp_path, out, "fail", "0-1").startswith("ok: fail 0→1")
        lines.wait_for("agent/1: fault: link 0→1 failed", timeout=10)
        x = int(re.search(r"link 0→1 failed from tick (\d+)", lines.text()).group(1))
        ticks.wait(x + 60)
        S.acked(tmp_path, out, "heal", "0-1")
        lines.wait_for("agent/1: fault: healed 0→1", timeout=10)
        y = int(re.search(r"healed 0→1 from tick (\d+)", lines.text()).group(1))
        ticks.wait(y + 100)
        S.interrupt(proc, lines)
    finally:
        if ticks is not None:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    a = tr.adjacency[:, 1, 0]  # 0 ⇝ 1 is a ring link, scheduled throughout
    print(f"failed from tick {x}, healed from tick {y}; a[1,0] zero at ticks "
          f"{np.flatnonzero(a == 0).min()}..{np.flatnonzero(a == 0).max()}")
    # the adjacency is in the agents' ticks: the fault holds from tick x (the first tick certain to see it) to y
    assert np.all(a[x:y] == 0), "the failed link delivered inside the failure window"
    # Outside the window 0 ⇝ 1 delivers exactly when 2 ⇝ 1 does: whenever agent 1 computed a command (a tick
    # whose control period was skipped, e.g. while a CLI process started on this 2-core machine, has no row).
    other = tr.adjacency[:, 1, 2]
    outside = np.r_[10:x, y : len(a)]
    np.testing.assert_array_equal(a[outside], other[outside])
    assert other[x:y].mean() > 0.5 and other[outside].mean() > 0.5
    kinds = [(e["source"], e["kind"]) for e in summary["events"]]
    assert ("coordinator", "fault") in kinds and ("agent/1", "fault") in kinds
    # the recording's event log: the agent's own lines at the very ticks it applied them, and the request as the
    # recorder heard it (stamped with its newest tick then: within half a second of the agent's)
    events = R.rrd_events(out / "recording.rrd")
    at = {text: (tick, level) for tick, level, text in events}
    assert at[f"agent/1: fault: link 0→1 failed from tick {x}"] == (x, "WARN")
    assert at[f"agent/1: fault: healed 0→1 from tick {y}"] == (y, "WARN")
    requested = [tick for tick, level, text in events if text == "live fault requested: fail 0→1" and level == "WARN"]
    assert len(requested) == 1 and abs(requested[0] - x) <= round(0.5 / sc.dt_s), (requested, x)
    # single agents in realtime report their in-links' latency too, the channel model's delay included
    latency = R.rrd_link_latency(out / "recording.rrd")
    assert {k for _, k in latency} == set(range(sc.n_agents))
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in latency.values())
    delayed = latency.pop((3, 2))
    others = np.median(np.concatenate(list(latency.values())))
    print(f"latency of 3→2 (delayed {DELAY_MS:g} ms): median {np.median(delayed):.1f} ms; other links {others:.1f} ms")
    assert (delayed >= DELAY_MS).all() and np.median(delayed) > others


def test_live_link_partition_and_kill_are_acknowledged_recorded_and_validated(tmp_path):
    # Longer than the commands can take on a loaded host (each `swarm fail|link|…` is a process of its own), and
    # stopped by ^C once the last is seen: a run that ended first would leave a command nobody to reach
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=120.0, seed=SEED)
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fault-test-2", "--no-ghost")
    lines = S.Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=60)
        bad = S.swarm(tmp_path, "fail", "0-9", "--run", str(out))
        assert bad.returncode == 2 and "agent id" in bad.stdout, bad.stdout + bad.stderr
        assert S.swarm(tmp_path, "fail", "zero-one", "--run", str(out)).returncode == 2
        assert "loss 1" in S.acked(tmp_path, out, "link", "1-2", "--loss", "1.0", "--delay", "40ms")
        lines.wait_for("agent/2: fault: link 1→2: loss 1, delay 40 ms", timeout=10)
        S.acked(tmp_path, out, "partition", "0,1", "/", "2,3", "--for", "500ms")
        for k in range(4):
            lines.wait_for(f"agent/{k}: fault: partition 0,1 / 2,3", timeout=10)
        S.acked(tmp_path, out, "kill", "3")
        lines.wait_for("agent/3: lost", timeout=5)
        S.interrupt(proc, lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    _, summary = R.load(out)
    link = next(lk for lk in summary["links"] if lk["src"] == 1 and lk["dst"] == 2)
    assert link["channel"].get("dropped: loss", 0) > 0
    assert "swarm/fault-test-2/control/fault [agent id]" in summary["rejected"]["coordinator"]
    # the recording's event log: the requests, each agent applying the partition, and the crash (SIGKILL)
    events = R.rrd_events(out / "recording.rrd")
    first = {}
    for tick, level, text in events:
        first.setdefault(text.split(" from tick")[0], (tick, level))
    assert first["live fault requested: link 1→2"][1] == "WARN"
    assert first["live fault requested: partition 0,1 / 2,3 for 0.5 s"][1] == "WARN"
    for k in range(4):
        assert first[f"agent/{k}: fault: partition 0,1 / 2,3"][1] == "WARN"
    crash = [(tick, level) for tick, level, text in events if text.startswith("agent 3 lost: liveliness token gone")]
    assert len(crash) == 1 and crash[0][1] == "ERROR", events
    assert crash[0][0] >= first["live fault requested: partition 0,1 / 2,3 for 0.5 s"][0]  # killed after it


class _Replayer:
    """Holds one of agent `j`'s real, signed states and puts it again once newer ones have been sent: a valid
    state whose sequence number is older than the newest its receivers hold."""

    def __init__(self, sc, info, session, j: int):
        self.cond = threading.Condition()
        self.old = None
        self.newest_seq = -1
        self.key = Keys(info["run_id"]).states(f"{j}-{j}")  # a single agent: the block j-j
        self.session = session
        self.ch = channels_for(sc.lie_group(), n_agents=sc.n_agents, aux_dim=sc.build_law().aux_dim,
                               secret=bytes.fromhex(info["secret"]))["states"]

        def on_state(sample):
            msg = self.ch.decode(sample.payload.to_bytes(), key=str(sample.key_expr))
            if msg is not None:
                with self.cond:
                    self.old = self.old or msg
                    self.newest_seq = max(self.newest_seq, int(msg.seq[0]))
                    self.cond.notify_all()

        self.sub = session.declare_subscriber(self.key, on_state)

    def replay(self, times: int, *, newer_by: int = 20, timeout: float = 30.0) -> int:
        # newer_by states later (0.2 s at 100 Hz) the receivers hold a newer one too: the replay is older, not first
        with self.cond:
            assert self.cond.wait_for(lambda: self.old is not None and self.newest_seq >= self.old.seq[0] + newer_by,
                                      timeout=timeout), "agent's states never came"
            old = self.old
        self.sub.undeclare()
        for _ in range(times):
            self.session.put(self.key, self.ch.encode(old, key=self.key))
        return int(old.seq[0])


def _fault_ticks(summary) -> dict[int, list[tuple[str, int]]]:
    """agent → [(what, from tick)] of the faults it applied, in order (its `fault` events)."""
    out: dict[int, list[tuple[str, int]]] = {}
    for e in summary["events"]:
        m = re.fullmatch(r"(.*) from tick (\d+)", e["text"])
        if e["kind"] == "fault" and e["source"].startswith("agent/") and m:
            out.setdefault(int(e["source"].split("/")[1]), []).append((m.group(1), int(m.group(2))))
    return out


def test_live_auto_heal_heal_all_partition_rejoin_and_jitter_in_one_run(tmp_path):
    """One realtime run, every command through the CLI: `fail --for` and `partition --for` heal by themselves
    after exactly their duration, `heal` without a link heals every failed one, `rejoin` undoes a partition (the
    delivered adjacency is zero over each window and the links deliver again after it); `link --jitter` reorders
    one link's arrivals (and a scripted `link` event another's), and the older ones are discarded by sequence
    number and counted, as is a valid signed
    state replayed with an older sequence number after newer ones (agent/_block.py, "dropped: out of order")."""
    # long enough for a loaded host; the run is stopped (SIGINT: summary and trajectory still written) when done
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=60.0, seed=SEED)
    # and the scripted form of `swarm link`, taken in realtime by the receiving agent from the event's tick
    sc = msgspec.structs.replace(sc, events=[EventSpec(t_s=0.5, action="link", edge=(3, 2), delay_ms=30.0,
                                                       jitter_ms=20.0)])
    n_for = round(1.0 / sc.dt_s)  # `--for 1s`, in ticks
    replays = 3
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fault-test-3", "--no-ghost")
    lines = S.Lines(proc)
    ticks = None

    def last_tick(agent: int, text: str) -> int:
        lines.wait_for(f"agent/{agent}: fault: {text}", timeout=20)
        return int(re.findall(rf"agent/{agent}: fault: {re.escape(text)}.* from tick (\d+)", lines.text())[-1])

    try:
        lines.wait_for("coordinator: start", timeout=60)
        info = json.loads((out / "run.json").read_text())
        ticks = S.Ticks(sc, info)
        replayed_seq = _Replayer(sc, info, ticks.session, 2).replay(replays)
        # independent commands (different links) at once: each CLI process costs seconds of start-up
        cmds = [("fail", "0-1", "--for", "1s"), ("fail", "2-3"), ("fail", "3-0"),
                ("link", "1-2", "--loss", "0", "--delay", "30ms", "--jitter", "20ms")]
        pending = [subprocess.Popen(R.swarm_cmd(*c, "--run", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, env=R.env(tmp_path), cwd=R.ROOT) for c in cmds]
        acks = [p.communicate(timeout=60) for p in pending]
        assert all(p.returncode == 0 for p in pending), acks
        assert acks[0][0].startswith("ok: fail 0→1 for 1 s") and "jitter 20 ms" in acks[3][0], acks
        x = last_tick(1, "link 0→1 failed for 1 s")
        last_tick(2, "link 1→2: loss 0, delay 30 ms ± 20 ms")
        last_tick(3, "link 2→3 failed")
        last_tick(0, "link 3→0 failed")
        ticks.wait(x + n_for + 50)
        assert S.acked(tmp_path, out, "heal").startswith("ok: heal every link")
        h = max(last_tick(3, "healed 2→3"), last_tick(0, "healed 3→0"))
        ticks.wait(h + 50)
        S.acked(tmp_path, out, "partition", "0,1", "/", "2,3", "--for", "1s")
        p = max(last_tick(k, "partition 0,1 / 2,3") for k in range(4))
        ticks.wait(p + n_for + 50)
        S.acked(tmp_path, out, "partition", "0", "/", "1,2,3")
        q = max(last_tick(k, "partition 0 / 1,2,3") for k in range(4))
        ticks.wait(q + 50)
        S.acked(tmp_path, out, "rejoin")
        r = max(last_tick(k, "rejoined") for k in range(4))
        ticks.wait(r + 60)
        S.interrupt(proc, lines)
    finally:
        if ticks is not None:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    a = tr.adjacency.astype(bool)  # a[t, k, j]: k used j's state at tick t
    n_t = len(a)
    applied = _fault_ticks(summary)
    print(f"seed {SEED}; {n_t} ticks; faults applied (agent: [(what, from tick)]): {applied}")

    def at(k: int, prefix: str) -> int:
        return next(t for what, t in applied[k] if what.startswith(prefix))

    down = np.zeros_like(a)  # the windows each receiver's own events say its links were down
    t1 = at(1, "link 0→1 failed for 1 s")
    down[t1:t1 + n_for, 1, 0] = True  # healed by itself after exactly 1 s
    down[at(3, "link 2→3 failed"):at(3, "healed 2→3"), 3, 2] = True  # one `heal`, both links
    down[at(0, "link 3→0 failed"):at(0, "healed 3→0"), 0, 3] = True
    for k in range(4):
        tp = at(k, "partition 0,1 / 2,3")
        for j in ((k - 1) % 4, (k + 1) % 4):
            if (j < 2) != (k < 2):
                down[tp:tp + n_for, k, j] = True  # healed by itself after exactly 1 s
            if (j == 0) != (k == 0):
                down[at(k, "partition 0 / 1,2,3"):at(k, "rejoined"), k, j] = True
    # nothing delivered over any window
    leaked = np.argwhere(a & down)
    assert len(leaked) == 0, f"delivered inside a fault window (tick, k, j): {leaked[:10].tolist()}"
    # every link delivers again after each window: over every stretch it was up (≥ 30 ticks, from tick 10 on),
    # most ticks (a tick whose control period was skipped on a loaded host has no row)
    for k in range(4):
        for j in ((k - 1) % 4, (k + 1) % 4):
            up = ~down[:, k, j]
            up[:10] = False
            edges = np.flatnonzero(np.diff(np.r_[0, up.astype(np.int8), 0]))
            for s, e in zip(edges[::2], edges[1::2], strict=True):
                if e - s >= 30:
                    frac = a[s:e, k, j].mean()
                    assert frac > 0.5, f"link {j}→{k} delivered {frac:.0%} of ticks {s}..{e} (up)"
    # out of order: only the jittered link's reordered arrivals and the replayed states, each counted
    ooo = {(lk["src"], lk["dst"]): lk["channel"].get("dropped: out of order", 0) for lk in summary["links"]}
    print(f"replayed agent 2's seq {replayed_seq} {replays}×; dropped out of order per link: {ooo}")
    assert ooo[(2, 1)] == replays and ooo[(2, 3)] == replays
    assert ooo[(1, 2)] > 0 and ooo[(3, 2)] > 0  # live and scripted jitter
    assert all(v == 0 for e, v in ooo.items() if e not in ((2, 1), (2, 3), (1, 2), (3, 2)))
    coordinator_faults = [e["text"] for e in summary["events"] if e["source"] == "coordinator" and e["kind"] == "fault"]
    assert len(coordinator_faults) == 8, coordinator_faults
