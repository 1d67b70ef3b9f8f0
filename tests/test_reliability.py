"""Faults survived: crashes, restarts, a slow agent, a dead coordinator (real processes, real zenoh)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from collections import Counter

import numpy as np
import pytest

from swarm.scenario import GainsSpec
from tests import _runs as R
from tests import _support as S

pytestmark = pytest.mark.integration  # real processes over real zenoh on loopback

SEED = 20261213


def test_restarted_agent_rejoins_and_the_swarm_recoordinates(tmp_path):
    # k_c = k_p = 3: undisturbed, the reference is below ε within 1 s. The run is stopped by ^C 3 s of the world's
    # clock after the rejoin, however long the kill and the new process took on a loaded host.
    sc = R.scenario("tc-biinvariant-so3-ring", graph="complete", n_agents=4, duration_s=120.0, seed=SEED,
                    gains=GainsSpec(k_c=3.0, k_p=3.0))
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "rel-rejoin", "--no-ghost")
    lines = S.Lines(proc)
    ticks = rejoined = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        info = json.loads((out / "run.json").read_text())
        ticks = S.Ticks(sc, info)
        ticks.wait(150)
        os.kill(S.agent_pid("rel-rejoin", 1), signal.SIGKILL)
        lines.wait_for("agent/1: lost", timeout=5)
        ticks.wait(ticks.tick + 50)
        env = R.env(tmp_path) | {"LIESWARM_SECRET": info["secret"]}
        rejoined = subprocess.Popen(R.swarm_cmd("agent", "--id", "1", "--rejoin", str(out / "scenario.toml"),
                                                "--run-id", "rel-rejoin", "--clock", "realtime",
                                                "-e", info["endpoint"], "-l", "tcp/127.0.0.1:0"),
                                    env=env, cwd=R.ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines.wait_for("agent/1: rejoined: at tick", timeout=30)
        back = int(re.search(r"agent/1: rejoined: at tick (\d+)", lines.text()).group(1))
        ticks.wait(back + round(3.0 / sc.dt_s))
        S.interrupt(proc, lines)
        assert rejoined.wait(timeout=30) == 0, rejoined.stdout.read()
    finally:
        for p in (proc, rejoined):
            if p is not None and p.poll() is None:
                p.kill()
        if ticks:
            ticks.close()
    tr, summary = R.load(out)
    assert tr.alive[-1].all()  # agent 1 is back in the run
    gone = np.flatnonzero(~tr.alive[:, 1])
    assert len(gone) > 10  # it was out for a while
    assert "adopted agent" in next(e["text"] for e in summary["events"] if e["kind"] == "rejoined" and "tick" in
                                   e["text"])
    assert summary["convergence"]["coordinated"], summary["convergence"]


def test_killed_world_is_restarted_from_its_checkpoint(tmp_path):
    from sim_world._dynamics import integrate

    # k_c = k_p = 3: the reference is below ε in 1.9 s; the run leaves the restarted world ≥ 2 s
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=5.5, seed=SEED, gains=GainsSpec(k_c=3.0, k_p=3.0))
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "rel-world", "--no-ghost")
    lines = S.Lines(proc)
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        ticks = S.Ticks(sc, json.loads((out / "run.json").read_text()), record=True)
        ticks.wait(200)
        os.kill(S.role_pid("rel-world", "world"), signal.SIGKILL)
        lines.wait_for("world restarted from its checkpoint", timeout=10)
        lines.wait_for("world: resumed: from checkpoint tick", timeout=30)
        assert proc.wait(timeout=60) == 0, lines.text()
    finally:
        if ticks:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    assert summary["ticks"] == sc.n_steps
    assert summary["convergence"]["coordinated"]
    assert S.wait_gone("rel-world", timeout_s=5) == []
    c = int(re.search(r"resumed: from checkpoint tick (\d+)", lines.text()).group(1))
    # The outage as the coordinator saw it: from the dead world's token gone to the restarted world's first word,
    # both stamped in one process. (This test's own stamps cannot order a token change against a pose: a zenoh
    # client's callbacks for different keys run on different threads, so a pose zenoh delivered before the token's
    # DELETE can be stamped milliseconds after it.)
    world = [e for e in summary["events"] if e["source"] == "world"]
    t_lost = next(e["wall_s"] for e in world if e["kind"] == "lost")
    t_resumed = next(e["wall_s"] for e in world if e["kind"] == "resumed")
    # The dead world's last truth: its tick feed is lossless (block), and what it sent came ahead of its token's
    # DELETE give or take a callback's lateness; the restarted world's first truth comes a new interpreter later
    t_gone = next(t for t, alive in ticks.world_token if not alive)
    last_truth = max(m.tick for t, m in ticks.ticks if t < t_gone + 0.1)
    # Ticks posed twice: from c, where the restarted world resumed, to one past the dead world's last truth (a world
    # publishes tick t's truth at the end of period t and tick t + 1's poses right after it)
    twice = range(c, last_truth + 2)
    sent = Counter((m.agent, m.tick) for _, m in ticks.cmds)
    over = {key: n for key, n in sent.items() if n > (2 if key[1] in twice else 1)}
    print(f"world down {t_resumed - t_lost:.2f} s (lost to resumed, the coordinator's clock): last truth "
          f"{last_truth}, resumed from tick {c}; most commands for one agent and tick {max(sent.values())}")
    # a new interpreter, numpy and a zenoh session: 0.27 to 0.9 s seen, and never under 15 periods
    assert t_resumed - t_lost > 0.15
    # No agent commanded on stale data while the world was down: an agent steps on each pose it is sent, so it
    # commands a tick as often as the world posed it. One commanding on regardless would have repeated its last
    # tick every period (≥ 15 commands), one running ahead would have commanded ticks before the world posed them.
    assert not over, over
    # The restarted world's first poses are its checkpointed state: the dead world's tick c - 1 advanced by the
    # commands that world applied over it — the trajectory is continuous across the restart, to one tick's motion.
    old = {m.tick: m for _, m in ticks.ticks if m.tick == c - 1}
    assert c - 1 in old, "the dead world's last checkpointed tick was not heard"
    G, d, n = sc.lie_group(), sc.lie_group().matrix_dim, sc.n_agents
    g_ckpt = integrate(G, np.asarray(old[c - 1].g).reshape(n, d, d), np.asarray(old[c - 1].xi).reshape(n, -1),
                       dt_s=sc.dt_s)
    # Each agent's last pose of tick c heard: the restarted world's (the dead world's pose c, if it sent one, is the
    # same state). The restarted world is a new zenoh peer: its first poses can go out before it has met this
    # test's client (the agents, which it waited for, have them), so not every agent's need reach the test.
    at_c = {m.agent: m for _, m in ticks.poses if m.tick == c}
    assert at_c, "no pose of the checkpoint tick heard"
    for k, m in at_c.items():
        np.testing.assert_allclose(np.asarray(m.g).reshape(d, d), g_ckpt[k], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.g[c], g_ckpt, rtol=0, atol=1e-12)  # and so is the recording at tick c


def _lockstep_then_signal(sc, tmp_path, run_id: str, *, target, sig, extra=()):
    """A lockstep run, then `sig` to the process `target(run_id)` names, 50 ticks in: the run must end with exit 3
    (not hang) and leave no process behind. Returns (summary, output)."""
    proc, out = S.spawn(sc, tmp_path, "--clock", "lockstep", "--run-id", run_id, *extra)
    lines = S.Lines(proc)
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        ticks = S.Ticks(sc, json.loads((out / "run.json").read_text()))
        ticks.wait(50)
        os.kill(target(run_id), sig)
        t0 = time.monotonic()
        assert proc.wait(timeout=30) == 3, lines.text()
        print(f"lockstep run ended {time.monotonic() - t0:.1f} s after signal {sig}")
    finally:
        if ticks:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    _, summary = R.load(out)
    assert S.wait_gone(run_id, timeout_s=10) == []
    return summary, lines.text()


@pytest.mark.realtime
def test_stopped_agent_is_a_lossy_link_in_realtime(tmp_path):
    # k_c = k_p = 3: the swarm coordinates again within the 3 s left after agent 1 resumes
    sc = R.scenario("tc-biinvariant-so3-ring", graph="complete", n_agents=4, duration_s=7.0, seed=SEED,
                    gains=GainsSpec(k_c=3.0, k_p=3.0))
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "rel-stop", "--no-record")
    lines = S.Lines(proc)
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        ticks = S.Ticks(sc, json.loads((out / "run.json").read_text()))
        ticks.wait(100)
        pid = S.agent_pid("rel-stop", 1)
        os.kill(pid, signal.SIGSTOP)
        t_stop = ticks.tick
        ticks.wait(t_stop + 200)  # two seconds of the world's clock
        t_cont = ticks.tick  # the test's view of the world's ticks can only lag: t_cont is no later than SIGCONT
        os.kill(pid, signal.SIGCONT)
        assert proc.wait(timeout=60) == 0, lines.text()
    finally:
        if ticks:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    world = summary["counters"]["world"]
    assert world.get("stale command ticks", 0) > 100  # the world stopped trusting agent 1's command
    too_old = sum(summary["counters"][f"agent/{k}"].get("neighbour states too old", 0) for k in (0, 2, 3))
    assert too_old > 0
    # The pause, read from the data (the test's own view of the ticks may lag on a loaded machine): the longest
    # stretch of ticks in which agent 1 computed no command. Two seconds at 100 Hz, minus catch-up.
    computed = tr.adjacency[:, 1].sum(axis=1) > 0
    gaps = np.flatnonzero(np.diff(np.r_[1, computed.astype(int), 1]))
    starts, ends = gaps[::2], gaps[1::2]
    i = int(np.argmax(ends - starts))
    a, b = int(starts[i]), int(ends[i])
    print(f"SIGSTOP seen from tick ≈ {t_stop}; agent 1 silent over ticks {a}..{b}")
    assert b - a >= 150
    # once its last state was older than neighbour_timeout_s (0.25 s), nobody used it while it was stopped. After
    # SIGCONT agent 1 works through its backlogs (poses, neighbour states) in separate callback threads: for a few
    # ticks its fresh states can reach its neighbours before a command of its own using a neighbour is recorded —
    # seen from b - 9 on a saturated host. Those ticks are the resumption, not the stop: only ticks before SIGCONT
    # are judged.
    assert tr.adjacency[a + 60 : min(b - 2, t_cont), [0, 2, 3], 1].sum() == 0
    assert summary["convergence"]["coordinated"]


def test_stopped_agent_stalls_lockstep_with_a_clear_message_not_a_hang(tmp_path):
    import msgspec

    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=30.0, seed=SEED)
    sc = msgspec.structs.replace(sc, runtime=msgspec.structs.replace(sc.runtime, stall_timeout_s=1.5))
    summary, _ = _lockstep_then_signal(sc, tmp_path, "rel-stall", target=lambda r: S.agent_pid(r, 2),
                                       sig=signal.SIGSTOP, extra=("--no-record",))
    # the stopped agent is named (as ranges: "agent 2", "agents 1–3"); its ring neighbours, waiting for its state,
    # may be listed with it
    listed = re.search(r"from agents? ([\d–, ]+) within 1\.5 s", summary["failure"])
    assert listed, summary["failure"]
    named = set()
    for part in listed.group(1).split(","):
        lo, _, hi = part.strip().partition("–")
        named |= set(range(int(lo), int(hi or lo) + 1))
    assert 2 in named, summary["failure"]


def test_dead_coordinator_makes_everyone_stop(tmp_path):
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=60.0, seed=SEED)
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "rel-coord")
    lines = S.Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=60)
        proc.kill()  # SIGKILL: no clean stop message, only the liveliness token going away
        proc.wait()
        left = S.wait_gone("rel-coord", timeout_s=10)
        assert left == [], f"processes still running after the coordinator died: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in R.processes_of("rel-coord"):
            os.kill(pid, signal.SIGKILL)
    for k in range(4):
        log = (out / "logs" / f"agent-{k}.log").read_text()
        assert "Traceback" not in log, log
