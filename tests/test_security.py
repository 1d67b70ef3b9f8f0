"""Isolation between runs and authentication of every message (real processes, real zenoh)."""

from __future__ import annotations

import subprocess

import numpy as np

from swarm.transport import LivelinessWatcher, ZenohOptions, free_tcp_endpoint, open_session
from swarm.wire import SCHEMA_VERSION, Channel, Cmd, Keys, State, flat
from tests import _runs as R
from tests.test_runtime import _Lines, _spawn, assert_matches_reference

V = SCHEMA_VERSION  # every message below is of the current schema unless a test says otherwise

SEED = 20261213


def test_a_foreign_process_without_the_secret_changes_nothing(tmp_path):
    """Well-formed, plausible states and commands from a process that lacks the run secret: the lockstep run
    still equals the reference bit for bit (to 1e-9), and every attempt is counted."""
    sc = R.scenario("tc-general-so3-ring", n_agents=4, duration_s=2.0, seed=SEED)
    endpoint = free_tcp_endpoint()
    proc, out = _spawn(sc, tmp_path, "--clock", "lockstep", "--run-id", "forge-test", "--listen", endpoint)
    lines = _Lines(proc)
    keys = Keys("forge-test")
    forger = Channel(State, secret=b"not the run secret, sixteen+ bytes")
    sent = 0
    try:
        lines.wait_for("coordinator: start", timeout=60)
        with open_session(ZenohOptions(mode="peer", connect=[endpoint])) as s:
            with LivelinessWatcher(s, keys.alive_all()) as watcher:
                watcher.wait_alive([keys.alive("world")] + [keys.alive("agent", k) for k in range(4)], timeout=20)
            for tick in range(0, 200, 2):
                for k in range(4):
                    big = flat(np.eye(3))
                    s.put(keys.state(k), forger.encode(State(v=V, agent=k, tick=tick, t_s=tick * 0.01, stamp_ns=0,
                                                             seq=tick, g=big, aux=(5.0, 5.0, 5.0), xi=(0.0,) * 3),
                                                       key=keys.state(k)))
                    s.put(keys.cmd(k), forger.encode(Cmd(v=V, agent=k, tick=tick, seq=tick, xi=(3.0, 0.0, 0.0),
                                                         used=()), key=keys.cmd(k)))
                    sent += 2
        assert proc.wait(timeout=120) in (0, 1), lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    _, summary = assert_matches_reference(sc, out)
    bad = {who: sum(n for k, n in rej.items() if "bad signature" in k) for who, rej in summary["rejected"].items()}
    print(f"sent {sent} forged messages; rejected as bad signature: {bad}")
    assert bad.get("world", 0) > 0 and bad.get("coordinator", 0) > 0
    assert sum(v for w, v in bad.items() if w.startswith("agent/")) > 0


def test_two_runs_on_one_zenoh_network_do_not_cross(tmp_path):
    """Two lockstep runs at once, their processes meshed into one zenoh network: each equals its reference."""
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    a_dir.mkdir()
    b_dir.mkdir()
    sc_a = R.scenario("se2-steering-switch", graph="switch", n_agents=4, duration_s=1.5, seed=SEED)
    sc_b = R.scenario("se2-steering-switch", graph="switch", n_agents=4, duration_s=1.5, seed=SEED + 1)
    endpoint = free_tcp_endpoint()
    pa, out_a = _spawn(sc_a, a_dir, "--run-id", "iso-a", "--listen", endpoint)
    la = _Lines(pa)
    pb, out_b = _spawn(sc_b, b_dir, "--run-id", "iso-b", "--connect", endpoint)
    lb = _Lines(pb)
    try:
        assert pa.wait(timeout=180) in (0, 1), la.text()
        assert pb.wait(timeout=180) in (0, 1), lb.text()
    finally:
        for p in (pa, pb):
            if p.poll() is None:
                p.kill()
    for sc, out in ((sc_a, out_a), (sc_b, out_b)):
        _, summary = assert_matches_reference(sc, out)
        assert not any("bad signature" in k for rej in summary["rejected"].values() for k in rej), summary["rejected"]


def test_a_process_without_the_secret_refuses_to_start_with_a_clear_error(tmp_path):
    path = R.write(R.scenario("lic-se2-ring", n_agents=2, duration_s=1.0), tmp_path)
    env = R.env(tmp_path)
    env.pop("LIESWARM_SECRET", None)
    proc = subprocess.run(R.swarm_cmd("agent", "--id", "0", str(path), "--run-id", "nosecret",
                                      "-e", free_tcp_endpoint()),
                          capture_output=True, text=True, timeout=60, env=env, cwd=R.ROOT)
    assert proc.returncode == 2, proc.stderr
    assert "LIESWARM_SECRET" in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr

