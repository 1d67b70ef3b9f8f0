"""Runtime benchmark: realtime latency, CPU against a bare zenoh baseline, convergence against the reference.

Every run is a real `python -m coordinator.cli run SCENARIO.toml --clock realtime` (world + N agent processes
+ the coordinator, peers meshed by gossip from one seed endpoint, multicast scouting off, free ports, a private
XDG_CONFIG_HOME), launched as a subprocess of this process in its own session.

Method
------
* Latency: summary.json ``latency_ms`` — receive wall time minus the sender's ``stamp_ns`` of every agent→agent
  state (same host, one clock), the first 4000 samples per receiving agent.
* CPU: the processes of a run are found by their command line (it names the run id) once the coordinator has
  published ``start`` (so all of them exist); utime+stime of each is read from /proc/<pid>/stat every 0.5 s. The
  figure is CPU seconds per wall second over a steady-state window [start + 1 s, end − 1 s], end being the world's
  ``done`` (so a run that falls behind is measured over all of its ticks), i.e. without the interpreter/import
  start-up and without the shutdown. All threads of a process (zenoh's tokio runtime included) are counted; three
  agent processes are also read thread by thread (/proc/<pid>/task/*/stat, by thread name) for the per-thread table.
  CPU per tick is that rate divided by the ticks per wall second achieved: when the host is saturated CPU-s/s is
  capped by the cores and only CPU per tick compares. The busy cores of the whole host over the same window
  (/proc/stat) show how much of it other processes took. The lifetime total of the tree (start-up and shutdown
  included) comes from ``getrusage(RUSAGE_CHILDREN)`` around the launch (the coordinator reaps its children, this
  process reaps the coordinator).
* Baseline: `bench/_zenoh_baseline.py`, the same processes (a recorder as seed and as the coordinator's
  subscriber to every state, command and tick, a world, N agents), the same graph, keys, QoS, message types and
  sizes (without lieswarm's 16-byte authentication tag), rate and zenoh topology, no law, no integration, no
  validation beyond msgspec's typed decode, no authentication. Measured the same way.
* Keeping up: world ticks per wall second between ``start`` and the world's ``done`` (50 expected), deadline
  misses of the world and of the agents, commands sent against N × ticks, and the agent-ticks on which the
  world had no fresh command (it then applies the rest point).
* Convergence: t_ε = summary.json ``convergence.t_coordinated_s`` of the realtime run against
  ``convergence_report(sc, run_reference(sc)).t_coordinated_s`` of the in-process reference on the very same
  scenario (same dt, duration, seed, eps).

Set $LIESWARM_BENCH_KEEP to keep every run directory. `LIESWARM_BENCH_RUNTIME_CPU_ONLY=20` runs only the CPU
comparison (lieswarm against the bare twin) at those N (comma-separated): no latency or convergence runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import resource
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from swarm.scenario import Scenario, load_scenario

__all__ = ["TITLE", "run"]

TITLE = "Runtime: realtime latency, CPU against bare zenoh, convergence against the reference (50 Hz)"

ROOT = Path(__file__).resolve().parent.parent
_BASELINE = Path(__file__).resolve().parent / "_zenoh_baseline.py"
_DT_S = 0.02  # 50 Hz control and physics
_CLK_TCK = os.sysconf("SC_CLK_TCK")
_SAMPLE_S = 0.5
_PROFILED_AGENTS = 3
KEEP_ENV = "LIESWARM_BENCH_KEEP"  # set: keep every run directory (summary.json, trajectory.npz, logs)
CPU_ONLY_ENV = "LIESWARM_BENCH_RUNTIME_CPU_ONLY"  # "20" or "20,50": only the CPU comparison at those N
_WARMUP_S = 1.0
_CPU_SCENARIO = "tc-biinvariant-so3-ring"
_LATENCY_SCENARIO = "tc-biinvariant-so3-ring"  # N = 6, ring
PER_TICK_TARGET = "≤ 1.5×"  # CPU per world tick, lieswarm / the bare zenoh twin


# --------------------------------------------------------------------------- process accounting


def _cpu_s(pid: int) -> float | None:
    """utime + stime of one process (all its threads), seconds; None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # fields[0] is field 3 (state): utime is 14, stime 15
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def _peak_rss_kb(pid: int) -> int | None:
    """VmHWM of one process (its peak resident set so far), kB; None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of one process's threads, summed by thread name: zenoh's runtime names its threads (`app-0`,
    `net-0`, `rx-1`, ...: the digits dropped here), lieswarm's outbox names its own, the main thread is `main` and
    any other Python thread `python`."""
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        name = "main" if tid == str(pid) else re.sub(r"-+", "-", re.sub(r"\d+", "", comm)).strip("-") or comm
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / _CLK_TCK
    return out


def _host_busy_s() -> float:
    """CPU seconds the whole host has been busy since boot (every core; idle and iowait excluded)."""
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = vals[:8]
    return (user + nice + system + irq + softirq + steal) / _CLK_TCK


_ROLES = {"run": "coordinator", "recorder": "coordinator", "world": "world", "agent": "agent"}


def _processes_of(run_id: str) -> dict[int, str]:
    """pid → role (coordinator, world, agent) of every live process whose command line names the run id."""
    found: dict[int, str] = {}
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            argv = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if run_id not in argv:
            continue
        role = next((_ROLES[a] for a in argv if a in _ROLES), "other")
        found[int(d.name)] = role
    return found


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


@dataclass
class _Sample:
    t: float
    cpu: dict[int, float]
    host: float
    threads: dict[int, dict[str, float]] = field(default_factory=dict)  # agent processes: thread name → CPU s


@dataclass
class _Launch:
    """One monitored run: its output, its processes and their CPU."""

    run_id: str
    returncode: int
    lines: list[str]
    roles: dict[int, str]
    samples: list[_Sample]
    t_start: float
    t_end: float
    lifetime_cpu_s: float
    t_launch: float
    leftovers: list[int] = field(default_factory=list)
    peak_rss_kb: dict[int, int] = field(default_factory=dict)  # pid → VmHWM at its last sample before it ended

    def _window(self, run_s: float) -> list[_Sample]:
        """The samples of the steady state, [start + 1 s, start + run_s − 1 s] (all of them for a very short run)."""
        t_a = self.t_start + _WARMUP_S
        t_b = self.t_start + max(run_s - _WARMUP_S, _WARMUP_S + 2 * _SAMPLE_S)
        inside = [s for s in self.samples if t_a <= s.t <= t_b]
        return inside if len(inside) >= 2 else self.samples

    def rates(self, run_s: float) -> tuple[dict[int, float], float, float]:
        """Per-pid CPU s per wall s over the window (each process between the first and last samples of the window
        that hold it: one that exits at the very end still counts), the host's busy cores, the window."""
        inside = self._window(run_s)
        if len(inside) < 2:
            return {}, float("nan"), 0.0
        per_pid = {}
        for pid in inside[0].cpu:
            held = [s for s in inside if pid in s.cpu]
            if len(held) >= 2 and held[-1].t > held[0].t:
                per_pid[pid] = (held[-1].cpu[pid] - held[0].cpu[pid]) / (held[-1].t - held[0].t)
        a, b = inside[0], inside[-1]
        dt = b.t - a.t
        return per_pid, (b.host - a.host) / dt, dt

    def thread_rates(self, run_s: float) -> dict[str, float]:
        """Thread name → CPU s per wall s of one agent process (the mean over the profiled ones), over the window
        `rates` uses."""
        inside = self._window(run_s)
        total: dict[str, float] = {}
        pids = [pid for pid in (inside[0].threads if inside else {})
                if sum(bool(s.threads.get(pid)) for s in inside) >= 2]
        for pid in pids:
            held = [s for s in inside if s.threads.get(pid)]
            a, b = held[0], held[-1]
            for name, cpu in b.threads[pid].items():
                total[name] = total.get(name, 0.0) + (cpu - a.threads[pid].get(name, 0.0)) / (b.t - a.t)
        return {name: v / len(pids) for name, v in total.items()} if pids else {}

    def tail(self, n: int = 15) -> str:
        return "\n".join(self.lines[-n:])


def _env(tmp: Path) -> dict[str, str]:
    xdg = tmp / "xdg"
    xdg.mkdir(exist_ok=True)
    return {**os.environ, "XDG_CONFIG_HOME": str(xdg), "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def _kill_all(proc: subprocess.Popen, run_id: str) -> None:
    """End a launch that is still running: its group (TERM, then KILL), then any descendant in its own session."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)  # the coordinator stops its children in order on TERM
        try:
            proc.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    for pid in _processes_of(run_id):  # lieswarm children run in sessions of their own
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _launch(cmd: list[str], *, run_id: str, tmp: Path, start_marker: str, n_processes: int,
            startup_timeout_s: float, duration_s: float, grace_s: float = 120.0) -> _Launch:
    """Run `cmd` (its command line must name `run_id`) and sample the CPU of the run's processes."""
    cpu0 = _children_cpu_s()
    t_launch = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            text=True, env=_env(tmp), cwd=ROOT, start_new_session=True)
    lines: list[str] = []
    started = threading.Event()
    t_start = [0.0]

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if not started.is_set() and start_marker in line:
                t_start[0] = time.monotonic()
                started.set()
            lines.append(line.rstrip())

    reader = threading.Thread(target=read, name=f"read-{run_id}", daemon=True)
    reader.start()
    samples: list[_Sample] = []
    roles: dict[int, str] = {}
    peak: dict[int, int] = {}
    completed = False
    try:
        give_up = time.monotonic() + startup_timeout_s + 60.0
        while not started.wait(_SAMPLE_S):
            if proc.poll() is not None:
                reader.join(5.0)
                tail = "\n".join(lines[-15:])
                raise RuntimeError(f"{run_id}: exited with {proc.returncode} before starting:\n{tail}")
            if time.monotonic() > give_up:
                raise RuntimeError(f"{run_id}: not started after {startup_timeout_s + 60:g} s")
        roles = _processes_of(run_id)  # every process is up and ready once the run has started
        # a few agent processes are profiled thread by thread: reading every thread of every process would stretch
        # the sampling period on a busy host
        profiled = sorted(pid for pid, role in roles.items() if role == "agent")[:_PROFILED_AGENTS]
        if len(roles) != n_processes:
            lines.append(f"[bench] found {len(roles)} processes of {run_id}, expected {n_processes}")
        give_up = time.monotonic() + 3 * duration_s + grace_s
        while True:
            t = time.monotonic()
            cpu = {pid: c for pid in roles if (c := _cpu_s(pid)) is not None}
            threads = {pid: _thread_cpu_s(pid) for pid in profiled}
            samples.append(_Sample(t, cpu, _host_busy_s(), threads))
            for pid in cpu:
                if (hwm := _peak_rss_kb(pid)) is not None:
                    peak[pid] = max(peak.get(pid, 0), hwm)
            try:
                proc.wait(timeout=_SAMPLE_S)  # the sampling period; returns as soon as the run ends
                break
            except subprocess.TimeoutExpired:
                if time.monotonic() > give_up:
                    raise RuntimeError(f"{run_id}: still running after {3 * duration_s + grace_s:g} s") from None
        t_end = time.monotonic()
        reader.join(10.0)
        completed = True
    finally:
        if not completed:
            _kill_all(proc, run_id)
            reader.join(5.0)
    leftovers = sorted(_processes_of(run_id))
    if leftovers:
        _kill_all(proc, run_id)
    return _Launch(run_id, proc.returncode, lines, roles, samples, t_start[0], t_end, _children_cpu_s() - cpu0,
                   t_launch, leftovers, peak)


# --------------------------------------------------------------------------- the two kinds of run


def _scenario(name: str, *, eps: float | None = None, startup_timeout_s: float | None = None, **overrides) -> Scenario:
    sc = load_scenario(name, dt_s=_DT_S, **overrides)
    if eps is not None:
        sc = msgspec.structs.replace(sc, convergence=msgspec.structs.replace(sc.convergence, eps=eps))
    if startup_timeout_s is not None:
        sc = msgspec.structs.replace(sc, runtime=msgspec.structs.replace(sc.runtime,
                                                                         startup_timeout_s=startup_timeout_s))
    return sc


def _new_run(tmp: Path, tag: str, sc: Scenario) -> tuple[str, Path, Path]:
    run_id = f"bench-{tag}-{secrets.token_hex(3)}"
    d = tmp / run_id
    d.mkdir()
    path = d / "scenario.toml"
    path.write_text(sc.to_toml())
    return run_id, d, path


@dataclass
class _Result:
    sc: Scenario
    launch: _Launch
    summary: dict
    cpu: dict[str, list[float]]  # role → CPU s per wall s of each process, steady state
    window_s: float
    host_busy: float  # the host's busy cores over the window (this run included)
    ticks: int
    tick_rate_hz: float | None
    world_misses: int
    agent_misses: int
    commands_sent: int
    latency_ms: dict
    stale_ticks: int  # agent-ticks on which the world had no fresh command and applied the rest point
    threads: dict[str, float] = field(default_factory=dict)  # one agent process: thread name → CPU s per wall s

    @property
    def total_cpu(self) -> float:
        return sum(sum(v) for v in self.cpu.values())

    @property
    def run_cpu(self) -> float:
        return sum(self.cpu["world"]) + sum(self.cpu["agent"])

    @property
    def cpu_ms_per_tick(self) -> float:
        return 1e3 * self.total_cpu / self.tick_rate_hz if self.tick_rate_hz else float("nan")

    @property
    def startup_s(self) -> float:
        return self.launch.t_start - self.launch.t_launch

    @property
    def kept_up(self) -> bool:
        return bool(self.tick_rate_hz and self.tick_rate_hz >= 0.99 / self.sc.dt_s)

    @property
    def saturated(self) -> bool:
        return self.host_busy >= 0.95 * (os.cpu_count() or 1)

    @property
    def per_agent(self) -> float:
        a = self.cpu["agent"]
        return float(np.mean(a)) if a else float("nan")

    def keeps_up(self) -> str:
        n, steps = self.sc.n_agents, self.sc.n_steps
        rate = f"{self.tick_rate_hz:.1f}" if self.tick_rate_hz else "?"
        return (f"ticks {self.ticks}/{steps} at {rate} Hz ({1 / self.sc.dt_s:g} expected); deadline misses world "
                f"{self.world_misses}, "
                f"agents {self.agent_misses} (of {n}×{steps}); commands {self.commands_sent}/{n * steps}; "
                f"stale-command agent-ticks {self.stale_ticks}")

    def cpu_notes(self) -> str:
        c = self.cpu
        return (f"coordinator {sum(c['coordinator']):.3f}, world {sum(c['world']):.3f}, agents {sum(c['agent']):.3f} "
                f"({len(c['agent'])}×{self.per_agent:.3f}) over {self.window_s:.1f} s; lifetime CPU of the tree "
                f"{self.launch.lifetime_cpu_s:.1f} s, start-up {self.startup_s:.1f} s wall; host busy "
                f"{self.host_busy:.2f} of {os.cpu_count()} cores{' (saturated)' if self.saturated else ''}")


def _percentiles(samples: list[float]) -> dict:
    if not samples:
        return {"n": 0}
    a = np.asarray(samples)
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def _measure(launch: _Launch, run_s: float) -> tuple[dict[str, list[float]], float, float]:
    per_pid, host, window = launch.rates(run_s)
    cpu: dict[str, list[float]] = {"coordinator": [], "world": [], "agent": []}
    for pid, rate in per_pid.items():
        cpu.setdefault(launch.roles[pid], []).append(rate)
    return cpu, host, window


def _run_lieswarm(sc: Scenario, tmp: Path, tag: str, *, extra: tuple[str, ...] = (),
                  n_processes: int | None = None, grace_s: float = 120.0) -> _Result:
    run_id, d, path = _new_run(tmp, tag, sc)
    out = d / "run"
    cmd = [sys.executable, "-m", "coordinator.cli", "run", str(path), "--out", str(out), "--clock", "realtime",
           "--run-id", run_id, *extra]
    n_processes = sc.n_agents + 2 if n_processes is None else n_processes
    launch = _launch(cmd, run_id=run_id, tmp=tmp, start_marker="coordinator: start:", n_processes=n_processes,
                     startup_timeout_s=sc.runtime.startup_timeout_s, duration_s=sc.duration_s, grace_s=grace_s)
    if launch.leftovers:
        raise RuntimeError(f"{run_id}: processes left behind after the run: {launch.leftovers}")
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"{run_id}: no summary.json (exit {launch.returncode}):\n{launch.tail()}") from exc
    if summary.get("failure"):
        raise RuntimeError(f"{run_id}: run failed: {summary['failure']}\n{launch.tail()}")
    counters = summary.get("counters", {})
    agents = [counters.get(f"agent/{k}", {}) for k in range(sc.n_agents)]
    world = counters.get("world", {})
    done = next((e["wall_s"] for e in summary.get("events", []) if e["source"] == "world" and e["kind"] == "done"),
                None)
    ticks = int(summary.get("ticks", 0))
    cpu, host, window = _measure(launch, done or sc.duration_s)
    return _Result(sc, launch, summary, cpu, window, host, ticks, ticks / done if done else None,
                   int(world.get("deadline misses", 0)), sum(int(a.get("deadline misses", 0)) for a in agents),
                   sum(int(a.get("commands sent", 0)) for a in agents), summary.get("latency_ms", {}),
                   int(world.get("stale command ticks", 0)), launch.thread_rates(done or sc.duration_s))


def _run_baseline(sc: Scenario, tmp: Path, tag: str) -> _Result:
    from swarm.transport import free_tcp_endpoint

    run_id, d, path = _new_run(tmp, tag, sc)
    out = d / "out"
    cmd = [sys.executable, str(_BASELINE), "recorder", str(path), "--run-id", run_id, "--out", str(out),
           "--listen", free_tcp_endpoint()]
    launch = _launch(cmd, run_id=run_id, tmp=tmp, start_marker="START", n_processes=sc.n_agents + 2,
                     startup_timeout_s=sc.runtime.startup_timeout_s, duration_s=sc.duration_s)
    if launch.leftovers:
        raise RuntimeError(f"{run_id}: baseline processes left behind: {launch.leftovers}")
    if launch.returncode != 0:
        raise RuntimeError(f"{run_id}: baseline exited with {launch.returncode}:\n{launch.tail()}")
    world = json.loads((out / "world.json").read_text())
    agents = [json.loads((out / f"agent-{k}.json").read_text()) for k in range(sc.n_agents)]
    cpu, host, window = _measure(launch, world["run_wall_s"])
    latencies = [x for a in agents for x in a["latency_ms"]]
    return _Result(sc, launch, {}, cpu, window, host, int(world["ticks"]), world["ticks"] / world["run_wall_s"],
                   int(world["counters"].get("deadline misses", 0)),
                   sum(int(a["counters"].get("deadline misses", 0)) for a in agents),
                   sum(int(a["counters"].get("commands sent", 0)) for a in agents), _percentiles(latencies),
                   int(world["counters"].get("stale command ticks", 0)), launch.thread_rates(world["run_wall_s"]))


# --------------------------------------------------------------------------- the table


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or b == 0:
        return None
    return round(a / b, 3)


def _vs(section: str, measure: str, lieswarm, baseline, *, ratio=None, target: str = "", met: bool | None = None,
        notes: str = "") -> dict:
    return {"section": section, "measure": measure, "lieswarm": lieswarm, "bare zenoh": baseline, "ratio": ratio,
            "target": target, "met": met, "notes": notes}


def _detail(run: str, text: str) -> dict:
    return {"section": "runs: where each figure comes from", "run": run, "detail": text}


def _n6_rows(lat: _Result, base: _Result) -> list[dict]:
    sc = lat.sc
    sec = (f"N={sc.n_agents} at 50 Hz: {sc.name}, ring, realtime {sc.duration_s:g} s "
           f"(bare zenoh {base.sc.duration_s:g} s)")
    lm, bm = lat.latency_ms, base.latency_ms
    c, b = lat.cpu, base.cpu
    return [
        _vs(sec, "latency agent→agent p50 [ms]", _r(lm.get("p50")), _r(bm.get("p50")),
            ratio=_ratio(lm.get("p50"), bm.get("p50")), notes=f"{lm.get('n', 0)} samples"),
        _vs(sec, "latency agent→agent p99 [ms]", _r(lm.get("p99")), _r(bm.get("p99")),
            ratio=_ratio(lm.get("p99"), bm.get("p99")), notes=f"max {_r(lm.get('max'))} vs {_r(bm.get('max'))} ms"),
        _vs(sec, "CPU per agent process [CPU-s/s]", _r(lat.per_agent), _r(base.per_agent),
            ratio=_ratio(lat.per_agent, base.per_agent),
            notes=f"min {_r(min(c['agent'], default=None))}, max {_r(max(c['agent'], default=None))}"),
        _vs(sec, "CPU world process [CPU-s/s]", _r(sum(c["world"])), _r(sum(b["world"])),
            ratio=_ratio(sum(c["world"]), sum(b["world"]))),
        _vs(sec, "CPU coordinator / recorder [CPU-s/s]", _r(sum(c["coordinator"])), _r(sum(b["coordinator"])),
            ratio=_ratio(sum(c["coordinator"]), sum(b["coordinator"]))),
        _vs(sec, "CPU total [CPU-s/s]", _r(lat.total_cpu), _r(base.total_cpu),
            ratio=_ratio(lat.total_cpu, base.total_cpu), notes=_host_note(lat, base)),
    ]


def _le(x: float | None, bound: float) -> bool:
    return x is not None and x <= bound


def _host_note(lie: _Result, base: _Result) -> str:
    text = f"host busy {lie.host_busy:.2f} / {base.host_busy:.2f} of {os.cpu_count()} cores"
    if lie.saturated or base.saturated:
        text += ": saturated, CPU-s/s is capped by the cores (read CPU per tick)"
    return text


def _cpu_rows(lie: _Result, base: _Result) -> list[dict]:
    sc = lie.sc
    sec = f"N={sc.n_agents} at 50 Hz: {sc.name}, ring, realtime {sc.duration_s:g} s, {os.cpu_count()} cores"
    tot = _ratio(lie.total_cpu, base.total_cpu)
    per_tick = _ratio(lie.cpu_ms_per_tick, base.cpu_ms_per_tick)
    lm, bm = lie.latency_ms, base.latency_ms
    lie_miss, base_miss = lie.world_misses + lie.agent_misses, base.world_misses + base.agent_misses
    expected = sc.n_agents * sc.n_steps
    return [
        _vs(sec, "CPU total, N+2 processes [CPU-s/s]", _r(lie.total_cpu), _r(base.total_cpu), ratio=tot,
            notes=_host_note(lie, base) + ("" if lie.kept_up else "; lieswarm did not keep 50 Hz")),
        _vs(sec, "CPU per world tick [CPU-ms/tick]", _r(lie.cpu_ms_per_tick, 2), _r(base.cpu_ms_per_tick, 2),
            ratio=per_tick, target=PER_TICK_TARGET, met=_le(per_tick, 1.5) and lie.kept_up,
            notes="CPU-s/s ÷ ticks per wall second" + ("" if lie.kept_up else "; lieswarm did not keep 50 Hz")),
        _vs(sec, "CPU world + agents [CPU-s/s]", _r(lie.run_cpu), _r(base.run_cpu),
            ratio=_ratio(lie.run_cpu, base.run_cpu), notes="coordinator / recorder left out"),
        _vs(sec, "CPU per agent process [CPU-s/s]", _r(lie.per_agent), _r(base.per_agent),
            ratio=_ratio(lie.per_agent, base.per_agent)),
        _vs(sec, "world ticks per wall second [Hz]", _r(lie.tick_rate_hz, 2), _r(base.tick_rate_hz, 2),
            ratio=_ratio(lie.tick_rate_hz, base.tick_rate_hz), target="50", met=lie.kept_up,
            notes=f"ticks {lie.ticks}/{sc.n_steps} vs {base.ticks}/{base.sc.n_steps}"),
        _vs(sec, "deadline misses, world + agents", lie_miss, base_miss, target="0", met=lie_miss == 0,
            notes=f"world {lie.world_misses} vs {base.world_misses} of {sc.n_steps}; agents {lie.agent_misses} vs "
                  f"{base.agent_misses} of {expected}"),
        _vs(sec, "agent commands sent / N × ticks", _r(lie.commands_sent / expected), _r(base.commands_sent / expected),
            target="1", met=lie.commands_sent >= 0.99 * expected),
        _vs(sec, "latency agent→agent p99 [ms]", _r(lm.get("p99")), _r(bm.get("p99")),
            ratio=_ratio(lm.get("p99"), bm.get("p99")),
            notes=f"p50 {_r(lm.get('p50'))} vs {_r(bm.get('p50'))} ms; max {_r(lm.get('max'))} vs {_r(bm.get('max'))}"),
    ]


def _thread_rows(lie: _Result, base: _Result) -> list[dict]:
    """One agent process, thread by thread: CPU µs per world tick (each thread's CPU-s/s ÷ ticks per wall s)."""
    sc = lie.sc
    sec = (f"one agent process of N={sc.n_agents} at 50 Hz, by thread: CPU µs per world tick (main: the control "
           "loop, and in the bare twin its puts; python: zenoh-python's callback thread, where messages are "
           "decoded, authenticated and checked; rx, tx, net, acc, app: zenoh's runtime; agent-outbox: the puts)")

    def per_tick(res: _Result, name: str) -> float | None:
        rate = res.threads.get(name)
        return None if rate is None or not res.tick_rate_hz else 1e6 * rate / res.tick_rate_hz

    names = sorted(set(lie.threads) | set(base.threads), key=lambda n: -(lie.threads.get(n, 0.0)))
    rows = [_vs(sec, name, _r(per_tick(lie, name), 1), _r(per_tick(base, name), 1),
                ratio=_ratio(per_tick(lie, name), per_tick(base, name))) for name in names]
    total = [sum(res.threads.values()) for res in (lie, base)]
    rows.append(_vs(sec, "all threads", _r(1e6 * total[0] / lie.tick_rate_hz, 1) if lie.tick_rate_hz else None,
                    _r(1e6 * total[1] / base.tick_rate_hz, 1) if base.tick_rate_hz else None,
                    ratio=_ratio(total[0] / (lie.tick_rate_hz or np.nan), total[1] / (base.tick_rate_hz or np.nan))))
    return rows


def _convergence(sc: Scenario, res: _Result) -> dict:
    from sim_world import run_reference
    from swarm.report import convergence_report

    t_rt = res.summary.get("convergence", {}).get("t_coordinated_s")
    t_ref = convergence_report(sc, run_reference(sc)).t_coordinated_s
    ratio = _ratio(t_rt, t_ref)
    missing = [what for what, t in (("realtime", t_rt), ("reference", t_ref)) if t is None]
    notes = f"{' and '.join(missing)} not below eps by the end; " if missing else ""
    notes += (f"{res.ticks}/{sc.n_steps} ticks at {_r(res.tick_rate_hz, 1)} Hz, deadline misses world "
              f"{res.world_misses} agents {res.agent_misses}, stale-command agent-ticks {res.stale_ticks}")
    return {"section": "convergence: t_eps of a realtime run vs the in-process reference (same scenario)",
            "scenario": sc.name, "N": sc.n_agents, "duration [s]": sc.duration_s, "eps": sc.convergence.eps,
            "realtime t_eps [s]": _r(t_rt), "reference t_eps [s]": _r(t_ref), "ratio": ratio, "target": "1 ± 5 %",
            "met": ratio is not None and abs(ratio - 1.0) <= 0.05, "notes": notes}


def _run_details(label: str, res: _Result) -> dict:
    return _detail(label, f"{res.launch.run_id}: {res.keeps_up()}; CPU {res.cpu_notes()}")


def _attempt(what: str, fn, failures: list[dict]):
    """Run one measurement; a run that fails becomes a row saying so, and the benchmark goes on."""
    try:
        return fn()
    except RuntimeError as exc:
        failures.append({"section": "FAILED runs", "run": what, "error": " ".join(str(exc).split())[:800]})
        return None


def run(quick: bool) -> list[dict]:
    """One pass over every figure; quick: eps 1e-2, shorter runs, no 50-agent run, no se2-steering-switch."""
    eps = 1e-2 if quick else 1e-3
    # Realtime runs long enough to pass the reference's t_eps with a margin; se2-steering-switch at its full length.
    convergence = [("tc-biinvariant-so3-ring", 10.0 if quick else 20.0),
                   ("tc-biinvariant-se2-ring", 8.0 if quick else 12.0),
                   ("tc-general-se3-ring", 18.0 if quick else 24.0)]
    if not quick:
        convergence.append(("se2-steering-switch", None))
    cpu_sizes = (20,) if quick else (20, 50)
    if only := os.environ.get(CPU_ONLY_ENV, "").strip():
        if not all(n.strip().isdigit() and int(n) > 0 for n in only.split(",")):
            raise SystemExit(f"${CPU_ONLY_ENV}={only!r}: agent counts separated by commas, e.g. 20 or 20,50")
        cpu_sizes, convergence = tuple(int(n) for n in only.split(",")), []
    cpu_duration = 6.0 if quick else 10.0
    rows: list[dict] = []
    details: list[dict] = []
    failed: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="lieswarm-bench-runtime-"))
    keep = bool(os.environ.get(KEEP_ENV))
    if keep:
        details.append(_detail("run directories", f"kept in {tmp} (${KEEP_ENV} is set)"))
    try:
        results: dict[str, tuple[Scenario, _Result]] = {}
        for name, duration in convergence:
            sc = _scenario(name, eps=eps, **({"duration_s": duration} if duration is not None else {}))
            res = _attempt(f"lieswarm {name}", lambda sc=sc, name=name: _run_lieswarm(sc, tmp, name), failed)
            if res is not None:
                results[name] = (sc, res)
                details.append(_run_details(f"lieswarm {name} N={sc.n_agents} {sc.duration_s:g} s", res))
        sc6 = _scenario(_LATENCY_SCENARIO, duration_s=cpu_duration)
        base6 = None if only else _attempt(f"bare zenoh N={sc6.n_agents}",
                                           lambda: _run_baseline(sc6, tmp, f"zenoh-{sc6.n_agents}"), failed)
        if base6 is not None:
            details.append(_run_details(f"bare zenoh N={sc6.n_agents} {sc6.duration_s:g} s", base6))
            if _LATENCY_SCENARIO in results:
                rows += _n6_rows(results[_LATENCY_SCENARIO][1], base6)
        for n in cpu_sizes:
            sc = _scenario(_CPU_SCENARIO, n_agents=n, duration_s=cpu_duration, startup_timeout_s=300.0)
            lie = _attempt(f"lieswarm N={n}", lambda sc=sc, n=n: _run_lieswarm(sc, tmp, f"cpu-{n}"), failed)
            base = _attempt(f"bare zenoh N={n}", lambda sc=sc, n=n: _run_baseline(sc, tmp, f"zenoh-{n}"), failed)
            for label, res in ((f"lieswarm {sc.name} N={n}", lie), (f"bare zenoh N={n}", base)):
                if res is not None:
                    details.append(_run_details(f"{label} {sc.duration_s:g} s", res))
            if lie is not None and base is not None:
                rows += _cpu_rows(lie, base) + _thread_rows(lie, base)
        for sc, res in results.values():
            rows.append(_convergence(sc, res))
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return rows + details + failed


def summary(rows: list[dict]) -> list[str]:
    """The targets, one line each."""
    out = []
    for row in rows:
        if row.get("target") == PER_TICK_TARGET and row.get("measure", "").startswith("CPU"):
            n = row["section"].split(" ", 1)[0]
            out.append(f"{n}: {row['measure']}: lieswarm/bare zenoh = {row['ratio']} "
                       f"({'met' if row['met'] else 'MISSED'}, target {PER_TICK_TARGET})")
        elif "scenario" in row and row.get("ratio") is not None:
            out.append(f"t_eps {row['scenario']}: realtime/reference = {row['ratio']} "
                       f"({'met' if row['met'] else 'MISSED'}, target within 5 %)")
        elif "scenario" in row:
            out.append(f"t_eps {row['scenario']}: not measurable ({row['notes']})")
    out += [f"FAILED: {row['run']}: {row['error'][:200]}" for row in rows if "error" in row]
    return out
