"""What test modules share and is not a fixture (tests/conftest.py has those; no test module imports another): the
claim tables the lockstep ≡ reference tests run over, the reference oracle, the real-process helpers (the CLI,
`swarm run` in the background with its output read as it comes, its processes found in /proc, its world ticks
followed over zenoh) and the in-process live-run harness. tests/_runs.py runs a scenario and reads a run back."""

from __future__ import annotations

import ast
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np

from coordinator import RunResult, ThreadLauncher, run_in_process
from coordinator._faults import ask_coordinator
from sim_world import run_reference
from swarm.scenario import Scenario
from swarm.trajectory import Trajectory
from swarm.wire import SCHEMA_VERSION, Channel, Fault, Keys, channels_for
from tests import _runs as R

# -- the claim tables ------------------------------------------------------------------------------------------

LAW_SCENARIOS = {
    "ric": "ric-se3-ring",
    "lic": "lic-se2-ring",
    "tc_general": "tc-general-se3-ring",
    "tc_biinvariant": "so3-underactuated-b-ring",
    "lic_underactuated": "lic-underactuated-se2-switch",
    "se3_steering_linear": "se3-steering-linear-switch",
    "se3_steering_helical": "se3-steering-helical-switch",
    "se2_steering": "se2-steering-switch",
    "se2_circle_estimator": "se2-circle-estimator-switch",
}

CHANNELS = {
    "bursty-loss-delay-jitter": {"channel": {"burst": {"p_enter": 0.1, "p_exit": 0.3}, "delay_ms": 20.0,
                                             "jitter_ms": 10.0}},
    "bernoulli-lognormal-compensated": {"channel": {"loss": 0.3, "delay_ms": 30.0, "jitter_ms": 15.0,
                                                    "delay_dist": "lognormal", "compensate_delay": True}},
    "markov-links-scripted-faults": {
        "graph": {"kind": "ring", "schedule": {"kind": "markov", "mean_up_s": 0.3, "mean_down_s": 0.1}},
        "events": [{"t_s": 0.2, "action": "fail", "edge": [0, 1], "for_s": 0.3},
                   {"t_s": 0.5, "action": "partition", "groups": [[0, 1, 2], [3, 4, 5]], "for_s": 0.2},
                   {"t_s": 0.4, "action": "kill", "agent": 4}],
        "channel": {"blackouts_s": [[0.6, 0.7]], "loss": 0.1}},
}

# scripted `link` events, each in a window where its link's class of the switching digraph (dwell 0.3 s) is on
LINK_EVENTS = [{"t_s": 0.05, "action": "link", "edge": [0, 1], "loss": 0.5, "delay_ms": 20.0, "jitter_ms": 15.0},
               {"t_s": 0.2, "action": "link", "edge": [0, 1], "loss": 0.0},  # patch again: the delay stays
               {"t_s": 0.4, "action": "link", "edge": [1, 2], "loss": 0.4},
               {"t_s": 0.65, "action": "link", "edge": [2, 3], "delay_ms": 30.0, "jitter_ms": 10.0}]


def with_raw(sc: Scenario, raw: dict) -> Scenario:
    """The scenario with top-level tables replaced by `raw` (as a scenario file would give them)."""
    return msgspec.convert(msgspec.to_builtins(sc) | raw, Scenario)


# -- the oracle ------------------------------------------------------------------------------------------------


def assert_equals_reference(sc: Scenario, tr: Trajectory, summary: dict) -> tuple[Trajectory, dict]:
    """A lockstep run is the reference swarm to 1e-9: poses, commands, aux, delivered adjacency, alive, time."""
    ref = run_reference(sc)
    assert summary["ticks"] == sc.n_steps and tr is not None
    for name in ("g", "xi", "aux"):
        live, want = getattr(tr, name), getattr(ref, name)
        np.testing.assert_array_equal(np.isnan(live), np.isnan(want))  # NaN: the aux of an agent that died
        err = np.nanmax(np.abs(live - want))
        assert err <= 1e-9, f"{name}: lockstep differs from the reference by {err:.3g}"
    np.testing.assert_array_equal(tr.adjacency, ref.adjacency)
    np.testing.assert_array_equal(tr.alive, ref.alive)
    np.testing.assert_allclose(tr.t, ref.t, atol=1e-12)
    return tr, summary


def assert_matches_reference(sc: Scenario, out: Path) -> tuple[Trajectory, dict]:
    """assert_equals_reference on the run directory a `swarm run` wrote."""
    return assert_equals_reference(sc, *R.load(out))


# -- real processes --------------------------------------------------------------------------------------------


def swarm(tmp_path: Path, *args: str, cwd: Path | None = None, env: dict | None = None,
          timeout: float = 120.0) -> subprocess.CompletedProcess:
    """One `swarm …` command, to its end: its own config directory under tmp_path, run from tmp_path unless `cwd`
    says otherwise (so that nothing a command writes by default lands in the repository)."""
    return subprocess.run(R.swarm_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          env=env or R.env(tmp_path), cwd=cwd or tmp_path)


def swarm_all(tmp_path: Path, commands: list[tuple[str, ...]], *, env: dict | None = None,
              timeout: float = 120.0) -> list[subprocess.CompletedProcess]:
    """Several `swarm …` commands that do not depend on each other, started together (each pays an interpreter's
    start-up: side by side on two cores, not one after the other); their results in the order given."""
    procs = [subprocess.Popen(R.swarm_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env or R.env(tmp_path), cwd=tmp_path) for args in commands]
    try:
        outs = [p.communicate(timeout=timeout) for p in procs]
    finally:
        kill_if_running(*procs)
    return [subprocess.CompletedProcess(p.args, p.returncode, out, err)
            for p, (out, err) in zip(procs, outs, strict=True)]


def acked(tmp_path: Path, out: Path, *args: str) -> str:
    """A fault command through the CLI to the run writing `out`: its acknowledgement, asserted `ok: …` (exit 0)."""
    ack = swarm(tmp_path, *args, "--run", str(out), timeout=60)
    assert ack.returncode == 0 and ack.stdout.startswith("ok: "), ack.stdout + ack.stderr
    return ack.stdout


def spawn(sc: Scenario, tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path]:
    """`swarm run` in the background into tmp_path/run, its stdout and stderr on one pipe (read it with Lines)."""
    out = tmp_path / "run"
    return subprocess.Popen(R.swarm_cmd("run", str(R.write(sc, tmp_path)), "--out", str(out), *args),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=R.env(tmp_path),
                            cwd=R.ROOT), out


def interrupt(proc: subprocess.Popen, lines: Lines, *, timeout: float = 60.0) -> None:
    """^C to a `swarm run` kept going until the test saw what it waited for: exit 130, everything written."""
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=timeout) == 130, lines.text()


class Lines:
    """Reads a process's output on a thread; `wait_for` blocks on a matching line (no sleeps)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[tuple[float, str]] = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self.thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            with self.cond:
                self.lines.append((time.monotonic(), line.rstrip()))
                self.cond.notify_all()

    def wait_for(self, text: str, *, timeout: float) -> float:
        """The monotonic time the first line containing `text` was read, waiting for it to come."""
        with self.cond:
            ok = self.cond.wait_for(lambda: any(text in ln for _, ln in self.lines), timeout=timeout)
            assert ok, f"no line containing {text!r} within {timeout} s:\n" + "\n".join(ln for _, ln in self.lines)
            return next(t for t, ln in self.lines if text in ln)

    def text(self) -> str:
        return "\n".join(ln for _, ln in self.lines)


def _cmdline(pid: int) -> list[bytes]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:  # gone meanwhile
        return []


def agent_pid(run_id: str, k: int) -> int:
    """The PID of the run's `swarm agent --id K` process."""
    for pid in R.processes_of(run_id):
        cmd = _cmdline(pid)
        if b"agent" in cmd and b"--id" in cmd and cmd[cmd.index(b"--id") + 1] == str(k).encode():
            return pid
    raise AssertionError(f"no agent {k} process for run {run_id}")


def role_pid(run_id: str, role: str) -> int:
    """The PID of the run's `swarm ROLE …` process (world, router, …)."""
    for pid in R.processes_of(run_id):
        cmd = _cmdline(pid)
        if role.encode() in cmd and b"coordinator.cli" in cmd:
            return pid
    raise AssertionError(f"no {role} process for run {run_id}")


def wait_gone(run_id: str, *, timeout_s: float) -> list[int]:
    """Waits for every process naming the run id to exit; returns those still there at the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = R.processes_of(run_id)
        if not left:
            return []
        time.sleep(0.05)  # polling /proc for process exit: there is nothing to subscribe to
    return R.processes_of(run_id)


class Row(NamedTuple):
    """One agent's entry of a Poses or Cmds message (g: its pose; None for a command)."""

    agent: int
    tick: int
    g: np.ndarray | None


class Ticks:
    """Follows the run's world/tick feed over zenoh, to wait for a tick instead of sleeping. With `record`, it also
    keeps every tick, pose and command it hears, in arrival order: (monotonic s, message) in `ticks`, `poses`, `cmds`.
    Poses and commands are kept as they came and decoded when read: a callback that only appends keeps this
    process's view of the run close behind it on a loaded host, where decoding each one made it trail by seconds.
    `info` is the run's run.json."""

    def __init__(self, sc: Scenario, info: dict, *, record: bool = False) -> None:
        from swarm.transport import ZenohOptions, open_session

        self.cond = threading.Condition()
        self.tick = -1
        self.ticks: list = []
        self._raw: dict[str, list] = {"poses": [], "cmds": []}
        self._chs = chs = channels_for(sc.lie_group(), n_agents=sc.n_agents, aux_dim=sc.build_law().aux_dim,
                                       secret=bytes.fromhex(info["secret"]), n_steps=sc.n_steps)
        self.session = open_session(ZenohOptions(mode="client", connect=[info["endpoint"]]))
        keys = Keys(info["run_id"])

        def on_tick(sample):
            msg = chs["tick"].decode(sample.payload.to_bytes(), key=str(sample.key_expr))
            if msg is not None:
                with self.cond:
                    self.tick = max(self.tick, msg.tick)
                    if record:
                        self.ticks.append((time.monotonic(), msg))
                    self.cond.notify_all()

        def keeper(into: list):
            def on_sample(sample):
                into.append((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))  # list.append: atomic
            return on_sample

        self.subs = [self.session.declare_subscriber(keys.world_tick, on_tick)]
        # (monotonic s, alive) of each change of the world's token as this test's client hears it: what the world sent
        # before it died arrives ahead of the token's DELETE, what a world started after it arrives behind it. The
        # stamps order them only to a callback's lateness: each subscriber's callbacks run on a thread of their own
        self.world_token: list[tuple[float, bool]] = []
        self._watch = None
        if record:
            from swarm.transport import LivelinessWatcher

            self.subs += [self.session.declare_subscriber(keys.poses("*"), keeper(self._raw["poses"])),
                          self.session.declare_subscriber(keys.cmds("*"), keeper(self._raw["cmds"]))]
            self._watch = LivelinessWatcher(self.session, keys.alive("world"), on_change=lambda _key, alive:
                                            self.world_token.append((time.monotonic(), alive)))

    def _decoded(self, channel: str) -> list:
        out = []
        for now, key, payload in list(self._raw[channel]):
            rows = self._chs[channel].decode(payload, key=key)
            if rows is not None:  # one record per agent of the message's block
                out.extend((now, Row(int(k), rows.tick, None if channel == "cmds" else rows.g[i]))
                           for i, k in enumerate(rows.agents.tolist()))
        return out

    @property
    def poses(self) -> list:
        return self._decoded("poses")

    @property
    def cmds(self) -> list:
        return self._decoded("cmds")

    def wait(self, tick: int, timeout: float = 30.0) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.tick >= tick, timeout=timeout), f"tick {tick} never came"

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        if self._watch is not None:
            self._watch.close()
        self.session.close()


def kill_if_running(*procs: subprocess.Popen | None) -> None:
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()


# -- in process ------------------------------------------------------------------------------------------------

LIVE_SECRET = "5e" * 32


def run_memory(sc: Scenario, **kw) -> RunResult:
    """coordinator.run_in_process to its end (lockstep unless `clock` says otherwise), timed and printed; the run
    ended well (exit 0, or 1: ran fine, not yet coordinated) and no bus callback raised."""
    launcher = kw.pop("launcher", None) or ThreadLauncher()
    clock = kw.pop("clock", "lockstep")
    t0 = time.monotonic()
    result = run_in_process(sc, clock=clock, launcher=launcher, **kw)
    print(f"{sc.name}: {sc.n_steps} ticks in process ({clock}) in {time.monotonic() - t0:.2f} s")
    assert result.exit_code in (0, 1), result.summary.get("failure")
    assert launcher.callback_errors() == []
    return result


def fault(action: str, **kw) -> Fault:
    """A live fault as `swarm fail|heal|link|partition|kill` sends it."""
    return Fault(v=SCHEMA_VERSION, action=action, **kw)


class Live:
    """An in-process run (coordinator.run_in_process) on a thread, and a bus of the test's own on its network: the
    world's ticks counted (to wait for a tick instead of sleeping) and faults sent to the coordinator's fault desk as
    `swarm fail` sends them. tests/conftest.py's `live` fixture makes them and joins what a test left running."""

    def __init__(self, sc: Scenario, run_id: str, **kw) -> None:
        self.sc, self.keys = sc, Keys(run_id)
        self.launcher = ThreadLauncher()
        self.bus = self.launcher.network.open("test")
        self.cond = threading.Condition()
        self.ticks = 0
        self.sub = self.bus.subscribe(self.keys.world_tick, self._on_tick)
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._main, args=(run_id, kw), daemon=True)
        self.thread.start()

    def _main(self, run_id: str, kw: dict) -> None:
        try:
            self.result = run_in_process(self.sc, run_id=run_id, launcher=self.launcher, secret_hex=LIVE_SECRET,
                                         clock=kw.pop("clock", "lockstep"), **kw)
        except BaseException as exc:
            self.error = exc
            raise

    def _on_tick(self, _key: str, _payload: bytes) -> None:
        with self.cond:
            self.ticks += 1
            self.cond.notify_all()

    def wait_ticks(self, n: int, timeout: float = 30.0) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.ticks >= n, timeout=timeout), f"{n} ticks never came"

    def ask(self, fault: Fault, *, secret: bytes | None = None) -> str:
        """The fault desk's answer to `fault` (signed with the run secret unless `secret` says otherwise)."""
        key = self.keys.control("fault")
        payload = Channel(Fault, secret=secret or bytes.fromhex(LIVE_SECRET)).encode(fault, key=key)
        return ask_coordinator(self.bus, self.keys, payload, run_id=self.keys.run_id, timeout_s=5.0)

    def join(self, timeout: float = 60.0) -> RunResult:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the run did not end"
        assert self.error is None and self.result is not None
        self.bus.close()
        assert self.launcher.callback_errors() == []
        return self.result


def applied_from(summary: dict, source: str, text: str) -> int:
    """The tick a receiving agent says it applied a live fault from (its `fault` event)."""
    for e in summary["events"]:
        m = re.fullmatch(rf"{re.escape(text)}.* from tick (\d+)", e["text"])
        if e["source"] == source and e["kind"] == "fault" and m:
            return int(m.group(1))
    raise AssertionError(f"{source} never applied {text!r}: {summary['events']}")


# A minimal scenario, for tests that append or replace sections of it.
BASE_SCENARIO_TOML = """
name = "t"
group = "SE2"
law = "se2_steering"
n_agents = 4
duration_s = 1.0
"""


def foreign_modules_after(lines: list[str]) -> list[str]:
    """The zenoh and rerun modules a fresh interpreter holds after running `lines` (a failure raises)."""
    tops = "('zenoh', 'rerun', 'rerun_bindings')"
    code = "\n".join(["import sys", *lines, f"print(sorted(m for m in sys.modules if m.split('.')[0] in {tops}))"])
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=R.ROOT)
    assert proc.returncode == 0, proc.stderr
    return ast.literal_eval(proc.stdout.strip())

