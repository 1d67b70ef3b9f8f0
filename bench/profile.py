"""Profile: CPU per world tick by role, in process, 10,000 agents in four hosted blocks (the scale suite's
hosted-10000-4-se3-random run: SE(3) Theorem 1 on a sparse random digraph of mean in-degree 4, recording on).

Method: `coordinator.run_in_process` (the world, the blocks, the coordinator, collector and recorder of `swarm
run`, as threads on one memory bus), lockstep. Each thread's CPU clock (time.pthread_getcpuclockid) is read by a
probe over the steady-state window (ticks SKIP.. of the run, the world's ticks counted on a bus of the probe's
own), and divided by the ticks in it: CPU time, not wall time, so a shared machine does not blur it. A role is
its threads: the world (its node and bus threads), each block (node, bus, outbox), the coordinator (the main thread:
supervisor, status; its bus thread: collector) and the recorder (its thread), and "other" (the process's CPU no
Python thread accounts for: the recorder's native encoder threads, the interpreter's own).

`LIESWARM_BENCH_PROFILE=1` (`=cum`): besides, each thread runs under cProfile (timed by its CPU clock) and the top
functions of each role over the window by own (cumulative) time are printed; the figures then include cProfile's
own cost. `LIESWARM_BENCH_PROFILE_LAW=so3-ring`: the scale suite's other 10,000 row. `LIESWARM_BENCH_PROFILE_CLOCK=
realtime`: the 20 Hz clock (in one process the run falls behind it, and the blocks step over skipped ticks).
`python -m bench profile`.
"""

from __future__ import annotations

import cProfile
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["TITLE", "measure", "run"]

TITLE = "Profile: CPU-ms per world tick by role, 10,000 agents in four hosted blocks, in process (lockstep)"

PROFILE_ENV = "LIESWARM_BENCH_PROFILE"
LAW_ENV = "LIESWARM_BENCH_PROFILE_LAW"
CLOCK_ENV = "LIESWARM_BENCH_PROFILE_CLOCK"
_N, _BLOCKS = 10_000, 4
_SKIP = 5  # start-up ticks left out (first allocations, the recorder's first frames)
# and the last ones: the probe hears ticks through a bus thread of its own, which may trail the run by a few ticks
# under load, and the window must close before the blocks' end-of-run reports
_TAIL = 12


def _role(name: str) -> str:
    for prefix, role in (("node-world", "world"), ("bus-world", "world"), ("recorder", "recorder"),
                         ("bus-coordinator", "coordinator"), ("MainThread", "coordinator")):
        if name.startswith(prefix):
            return role
    if name.startswith("native "):
        return "other"
    for prefix in ("node-agents-", "bus-agents-", "host-"):
        if name.startswith(prefix):
            block = name[len(prefix):].removesuffix("-outbox")
            return f"block {block}"
    return "other"


class _Profiled:
    """Every thread started while installed runs under a cProfile.Profile of its own (by thread name)."""

    def __init__(self) -> None:
        self.profiles: dict[str, cProfile.Profile] = {}
        self._orig = threading.Thread.run

    def __enter__(self):
        profiles, orig = self.profiles, self._orig

        def run(thread: threading.Thread) -> None:
            prof = profiles.setdefault(thread.name, cProfile.Profile(time.thread_time))  # CPU, not wall
            prof.enable()
            try:
                orig(thread)
            finally:
                prof.disable()

        threading.Thread.run = run  # type: ignore[method-assign]
        return self

    def __exit__(self, *_exc) -> None:
        threading.Thread.run = self._orig  # type: ignore[method-assign]

    def snapshot(self) -> dict[str, dict]:
        """Per thread: {function: (calls, own s, cumulative s)} so far (read while the threads run)."""
        out = {}
        for name, prof in list(self.profiles.items()):
            entries = {}
            for e in prof.getstats():
                key = _label(e.code)
                c, own, cum = entries.get(key, (0, 0.0, 0.0))
                entries[key] = (c + e.callcount, own + e.inlinetime, cum + e.totaltime)
            out[name] = entries
        return out


def _label(code) -> str:
    if isinstance(code, str):
        return code
    path = code.co_filename
    for root in ("site-packages/", str(Path(__file__).resolve().parents[1]) + "/"):
        if root in path:
            path = path.split(root, 1)[1]
    return f"{path}:{code.co_firstlineno}({code.co_name})"


def _top(before: dict, after: dict, role: str, ticks: int, n: int = 16, *, by: str = "own") -> str:
    """The window's functions of `role`'s threads by own time, in ms per tick (own, cumulative) and calls per
    tick."""
    rows: dict[str, list[float]] = {}
    for name, entries in after.items():
        if _role(name) != role:
            continue
        old = before.get(name, {})
        for key, (c, own, cum) in entries.items():
            c0, own0, cum0 = old.get(key, (0, 0.0, 0.0))
            r = rows.setdefault(key, [0, 0.0, 0.0])
            r[0] += c - c0
            r[1] += own - own0
            r[2] += cum - cum0
    best = sorted(rows.items(), key=lambda kv: -kv[1][1 if by == "own" else 2])[:n]
    lines = [f"{'own ms/tick':>11} {'cum ms/tick':>11} {'calls/tick':>10}  function"]
    lines += [f"{1e3 * own / ticks:11.3f} {1e3 * cum / ticks:11.3f} {c / ticks:10.1f}  {key}"
              for key, (c, own, cum) in best if max(own, cum) > 0]
    return "\n".join(lines)


def _native_threads() -> dict[int, tuple[str, float]]:
    """Every thread of this process: id → (its name in the OS, CPU seconds so far), from /proc."""
    out, tick_s = {}, 1.0 / os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:  # it has ended
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = stat[stat.index("(") + 1:stat.rindex(")")], (int(fields[11]) + int(fields[12])) * tick_s
    return out


def _scenario(law: str):
    import msgspec

    from bench.scale import _LARGE, _sc

    name, graph = next((name, graph) for tag, name, graph, _ in _LARGE if tag == law)
    sc = _sc(_N, 4.0, name, graph)
    return msgspec.structs.replace(sc, seed=20261218)


def measure(law: str = "se3-random", *, profile: bool = False, duration_s: float = 4.0,
            clock: str = "lockstep") -> dict:
    """{role: CPU-ms per tick} over the steady window, and "ticks"; with `profile`, "top": {role: text}."""
    import msgspec

    from coordinator import RecordingOptions, ThreadLauncher, run_in_process

    sc = msgspec.structs.replace(_scenario(law), duration_s=duration_s)
    launcher = ThreadLauncher()
    probe = launcher.network.open("probe")
    ticks = [0]
    window: dict[str, object] = {}
    cond = threading.Condition()

    def on_tick(_key: str, _payload: bytes) -> None:
        with cond:
            ticks[0] += 1
            cond.notify_all()

    def cpu_by_thread() -> dict[str, float]:
        out, python = {}, set()
        for t in threading.enumerate():
            try:
                out[t.name] = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
                python.add(t.native_id)
            except (OSError, TypeError):  # the thread has ended
                continue
        for tid, (comm, cpu_s) in _native_threads().items():  # the recorder's encoder, allocator threads, ...
            if tid not in python:
                out[f"native {comm}"] = out.get(f"native {comm}", 0.0) + cpu_s
        return out

    def watch(first: int, last: int) -> None:
        with cond:
            cond.wait_for(lambda: ticks[0] >= first, timeout=600)
            window["t0"], window["p0"], window["k0"] = cpu_by_thread(), time.process_time(), ticks[0]
            window["s0"] = prof.snapshot() if prof is not None else {}
            cond.wait_for(lambda: ticks[0] >= last, timeout=600)
            window["t1"], window["p1"], window["k1"] = cpu_by_thread(), time.process_time(), ticks[0]
            window["s1"] = prof.snapshot() if prof is not None else {}

    prof = _Profiled() if profile else None
    sub = probe.subscribe("swarm/*/world/tick", on_tick)
    n_steps = sc.n_steps
    watcher = threading.Thread(target=watch, args=(_SKIP, n_steps - _TAIL), name="probe-watch", daemon=True)
    watcher.start()
    out_dir = Path(tempfile.mkdtemp(prefix="lieswarm-bench-profile-"))
    try:
        if prof is not None:
            prof.__enter__()
            main = prof.profiles.setdefault("MainThread", cProfile.Profile(time.thread_time))
            main.enable()
        result = run_in_process(sc, clock=clock, agents_per_process=_N // _BLOCKS, out_dir=out_dir, launcher=launcher,
                                recording=RecordingOptions(record=True, ghost=False), quiet=True)
    finally:
        if prof is not None:
            prof.profiles["MainThread"].disable()
            prof.__exit__()
        sub.undeclare()
        probe.close()
        shutil.rmtree(out_dir, ignore_errors=True)
    watcher.join(5)
    if "k1" not in window:
        raise RuntimeError(f"the run ended before its steady window ({ticks[0]} ticks): {result.failure}")
    k = window["k1"] - window["k0"]
    t0, t1 = window["t0"], window["t1"]
    roles: dict[str, float] = {}
    for name, c1 in t1.items():
        if name.startswith("probe"):
            continue
        roles[_role(name)] = roles.get(_role(name), 0.0) + c1 - t0.get(name, 0.0)
    total = window["p1"] - window["p0"]
    native = {name: c1 - t0.get(name, 0.0) for name, c1 in t1.items() if name.startswith("native ")}
    roles["other"] = roles.get("other", 0.0) + total - sum(roles.values())
    row = {role: 1e3 * s / k for role, s in sorted(roles.items())}
    row["other, by native thread"] = ", ".join(f"{name[7:]} {1e3 * s / k:.1f}" for name, s in
                                               sorted(native.items(), key=lambda kv: -kv[1]) if s > 0)
    row["total"] = 1e3 * total / k
    row["ticks"] = k
    if prof is not None:
        by = "cum" if os.environ.get(PROFILE_ENV) == "cum" else "own"
        row["top"] = {role: _top(window["s0"], window["s1"], role, k, 45 if by == "cum" else 16, by=by)
                      for role in roles if role != "other"}
    return row


def run(quick: bool) -> list[dict]:
    law = os.environ.get(LAW_ENV, "se3-random")
    profile = bool(os.environ.get(PROFILE_ENV))
    clock = os.environ.get(CLOCK_ENV, "lockstep")
    got = measure(law, profile=profile, duration_s=3.0 if quick else 4.0, clock=clock)
    top = got.pop("top", {})
    ticks = got.pop("ticks")
    native = got.pop("other, by native thread")
    rows = [{"role": role, "CPU-ms / tick": round(ms, 2), "ticks": ticks, "law": f"{law}, {clock}"}
            for role, ms in got.items()]
    rows.append({"role": "other, by native thread (clock ticks: 10 ms)", "CPU-ms / tick": None, "ticks": ticks,
                 "law": native})
    for role, text in top.items():
        print(f"\n== {role} (cProfile, the steady window) ==\n{text}")
    return rows
