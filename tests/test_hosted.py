"""Hosted mode (`swarm agent --ids LO-HI`): many agents in one process, batched per tick, each with its own
identity. Real processes, real zenoh on loopback; the reference swarm is the oracle. Hosted blocks equal the
reference for every law and channel model on the memory bus (tests/test_in_process.py); here, across processes."""

from __future__ import annotations

import subprocess

import msgspec
import numpy as np
import pytest

from swarm.scenario import GainsSpec
from swarm.wire import CmdRows, Keys, PoseRows, StateRows, channels_for
from tests import _runs as R
from tests import _support as S
from tests._support import LAW_SCENARIOS, assert_matches_reference

SEED = 20261213
print(f"hosted tests: seed {SEED}")


@pytest.mark.integration
def test_hosted_and_separate_agents_mix_in_one_run(tmp_path, free_endpoint, run_secret):
    """A block of four in one process, agents 4 and 5 on their own: the run equals the reference."""
    sc = R.scenario(LAW_SCENARIOS["tc_general"], graph="switch", n_agents=6, duration_s=1.0, seed=SEED)
    path = R.write(sc, tmp_path)
    run_id = "hosted-mix"
    endpoint = free_endpoint
    env = R.env(tmp_path) | {"LIESWARM_SECRET": run_secret}
    common = [str(path), "--run-id", run_id, "--clock", "lockstep", "-m", "peer", "-e", endpoint,
              "-l", "tcp/127.0.0.1:0"]
    children = [subprocess.Popen(R.swarm_cmd(*cmd, *common), env=env, cwd=R.ROOT, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.STDOUT)
                for cmd in (["world"], ["agent", "--ids", "0-3"], ["agent", "--id", "4"], ["agent", "--id", "5"])]
    out = tmp_path / "run"
    try:
        coord = subprocess.run(R.swarm_cmd("run", str(path), "--external", "--run-id", run_id, "--listen", endpoint,
                                           "--out", str(out), "--clock", "lockstep", "--no-ghost"),
                               env=env, cwd=R.ROOT, capture_output=True, text=True, timeout=180)
        assert coord.returncode in (0, 1), coord.stdout + coord.stderr
        assert [c.wait(timeout=30) for c in children] == [0, 0, 0, 0]
    finally:
        for c in children:
            if c.poll() is None:
                c.kill()
    _, summary = assert_matches_reference(sc, out)
    assert summary["counters_missing"] == []
    hosted = {k for k in range(6) if summary["counters"][f"agent/{k}"].get("states sent") == sc.n_steps}
    assert hosted == set(range(6))


@pytest.mark.realtime
@pytest.mark.integration
def test_hosted_realtime_coordinates(tmp_path):
    # at k_c = k_p = 3 the reference is below eps = 1e-2 from 3.2 s: 1.5× that of wall time
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=8, duration_s=5.0, seed=SEED, gains=GainsSpec(k_c=3.0, k_p=3.0))
    sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, eps=1e-2))
    proc, out = R.run(sc, tmp_path, "--clock", "realtime", "--agents-per-process", "4", "--no-record")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tr, summary = R.load(out)
    assert summary["convergence"]["coordinated"]
    assert tr.adjacency.sum() > 0
    assert all(summary["counters"][f"agent/{k}"]["commands sent"] > 0 for k in range(8))


def test_bad_ids_are_a_clear_error(tmp_path, run_secret):
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=6)
    path = R.write(sc, tmp_path)
    env = R.env(tmp_path) | {"LIESWARM_SECRET": run_secret}
    cases = (("3-9", "agents 0..5"), ("4-2", "larger than the last"), ("a-b", "a block of agents"))
    procs = S.swarm_all(tmp_path, [("agent", str(path), "--ids", ids, "--run-id", "x") for ids, _ in cases], env=env)
    for (_, why), p in zip(cases, procs, strict=True):
        assert p.returncode == 2 and why in p.stderr, p.stderr


def test_batches_are_validated_as_arrays():
    """Every row of a Poses, States or Cmds message is checked, in one pass: lengths, finite values, ids increasing
    and inside the key's block, rotations, counters, used sources; each rejection under its reason."""
    from swarm.lie import SO3

    n, m = 6, 3
    ch = channels_for(SO3, n_agents=n, aux_dim=m, secret=None, n_steps=100)
    keys = Keys("batch")
    eye2 = np.tile(np.eye(3), (2, 1, 1))

    def states(**kw):
        base = dict(tick=1, t_s=0.01, stamp_ns=0, agents=np.array([0, 1]), seq=np.array([1, 1]), g=eye2,
                    aux=np.zeros((2, 3)), xi=np.zeros((2, 3)))
        return ch["states"]._encoder.encode(StateRows(**(base | kw)).to_msg())

    key = keys.states("0-3")
    assert ch["states"].decode(states(), key=key) is not None
    flip = np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])])
    bad = {"agent id outside the key's block": (states(agents=np.array([3, 4])), key),
           "agent ids not increasing": (states(agents=np.array([1, 0])), key),
           "g length": (states(g=eye2[:1]), key),
           "aux non-finite": (states(aux=np.full((2, 3), np.nan)), key),
           "seq length": (states(seq=np.array([1])), key),
           "invalid pose": (states(g=flip), key),
           "key names no block": (states(), keys.states("zero")),
           "counter beyond the run": (states(tick=10**6), key),
           "negative counter": (states(seq=np.array([1, -1])), key)}
    for reason, (payload, k) in bad.items():
        assert ch["states"].decode(payload, key=k) is None
        assert ch["states"].rejected[(k, reason)] == 1, (reason, dict(ch["states"].rejected))
    cmd_key = keys.cmds("0-3")

    def cmds(**kw):
        base = dict(tick=1, seq=1, agents=np.array([2, 3]), xi=np.zeros((2, 3)), used_count=np.array([1, 1]),
                    used=np.array([1, 2]))
        return ch["cmds"]._encoder.encode(CmdRows(**(base | kw)).to_msg())

    got = ch["cmds"].decode(cmds(used_count=np.array([0, 2]), used=np.array([1, 2])), key=cmd_key)
    np.testing.assert_array_equal(got.edges(), [[3, 1], [3, 2]])
    for reason, payload in {"neighbour id": cmds(used=np.array([1, 9])),
                            "used length": cmds(used_count=np.array([1, 2])),
                            "xi length": cmds(xi=np.zeros((1, 3)))}.items():
        assert ch["cmds"].decode(payload, key=cmd_key) is None
        assert ch["cmds"].rejected[(cmd_key, reason)] == 1, (reason, dict(ch["cmds"].rejected))
    poses = ch["poses"]._encoder.encode(PoseRows(1, 0.0, np.array([4]), np.eye(3)[None]).to_msg())
    assert ch["poses"].decode(poses, key=keys.poses("0-3")) is None
    assert ch["poses"].decode(poses, key=keys.poses("4-5")) is not None


@pytest.mark.integration
def test_live_faults_reach_hosted_agents_and_kill_drops_one_of_a_block(tmp_path):

    # Longer than the faults can take on a loaded host (each is a CLI process of its own), and stopped by ^C once
    # they are seen: a run that ended first would leave the last command nobody to reach.
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=6, duration_s=120.0, seed=SEED)
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "hosted-faults", "--agents-per-process", "3",
                       "--no-ghost")
    lines = S.Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=120)
        S.acked(tmp_path, out, "link", "1-2", "--loss", "1.0")
        lines.wait_for("agent/2: fault: link 1→2: loss 1", timeout=10)
        S.acked(tmp_path, out, "partition", "0,1,2", "/", "3,4,5", "--for", "300ms")
        for k in range(6):
            lines.wait_for(f"agent/{k}: fault: partition 0,1,2 / 3,4,5", timeout=10)
        S.acked(tmp_path, out, "kill", "4")
        lines.wait_for("agent/4: lost", timeout=5)  # its token is gone: the world and the coordinator see it
        S.interrupt(proc, lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    assert summary["exit_codes"] == {"world": 0, "agents-0-2": 0, "agents-3-5": 0}
    assert not tr.alive[-1, 4] and tr.alive[-1, [0, 1, 2, 3, 5]].all()
    link = next(lk for lk in summary["links"] if lk["src"] == 1 and lk["dst"] == 2)
    assert link["channel"].get("dropped: loss", 0) > 0
    # the recording's event log: agent 4 leaves its block at a tick (logged at that tick), then its token goes
    events = R.rrd_events(out / "recording.rrd")
    left = [(t, lv, tx) for t, lv, tx in events if tx.startswith("agent/4: left: killed (swarm kill) at tick ")]
    lost = [(t, lv) for t, lv, tx in events if tx.startswith("agent 4 lost: liveliness token gone")]
    assert len(left) == 1 and left[0][1] == "WARN" and left[0][0] == int(left[0][2].rsplit(" ", 1)[1]), events
    assert len(lost) == 1 and lost[0][1] == "ERROR", events
    # hosts in realtime report their in-links' latency: every agent's in-links were heard from
    latency = R.rrd_link_latency(out / "recording.rrd")
    assert {k for _, k in latency} == set(range(sc.n_agents))
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in latency.values())
