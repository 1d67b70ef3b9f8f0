"""Isolation between runs and authentication of every message (real processes, real zenoh)."""

from __future__ import annotations

import json
import shutil
import subprocess

import msgspec
import numpy as np
import pytest

from swarm.transport import LivelinessWatcher, ZenohOptions, free_tcp_endpoint, open_session
from swarm.wire import SCHEMA_VERSION, Channel, CmdRows, Keys, StateRows, States
from tests import _runs as R
from tests import _support as S
from tests._support import assert_matches_reference

V = SCHEMA_VERSION  # every message below is of the current schema unless a test says otherwise

SEED = 20261213


@pytest.mark.integration
def test_a_foreign_process_without_the_secret_changes_nothing(tmp_path):
    """Well-formed, plausible states and commands from a process that lacks the run secret: the lockstep run
    still equals the reference bit for bit (to 1e-9), and every attempt is counted."""
    sc = R.scenario("tc-general-so3-ring", n_agents=4, duration_s=2.0, seed=SEED)
    endpoint = free_tcp_endpoint()
    proc, out = S.spawn(sc, tmp_path, "--clock", "lockstep", "--run-id", "forge-test", "--listen", endpoint,
                       "--no-record")
    lines = S.Lines(proc)
    keys = Keys("forge-test")
    forger = Channel(States, secret=b"not the run secret, sixteen+ bytes")
    sent = 0
    try:
        lines.wait_for("coordinator: start", timeout=60)
        with open_session(ZenohOptions(mode="peer", connect=[endpoint])) as s:
            with LivelinessWatcher(s, keys.alive_all()) as watcher:
                watcher.wait_alive([keys.alive("world")] + [keys.alive("agent", k) for k in range(4)], timeout=20)
            for tick in range(0, 200, 2):
                for k in range(4):
                    block, one = f"{k}-{k}", np.array([k])
                    state = StateRows(tick, tick * 0.01, 0, one, np.array([tick]), np.eye(3)[None],
                                      np.full((1, 3), 5.0), np.zeros((1, 3)))
                    s.put(keys.states(block), forger.encode(state, key=keys.states(block)))
                    cmd = CmdRows(tick, tick, one, np.array([[3.0, 0.0, 0.0]]), np.zeros(1, int), np.zeros(0, int))
                    s.put(keys.cmds(block), forger.encode(cmd, key=keys.cmds(block)))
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


@pytest.mark.integration
def test_two_runs_on_one_zenoh_network_do_not_cross(tmp_path):
    """Two lockstep runs at once, their processes meshed into one zenoh network: each equals its reference."""
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    a_dir.mkdir()
    b_dir.mkdir()
    sc_a = R.scenario("se2-steering-switch", graph="switch", n_agents=4, duration_s=1.5, seed=SEED)
    sc_b = R.scenario("se2-steering-switch", graph="switch", n_agents=4, duration_s=1.5, seed=SEED + 1)
    endpoint = free_tcp_endpoint()
    # two hosted blocks of two agents a run: states still cross processes, with half the start-ups
    pa, out_a = S.spawn(sc_a, a_dir, "--run-id", "iso-a", "--listen", endpoint, "--agents-per-process", "2",
                        "--no-record")
    la = S.Lines(pa)
    pb, out_b = S.spawn(sc_b, b_dir, "--run-id", "iso-b", "--connect", endpoint, "--agents-per-process", "2",
                        "--no-record")
    lb = S.Lines(pb)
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



def _tls_material(d) -> dict:
    """A throwaway CA and one certificate for 127.0.0.1 signed by it (EC keys: milliseconds to make)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    f = {name: str(d / f"{name}.pem") for name in ("ca", "ca-key", "node", "node-key")}
    (d / "node.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for cmd in (["req", "-x509", *ec, "-keyout", f["ca-key"], "-out", f["ca"], "-days", "1", "-subj", "/CN=test-ca"],
                ["req", *ec, "-keyout", f["node-key"], "-out", str(d / "node.csr"), "-subj", "/CN=localhost"],
                ["x509", "-req", "-in", str(d / "node.csr"), "-CA", f["ca"], "-CAkey", f["ca-key"],
                 "-CAcreateserial", "-out", f["node"], "-days", "1", "-extfile", str(d / "node.ext")]):
        subprocess.run(["openssl", *cmd], check=True, capture_output=True, timeout=30)
    return f


@pytest.mark.integration
@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make a throwaway CA")
def test_a_lockstep_run_over_tls_coordinates_and_a_client_without_the_ca_is_refused(tmp_path):
    """`swarm run --listen tls/… --zenoh-config FILE`: every process (coordinator, world, agents, a fault command)
    joins over TLS only — the config allows no other protocol — and the run coordinates; a zenoh client that
    lacks the CA cannot connect."""
    import zenoh

    tls = _tls_material(tmp_path)
    config = tmp_path / "tls.json5"
    config.write_text(json.dumps({"transport": {"link": {"protocols": ["tls"], "tls": {
        "root_ca_certificate": tls["ca"], "listen_private_key": tls["node-key"], "listen_certificate": tls["node"]}}}}))
    # lockstep: the run is the reference's, below eps = 1e-2 from 3.27 s
    sc = R.scenario("tc-general-so3-ring", n_agents=4, duration_s=5.0, seed=SEED)
    sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, eps=1e-2))
    endpoint = "tls/127.0.0.1:" + free_tcp_endpoint().rsplit(":", 1)[1]
    proc, out = S.spawn(sc, tmp_path, "--clock", "lockstep", "--run-id", "tls-run", "--listen", endpoint,
                       "--zenoh-config", str(config), "--no-record")
    lines = S.Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=60)
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_session(ZenohOptions(mode="client", connect=[endpoint])).close()  # the system's CAs only
        # the fault commands take the same file: a no-op heal, acknowledged over TLS
        ack = subprocess.run(R.swarm_cmd("heal", "--run", str(out), "--zenoh-config", str(config)), capture_output=True,
                             text=True, timeout=60, env=R.env(tmp_path), cwd=R.ROOT)
        assert ack.returncode == 0 and ack.stdout.startswith("ok: heal every link"), ack.stdout + ack.stderr
        assert proc.wait(timeout=120) == 0, lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    _, summary = R.load(out)
    assert summary["convergence"]["coordinated"], summary["convergence"]
    assert summary["ticks"] == sc.n_steps and summary["failure"] is None
    logs = "".join(p.read_text() for p in (out / "logs").iterdir())
    assert "Traceback" not in logs, logs


def test_zenoh_config_that_does_not_exist_is_a_one_line_error(tmp_path, free_endpoint, run_secret):
    path = R.write(R.scenario("lic-se2-ring", n_agents=2, duration_s=1.0), tmp_path)
    ep = free_endpoint
    missing = ("--zenoh-config", str(tmp_path / "missing.json5"))
    commands = [("run", str(path), "--out", str(tmp_path / "run"), *missing),
                ("heal", "--run", "x", "-e", ep, *missing),
                ("world", str(path), "--run-id", "x", "-e", ep, *missing),
                ("agent", "--id", "0", str(path), "--run-id", "x", *missing),
                ("agent", "--ids", "0-1", str(path), "--run-id", "x", *missing)]
    for proc in S.swarm_all(tmp_path, commands, env=R.env(tmp_path) | {"LIESWARM_SECRET": run_secret},
                            timeout=60):
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert "--zenoh-config: no file" in proc.stderr and "missing.json5" in proc.stderr, proc.stderr


def test_a_fault_command_to_a_run_that_has_ended_is_a_one_line_error(tmp_path, free_endpoint, run_secret):
    """A run's run.json outlives it: `swarm heal --run DIR` after its end finds nobody at the endpoint it names."""
    out = tmp_path / "ended"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"run_id": "ended", "endpoint": free_endpoint, "secret": run_secret}))
    named, by_endpoint = S.swarm_all(tmp_path, [("heal", "--run", str(out)), ("kill", "1", "--run", "ended", "-e",
                                                                               free_endpoint)],
                                     env=R.env(tmp_path) | {"LIESWARM_SECRET": run_secret}, timeout=60)
    for proc in (named, by_endpoint):
        assert proc.returncode == 3 and proc.stderr.count("\n") == 1, proc.stderr
        assert f"nothing answers at {free_endpoint}: run ended has ended" in proc.stderr, proc.stderr


def test_a_client_node_whose_endpoint_nobody_serves_is_a_one_line_error(tmp_path, free_endpoint, run_secret):
    """`swarm world|agent -m client -e ENDPOINT` with nothing there: exit 3, one line, not zenoh's traceback."""
    path = str(R.write(R.scenario("lic-se2-ring", n_agents=2, duration_s=1.0), tmp_path))
    client = ("--run-id", "x", "-m", "client", "-e", free_endpoint)
    for proc in S.swarm_all(tmp_path, [("world", path, *client), ("agent", "--id", "0", path, *client),
                                       ("agent", "--ids", "0-1", path, *client)],
                            env=R.env(tmp_path) | {"LIESWARM_SECRET": run_secret}, timeout=60):
        assert proc.returncode == 3 and proc.stderr.count("\n") == 1, proc.stderr
        assert f"nothing answers at {free_endpoint}" in proc.stderr, proc.stderr
