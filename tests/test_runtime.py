"""The distributed runtime: world + agents + coordinator as real processes over real zenoh (loopback,
multicast off, free ports)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim_world import run_reference
from swarm.scenario import GainsSpec
from tests import _runs as R
from tests import _support as S
from tests._support import LAW_SCENARIOS, assert_matches_reference

SEED = 20261213
print(f"test_runtime seed {SEED}")

@pytest.mark.integration
def test_lockstep_equals_reference_across_processes(tmp_path):
    """One agent per process, states and commands over zenoh: the lockstep run is the reference swarm to 1e-9,
    every state sent arrived, none dropped. Every law, graph, channel model and scripted fault is checked alike
    on the memory bus (tests/test_in_process.py); this is the same claim with the transport in the loop."""
    sc = R.scenario(LAW_SCENARIOS["se3_steering_helical"], graph="switch", n_agents=6, duration_s=1.0, seed=SEED)
    proc, out = R.run(sc, tmp_path, "--clock", "lockstep", "--no-record")
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr  # 1 = ran fine, not yet coordinated after 1 s
    _, summary = assert_matches_reference(sc, out)
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    assert set(summary["exit_codes"]) == {"world", *(f"agent-{k}" for k in range(6))}
    links = summary["links"]
    assert links and all(link["dropped_zenoh"] == 0 and link["received"] == link["sent"] for link in links)
    assert summary["counters_missing"] == [] and summary["zenoh_topology"] == "peer"


@pytest.mark.integration
def test_lockstep_equals_reference_through_a_router(tmp_path):
    sc = R.scenario("se2-steering-switch", graph="switch", n_agents=6, duration_s=1.0, seed=SEED)
    # two hosted blocks of three agents: states still cross processes through the router, with fewer start-ups
    proc, out = R.run(sc, tmp_path, "--clock", "lockstep", "--zenoh-topology", "router", "--agents-per-process", "3",
                      "--no-record")
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    _, summary = assert_matches_reference(sc, out)
    assert summary["zenoh_topology"] == "router"


REALTIME = [  # four agents at k_c = k_p = 3: the reference is below eps = 1e-2 from 3.3 s (SE(2)) and 2.2 s (SE(3)),
    # ≥ 1.5× that of wall time; SO(3) coordinates in realtime in test_hosted.py's realtime run
    ("tc-biinvariant-se2-ring", {"n_agents": 4, "duration_s": 5.0}),
    ("tc-general-se3-ring", {"n_agents": 4, "duration_s": 3.5}),
]


@pytest.mark.realtime
@pytest.mark.integration
@pytest.mark.parametrize(("name", "overrides"), REALTIME, ids=[n for n, _ in REALTIME])
def test_realtime_coordinates(name, overrides, tmp_path):
    import msgspec

    sc = R.scenario(name, seed=SEED, gains=GainsSpec(k_c=3.0, k_p=3.0), **overrides)
    sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, eps=1e-2))
    proc, out = R.run(sc, tmp_path, "--clock", "realtime", "--no-record")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tr, summary = R.load(out)
    assert summary["convergence"]["coordinated"]
    ref = run_reference(sc)
    # the same limit behaviour as the reference, within what wall-clock scheduling jitter allows
    assert summary["ticks"] == sc.n_steps
    assert np.isfinite(tr.g).all() and np.isfinite(tr.aux).all()
    assert tr.adjacency.sum() > 0.9 * ref.adjacency.sum()


@pytest.mark.realtime
@pytest.mark.integration
def test_sigkilled_agent_is_reported_within_a_second_and_the_rest_go_on(tmp_path):
    # killed as the run starts and lost within a second: 2.5 s leave the others 150 ticks and more to go on
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=6, duration_s=2.5, seed=SEED)
    proc, out = S.spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "kill-test", "--no-record")
    lines = S.Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=60)
        pid = S.agent_pid("kill-test", 2)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        t_seen = lines.wait_for("agent/2: lost", timeout=10)
        print(f"SIGKILL → reported in {1000 * (t_seen - t_kill):.0f} ms")
        assert t_seen - t_kill < 1.0
        assert proc.wait(timeout=60) in (0, 1), lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    assert summary["ticks"] == sc.n_steps
    assert any(e["kind"] == "lost" and e["source"] == "agent/2" for e in summary["events"])
    # the dead agent stopped moving; the others kept going
    late = tr.g[-50:]
    assert np.allclose(late[:, 2], late[0, 2])
    assert not np.allclose(late[:, 0], late[0, 0])
    assert R.processes_of("kill-test") == []


# what `swarm run` shows on its status line: [bar] NN.N% t=  T.TTs  agents k/N  R msg/s  E_xx e.ee±xx
STATUS = re.compile(r"\[[#.]{24}\]\s+(?P<pct>\d+\.\d)% t=\s*(?P<t>\d+\.\d\d)s  agents (?P<alive>\d+)/(?P<n>\d+)"
                    r"\s+(?P<rate>\d+) msg/s  (?P<metric>E_[A-Za-z]+) (?P<err>\d\.\d\de[-+]\d+)")


def assert_status_shows_the_run(frames: list[re.Match], sc, tr, summary) -> None:
    """Each status line: progress and t agree, and the error is the verdict's own metric (same norm, same
    target) at a tick near the t it shows."""
    from swarm.report import error_series

    assert frames
    series = error_series(sc, tr)[summary["convergence"]["target"]]
    for f in frames:
        t, pct = float(f["t"]), float(f["pct"])
        assert abs(t - pct / 100 * sc.duration_s) <= 0.001 * sc.duration_s + 0.01, f[0]
        assert f["metric"] == summary["convergence"]["target"] and int(f["n"]) == sc.n_agents, f[0]
        near = series[np.abs(tr.t - t) <= 0.5]
        assert np.isclose(near, float(f["err"]), rtol=6e-3).any(), (f[0], near.min(), near.max())


class _Tty:
    """`swarm run` with a pseudo-terminal as its controlling terminal, as at a user's shell: its live status line
    is drawn for a terminal, and ^C typed into it is the terminal's SIGINT to its foreground process group (the
    coordinator alone: the children run in sessions of their own)."""

    # the child becomes a session leader (start_new_session), takes the terminal on its stdin as its controlling
    # one, and only then is the coordinator
    _TAKE_TTY = ("import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
                 "os.execv(sys.argv[1], sys.argv[1:])")

    def __init__(self, cmd: list[str], **popen):
        master, slave = os.openpty()
        self.proc = subprocess.Popen([sys.executable, "-c", self._TAKE_TTY, *cmd], stdin=slave, stdout=slave,
                                     stderr=slave, start_new_session=True, **popen)
        os.close(slave)
        self.master, self.raw = master, ""
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:  # EIO: every process holding the terminal has exited
                chunk = b""
            if not chunk:
                os.close(self.master)
                return
            with self.cond:
                self.raw += chunk.decode(errors="replace")
                self.cond.notify_all()

    def wait_for(self, pattern: str, *, timeout: float, after: int = 0) -> re.Match:
        """The first match of the regex in the output from character `after` on, waiting for it to appear."""
        rx = re.compile(pattern)
        with self.cond:
            ok = self.cond.wait_for(lambda: rx.search(self.raw, after), timeout=timeout)
            assert ok, f"no {pattern!r} within {timeout} s:\n{self.text()}"
            return rx.search(self.raw, after)

    def ctrl_c(self):
        os.write(self.master, b"\x03")

    def text(self) -> str:
        return self.raw.replace("\r\x1b[K", "\n").replace("\r\n", "\n")


def _send_outside_c(endpoint: str, out, sc, *, agent: int, times: int) -> str:
    """A command from a participant holding the run secret: finite, for a tick still to come and with a sequence
    number above the agent's own, so that only the world's check of the actuation set C keeps it from the pose —
    and it is outside C. Returns the key it went on, once the world has run on for a second after it."""
    import json

    from swarm.transport import LivelinessWatcher, ZenohOptions, declare_publisher, open_session
    from swarm.wire import Channel, CmdRows, Cmds, Keys

    act = sc.build_law().actuation
    xi = next(act.a + e for e in np.eye(len(act.a)) if act.residual(act.a + e) > 0.5)
    last = sc.n_steps - 1
    keys = Keys(json.loads((out / "run.json").read_text())["run_id"])
    key = keys.cmds(f"{agent}-{agent}")  # a single agent: the block K-K
    secret = bytes.fromhex(json.loads((out / "run.json").read_text())["secret"])
    payload = Channel(Cmds, secret=secret).encode(CmdRows(last, last, np.array([agent]), xi[None], np.zeros(1, int),
                                                          np.zeros(0, int)), key=key)
    heard, more = [0], threading.Condition()

    def on_tick(_sample):
        with more:
            heard[0] += 1
            more.notify_all()

    with open_session(ZenohOptions(mode="peer", connect=[endpoint])) as s:
        sub = s.declare_subscriber(keys.world_tick, on_tick)
        with LivelinessWatcher(s, keys.alive_all()) as watcher:
            watcher.wait_alive([keys.alive("world")], timeout=20)  # its subscribers are declared: it hears us
        pub = declare_publisher(s, key, congestion="block")
        for _ in range(times):
            pub.put(payload)
        with more:
            n0 = heard[0]
            assert more.wait_for(lambda: heard[0] >= n0 + round(1.0 / sc.dt_s), timeout=30), "the world stopped"
        pub.undeclare()
        sub.undeclare()
    print(f"sent {times} signed commands ξ = {xi.tolist()} (residual from C {act.residual(xi):.2f}) on {key}")
    return key


@pytest.mark.integration
@pytest.mark.parametrize("how", ["SIGTERM", "ctrl-c"])
def test_sigterm_or_ctrl_c_stops_everything_cleanly(how, tmp_path):
    """`swarm run` at a terminal, stopped by SIGTERM or by ^C typed into that terminal: exit 130, every child
    exits 0, no process is left. Meanwhile the live status line shows the run, and a signed, finite command
    outside the under-actuated steering agents' set C is rejected, counted under its own reason, never applied."""
    import msgspec

    from sim_world._dynamics import integrate
    from swarm.transport import free_tcp_endpoint

    sc = R.scenario("se2-steering-switch", n_agents=4, duration_s=30.0, seed=SEED)
    sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, length_scale_m=2.0))
    endpoint, out = free_tcp_endpoint(), tmp_path / "run"
    run_id = f"term-test-{how}"  # the two cases may run at once on two workers: each counts its own processes
    tty = _Tty(R.swarm_cmd("run", str(R.write(sc, tmp_path)), "--out", str(out), "--clock", "realtime",
                           "--run-id", run_id, "--listen", endpoint, "--no-ghost"),
               env=R.env(tmp_path), cwd=R.ROOT)
    proc = tty.proc
    try:
        started = tty.wait_for("coordinator: start", timeout=60).end()
        children = [pid for pid in R.processes_of(run_id) if pid != proc.pid]
        assert len(children) == 5  # the world and four agents
        key = _send_outside_c(endpoint, out, sc, agent=1, times=20)
        tty.wait_for(r"t=\s*[1-9]\d*\.\d\ds  agents 4/4 ", timeout=30, after=started)  # a second or more in
        if how == "ctrl-c":
            tty.ctrl_c()
        else:
            proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130, tty.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    assert summary["failure"] == "interrupted"
    assert set(summary["exit_codes"].values()) == {0}, summary["exit_codes"]
    assert R.processes_of(run_id) == []
    # the terminal's status line: redrawn in place, progress only forward, the whole swarm alive
    frames = list(STATUS.finditer(tty.raw, started))
    print(f"{len(frames)} status frames, the last: {frames[-1][0]!r}")
    assert len(frames) >= 5 and "\r\x1b[K" + frames[-1][0] in tty.raw
    pct = [float(f["pct"]) for f in frames]
    assert pct == sorted(pct) and float(frames[-1]["t"]) <= len(tr.t) * sc.dt_s + 1e-9
    assert all(f["alive"] == "4" for f in frames), [f[0] for f in frames if f["alive"] != "4"]
    # the coordinator hears the world's tick and four states per step; a loaded host may lag, not invent
    expected = (sc.n_agents + 1) / sc.dt_s
    rate = np.median([int(f["rate"]) for f in frames if float(f["t"]) >= 1.0])
    assert 0.25 * expected <= rate <= 1.5 * expected, (rate, expected)
    assert_status_shows_the_run(frames, sc, tr, summary)
    # the command outside C: rejected on its own count by the world, and no applied velocity ever left C
    act = sc.build_law().actuation
    world = summary["rejected"].get("world", {})
    assert world.get(f"{key} [outside actuation set C]") == 20, world
    assert act.residual(tr.xi).max() <= 1e-9
    G, step = sc.lie_group(), np.flatnonzero(np.diff(np.rint(tr.t / sc.dt_s)) == 1)
    np.testing.assert_allclose(integrate(G, tr.g[step], tr.xi[step], dt_s=sc.dt_s), tr.g[step + 1], atol=1e-9)


@pytest.mark.integration
def test_clean_completion_leaves_no_process_behind(tmp_path):
    """Without --out or --run-id: runs/<run-id>/ under the working directory holds the whole run, the status
    line's last word is the finished run, the latency percentiles are real and every link is accounted for."""
    import msgspec

    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=0.5, seed=SEED)
    # not the default norm: the status line must use the verdict's length scale
    sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, length_scale_m=2.0))
    proc, out = R.run(sc, tmp_path, default_out=True)
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    run_id = out.name
    assert out.parent == tmp_path / "runs" and re.fullmatch(rf"{sc.name}-\d{{8}}-\d{{6}}-[0-9a-f]{{4}}", run_id), out
    assert {"trajectory.npz", "summary.json", "recording.rrd", "logs"} <= {p.name for p in out.iterdir()}
    tr, summary = R.load(out)
    assert summary["run_id"] == run_id and summary["ticks"] == sc.n_steps
    assert set(summary["exit_codes"].values()) == {0}
    assert R.processes_of(run_id) == []
    assert (out / "logs" / "world.log").exists() and (out / "logs" / "agent-3.log").exists()
    # not a terminal: the status line is logged every 5 s (none in so short a run, unless a loaded host made
    # the start-up slow) and once at the end
    frames = [m for m in map(STATUS.search, proc.stderr.splitlines()) if m]
    assert frames and "\n\n" not in proc.stderr, proc.stderr  # and no blank line where the bar was cleared
    end = frames[-1]
    assert end["pct"] == "100.0" and end["alive"] == "4" and int(end["rate"]) > 0, end[0]
    assert_status_shows_the_run(frames, sc, tr, summary)
    # every in-edge of the ring, lockstep on loopback: each state sent arrived, none dropped
    ring = {(j, k) for k in range(4) for j in ((k - 1) % 4, (k + 1) % 4)}
    links = summary["links"]
    assert {(lk["src"], lk["dst"]) for lk in links} == ring, links
    for lk in links:
        assert lk["sent"] == lk["received"] >= sc.n_steps and lk["dropped_zenoh"] == lk["dropped_channel"] == 0, lk
    lat = summary["latency_ms"]
    print(f"state latency agent→agent: {lat}")
    values = [lat[q] for q in ("p50", "p90", "p99", "max")]
    assert np.isfinite(values).all() and 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"], lat
    assert lat["max"] <= 1e3 * summary["wall_s"], lat  # a state cannot take longer to arrive than the run lasted
    assert 0 < lat["n"] <= sum(lk["received"] for lk in links), lat


def test_a_child_that_failed_fails_the_run_but_a_robot_that_died_does_not():
    from coordinator._run import failed_children

    codes = {"world": 0, "agent-0": 0, "agent-1": -9, "agent-2": 1, "agent-3": -15, "agents-4-5": -9}
    # agent 1 was SIGKILLed mid-run and the swarm saw it go: an event of the run (the rest went on)
    # agent 2 exited 1 by itself (an error); agent 3 had to be signalled at the stop; a hosted block died
    assert failed_children(codes, lost_agents={1, 2}) == {"agent-2": 1, "agent-3": -15, "agents-4-5": -9}
    assert failed_children(codes, lost_agents=set()) == {"agent-1": -9, "agent-2": 1, "agent-3": -15,
                                                        "agents-4-5": -9}


def test_swarm_run_takes_zenohs_usual_flags_and_hands_scouting_to_every_child():
    from coordinator.cli import _build_parser

    args = _build_parser().parse_args(["run", "-l", "tcp/127.0.0.1:7447", "-e", "tcp/10.0.0.2:7447", "-e",
                                       "tcp/10.0.0.3:7447", "--multicast-scouting", "--zenoh-config", "z.json5"])
    assert (args.listen, args.connect, args.multicast_scouting, args.zenoh_config) == (
        "tcp/127.0.0.1:7447", ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"], True, "z.json5")
    assert _build_parser().parse_args(["run"]).multicast_scouting is False  # off unless asked for


def test_swarm_run_without_a_scenario_runs_the_default_one(monkeypatch):
    """`swarm run` alone: the default scenario, with every other choice left to the run (its clock, runs/<run-id>/,
    peer zenoh). The run itself is taken over here: the default takes most of a minute."""
    from coordinator import RecordingOptions, TopologyOptions, _run, cli
    from swarm.scenario import load_scenario

    given = {}

    def run_swarm(sc, **options):
        given.update(options, scenario=sc)
        return _run.RunResult("run-id", Path("runs/run-id"), 0, True)

    monkeypatch.setattr(_run, "run_swarm", run_swarm)
    assert cli.main(["run"]) == 0
    assert given.pop("scenario") == load_scenario(cli.DEFAULT_SCENARIO)
    assert given["clock"] is None and given["out_dir"] is None and given["run_id"] is None, given
    topology, recording = given["topology"], given["recording"]
    assert topology == TopologyOptions(), topology  # peer zenoh, not external, one agent per process, …
    assert topology.zenoh_topology == "peer" and not topology.external and topology.agents_per_process == 1
    assert recording == RecordingOptions() and recording.record and recording.ghost, recording


def test_the_default_scenario_coordinates_within_its_duration_and_says_so(tmp_path, capsys):
    """What `swarm run` with no argument ends with, from the in-process reference (a lockstep run equals it to
    1e-9, test_lockstep_equals_reference): the verdict table, coordinated before the end, in under a minute of
    sim time — the run a user sees first."""
    import json

    from coordinator import cli
    from swarm.scenario import load_scenario

    sc = load_scenario(cli.DEFAULT_SCENARIO)
    assert sc.duration_s < 60.0
    assert cli.main(["reference", cli.DEFAULT_SCENARIO, "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    print(text)
    summary = json.loads((tmp_path / "summary.json").read_text())["convergence"]
    assert summary["coordinated"] and summary["t_coordinated_s"] < sc.duration_s, summary
    target, eps = summary["target"], summary["eps"]
    verdict = re.search(rf"^COORDINATED: {target} < {eps:g} from t = ([\d.]+) s$", text, re.M)
    assert verdict and float(verdict[1]) == pytest.approx(summary["t_coordinated_s"], abs=0.01), text
    table = re.search(rf"^metric +E\(0\) +E\(end\) .*\n-[- ]+\n(?:.*\n)*?{target} +(\S+) +(\S+) ", text, re.M)
    assert table and float(table[2]) < eps <= float(table[1]), text  # the table's row says the same
    assert re.search(r"^delivered graph: uniformly connected", text, re.M), text
