"""Scale: one process per agent for N = 10, 20, 50, 100 against bare zenoh, and hosted blocks up to 10,000 agents.

Method: the runtime suite's (bench/runtime.py): real `swarm run --clock realtime` launches, CPU of every process
of the run from /proc over the steady-state window, world ticks per wall second, deadline misses, agent→agent
state latency from summary.json, start-up = launch → `coordinator: start` (every process ready: the coordinator
waits on liveliness tokens, with a progress bar, never on a sleep). The bare zenoh baseline is the same
processes, keys, sizes, QoS and rate with no law, no validation, no authentication (bench/_zenoh_baseline.py).

Hosted rows run `swarm run --agents-per-process M` (`swarm agent --ids LO-HI`): the agents of a block exchange
one batched message per process and tick, so they have no one-process-per-agent baseline; their figures are
absolute. The control rate is 20 Hz throughout (dt = 0.05 s), the ring graph of `tc-biinvariant-so3-ring`; the
10,000-agent rows (four blocks of 2,500, recording on; the full suite only, or named in LIESWARM_BENCH_SCALE_ONLY:
hosted-10000-4-se3-random, hosted-10000-4-so3-ring) also run SE(3) Theorem 1 on a sparse random digraph. Hosted
rows add the end of the run (done → exit, trajectory.npz, the recording, `swarm check`) and each role's peak
resident set (VmHWM).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.runtime import KEEP_ENV, _attempt, _r, _ratio, _run_baseline, _run_lieswarm, _scenario

__all__ = ["TITLE", "run"]

TITLE = "Scale: agents × 20 Hz × CPU × deadline misses × latency, per-process vs bare zenoh, and hosted blocks"

# only these rows (comma-separated tags as in the run directories: scale-10, hosted-1000-2, ...); all when unset
ONLY_ENV = "LIESWARM_BENCH_SCALE_ONLY"

_SCENARIO = "tc-biinvariant-so3-ring"
_DT_S = 0.05  # 20 Hz


# 10,000 agents in four hosted blocks of 2,500, 20 Hz, recording on: (tag, scenario, graph overrides, what)
_LARGE_N, _LARGE_BLOCKS = 10_000, 4
_LARGE = (
    ("se3-random", "tc-general-se3-ring", {"kind": "random", "p": 4 / (_LARGE_N - 1)},
     "SE(3) Theorem 1, sparse random digraph (mean in-degree 4)"),
    ("so3-ring", _SCENARIO, {}, "SO(3) Theorem 2 (tc_biinvariant), ring"),
)


def _sc(n: int, duration_s: float, name: str = _SCENARIO, graph: dict | None = None):
    import msgspec

    sc = _scenario(name, n_agents=n, duration_s=duration_s, startup_timeout_s=600.0)
    if graph:
        sc = msgspec.structs.replace(sc, graph=msgspec.structs.replace(sc.graph, **graph))
    return msgspec.structs.replace(sc, dt_s=_DT_S)


def _peak_rss(res) -> dict:
    """Each process's peak resident set (VmHWM from /proc, read at every sample), by role: the largest agent
    process's."""
    by_role: dict[str, int] = {}
    for pid, kb in res.launch.peak_rss_kb.items():
        role = res.launch.roles.get(pid, "other")
        by_role[role] = max(by_role.get(role, 0), kb)
    return {f"peak RSS {role} [MB]": _r(by_role[role] / 1e3, 0) for role in ("coordinator", "world", "agent")
            if role in by_role}


def _row(kind: str, n: int, processes: int, res, base=None) -> dict:
    sc = res.sc
    expected = n * sc.n_steps
    row = {"mode": kind, "N": n, "processes": processes, "rate [Hz]": round(1 / sc.dt_s),
           "CPU total [CPU-s/s]": _r(res.total_cpu), "CPU world [CPU-s/s]": _r(sum(res.cpu["world"])),
           "CPU agents [CPU-s/s]": _r(sum(res.cpu["agent"])),
           "CPU coordinator+recorder": _r(sum(res.cpu["coordinator"])),
           "CPU-ms / tick": _r(res.cpu_ms_per_tick, 2),
           "ticks/s": _r(res.tick_rate_hz, 2), "deadline misses world": res.world_misses,
           "deadline misses agents": f"{res.agent_misses} of {expected:,}",
           "stale-command agent-ticks": f"{res.stale_ticks} of {expected:,}",
           "latency p50 [ms]": _r(res.latency_ms.get("p50")), "latency p99 [ms]": _r(res.latency_ms.get("p99")),
           "start-up [s]": _r(res.startup_s, 1), "host busy [cores]": _r(res.host_busy, 2)}
    if base is not None:
        row |= {"bare zenoh CPU total": _r(base.total_cpu), "CPU ratio": _ratio(res.total_cpu, base.total_cpu),
                "CPU/tick ratio": _ratio(res.cpu_ms_per_tick, base.cpu_ms_per_tick),
                "bare zenoh ticks/s": _r(base.tick_rate_hz, 2),
                "bare zenoh latency p50/p99 [ms]":
                    f"{_r(base.latency_ms.get('p50'))} / {_r(base.latency_ms.get('p99'))}",
                "bare zenoh start-up [s]": _r(base.startup_s, 1)}
    return row


def _outputs(res, tmp: Path) -> dict:
    """What the end of a run left: trajectory.npz's size, the time from the world's `done` to the coordinator's
    exit, and how long `swarm check` takes on the recording."""
    out = tmp / res.launch.run_id / "run"
    row: dict = {}
    done = next((e["wall_s"] for e in res.summary.get("events", []) if e["source"] == "world"
                 and e["kind"] == "done"), None)
    if done is not None:
        row["done → exit [s]"] = _r(res.launch.t_end - res.launch.t_start - done, 1)
    npz = out / "trajectory.npz"
    if npz.is_file():
        row["trajectory.npz [MB]"] = _r(npz.stat().st_size / 1e6, 2)
    rrd = out / "recording.rrd"
    if rrd.is_file():
        row["recording [MB]"] = _r(rrd.stat().st_size / 1e6, 1)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "coordinator.cli", "check", str(rrd)], capture_output=True,
                              text=True, check=False)
        row["swarm check [s]"] = _r(time.monotonic() - t0, 1)
        row["swarm check exit"] = proc.returncode
    return row


def run(quick: bool) -> list[dict]:
    duration_s = 6.0 if quick else 10.0
    per_process = (10, 20) if quick else (10, 20, 50, 100)
    hosted = ((100, 2), (1000, 2)) if quick else ((100, 2), (300, 2), (1000, 2), (1000, 4))
    rows: list[dict] = []
    failed: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="lieswarm-bench-scale-"))
    keep = bool(os.environ.get(KEEP_ENV))
    only = {t for t in os.environ.get(ONLY_ENV, "").split(",") if t}

    def wanted(tag: str) -> bool:
        return not only or tag in only

    try:
        for n in per_process:
            if not wanted(f"scale-{n}"):
                continue
            sc = _sc(n, duration_s)
            lie = _attempt(f"lieswarm N={n}", lambda sc=sc, n=n: _run_lieswarm(sc, tmp, f"scale-{n}"), failed)
            base = _attempt(f"bare zenoh N={n}", lambda sc=sc, n=n: _run_baseline(sc, tmp, f"scale-zenoh-{n}"),
                            failed)
            if lie is not None:
                rows.append(_row("one process per agent", n, n + 2, lie, base))
        for n, processes in hosted:
            if not wanted(f"hosted-{n}-{processes}"):
                continue
            sc = _sc(n, duration_s)
            per = -(-n // processes)
            res = _attempt(f"hosted N={n} in {processes}", lambda sc=sc, n=n, per=per, p=processes: _run_lieswarm(
                sc, tmp, f"hosted-{n}-{p}", extra=("--agents-per-process", str(per), "--no-ghost"),
                n_processes=p + 2, grace_s=600.0), failed)  # the end of a large run: report, recording
            if res is not None:
                rows.append(_row(f"hosted, {per} agents per process", n, processes + 2, res) | _outputs(res, tmp)
                            | _peak_rss(res))
        for tag, name, graph, what in _LARGE:
            full_tag = f"hosted-{_LARGE_N}-{_LARGE_BLOCKS}-{tag}"
            if not (wanted(full_tag) if only else not quick):  # minutes each: the full suite, or asked for by tag
                continue
            sc = _sc(_LARGE_N, 10.0, name, graph)
            per = _LARGE_N // _LARGE_BLOCKS
            res = _attempt(f"hosted N={_LARGE_N} {tag}", lambda sc=sc, t=full_tag, per=per: _run_lieswarm(
                sc, tmp, t, extra=("--agents-per-process", str(per), "--no-ghost"), n_processes=_LARGE_BLOCKS + 2,
                grace_s=900.0), failed)
            if res is not None:
                rows.append(_row(f"hosted, {per} agents per process: {what}", _LARGE_N, _LARGE_BLOCKS + 2, res)
                            | _outputs(res, tmp) | _peak_rss(res))
    finally:
        if keep:
            rows.append({"mode": "run directories", "N": None, "notes": f"kept in {tmp}"})
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return rows + failed


def summary(rows: list[dict]) -> list[str]:
    out = []
    for row in rows:
        if "ticks/s" not in row:
            continue
        kept = row["ticks/s"] is not None and row["ticks/s"] >= 0.99 * row["rate [Hz]"]
        text = (f"{row['mode']}: N={row['N']}: {row['ticks/s']} ticks/s of {row['rate [Hz]']} "
                f"({'kept up' if kept else 'fell behind'}), CPU {row['CPU total [CPU-s/s]']} CPU-s/s")
        if row.get("CPU ratio") is not None:
            text += f" = {row['CPU ratio']}× bare zenoh"
        out.append(text)
    out += [f"FAILED: {row['run']}: {row['error'][:200]}" for row in rows if "error" in row]
    return out
