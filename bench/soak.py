"""Soak: a long realtime run of 20 agents under bursty loss — resident memory stays flat, no message is lost
that the channel model did not decide, the recording stays readable. A benchmark, not a test (10 minutes).

At 20 Hz, not the 50 Hz of the runtime suite: 20 agent processes at 50 Hz saturate this 2-core machine (a sixth
of the agents' periods missed their deadline, the world fell behind and re-based its schedule, and the swarm did
not coordinate in 10 minutes), and a soak measures what a run costs over time, not how an overloaded host copes.
`SOAK_RATE_HZ` in the environment overrides it, and `SOAK_DURATION_S` the duration (a shorter look at the slope).

Memory is sampled every 2 s per process from /proc. Warm-up ends a minute into the run (a quarter of a shorter
one). The ghost — the reference run of the same scenario, computed by a child process at start — is logged into
the recording once, when it is done: a step in the coordinator's memory, shown on its own; the slope is the
least-squares fit of RSS from the later of warm-up and that step to the world's last tick. What the coordinator
does after the last tick (trajectory.npz, the convergence report, reconciling the recording) scales with the run
by the trajectory contract, and is reported as its own peak. The series and the run's summary.json are kept in
bench/results/soak-detail.json; `rows_of(json.load(...))` renders the tables again from them.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from swarm.scenario import BurstSpec, ChannelSpec, GraphSpec, load_scenario

TITLE = "Soak: 20 agents, realtime, Gilbert–Elliott loss — memory, message accounting, recording"
ROOT = Path(__file__).resolve().parent.parent
N_AGENTS = 20
RATE_HZ = float(os.environ.get("SOAK_RATE_HZ", "20"))
SAMPLE_S = 2.0  # the memory probe's period
GHOST_SETTLE_S = 15.0  # from the ghost process's exit until its poses are in the recording
DETAIL = ROOT / "bench" / "results" / "soak-detail.json"
FLAT_MB_PER_MIN = 0.5  # flat: over a 10-minute run, less than 5 MB on a process of 60–250 MB
SEC_MEMORY = ("resident memory (MB; agents: mean over processes; slope: the steepest process, fitted from warm-up "
              "or the ghost's step, whichever is later, to the last tick; peak: after the last tick, while the "
              "coordinator writes trajectory.npz and reconciles the recording — for the ghost, its own)")


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _ppid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def _processes(run_id: str, coordinator_pid: int) -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"coordinator.cli" not in cmd:
            continue
        if run_id.encode() in cmd:
            role = "world" if b"world" in cmd else "agent" if b"agent" in cmd else "coordinator"
        elif b"reference" in cmd and _ppid(int(d.name)) == coordinator_pid:
            role = "ghost reference"  # the recorder's child (`swarm reference`): its memory is not the coordinator's
        else:
            continue
        out[int(d.name)] = role
    return out


def _slope_mb_per_min(series: list[tuple[float, int]]) -> float | None:
    if len(series) < 3:
        return None
    t = np.array([s for s, _ in series]) / 60.0
    mb = np.array([kb for _, kb in series]) / 1024.0
    return float(np.polyfit(t, mb, 1)[0])


def run(quick: bool) -> list[dict]:
    duration_s = float(os.environ.get("SOAK_DURATION_S", 40.0 if quick else 600.0))
    warm_s = min(60.0, 0.25 * duration_s)
    sc = load_scenario("tc-biinvariant-so3-ring", n_agents=N_AGENTS, duration_s=duration_s, dt_s=1.0 / RATE_HZ)
    sc = msgspec.structs.replace(sc, graph=GraphSpec(kind="ring"),
                                 channel=ChannelSpec(burst=BurstSpec(p_enter=0.05, p_exit=0.2)))
    samples: dict[int, list[tuple[float, int]]] = {}
    roles: dict[int, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        (tmp_path / "sc.toml").write_text(sc.to_toml())
        run_id = f"soak-{os.getpid()}"
        out = tmp_path / "run"
        env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path), "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen([sys.executable, "-m", "coordinator.cli", "run", str(tmp_path / "sc.toml"),
                                 "--clock", "realtime", "--run-id", run_id, "--out", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
                                start_new_session=True)
        t0 = time.monotonic()
        started: list[float] = []

        def read_stderr() -> None:  # the coordinator's status lines; the start line is when the run's clock starts
            for line in proc.stderr:
                if not started and re.search(r"coordinator: start:", line):
                    started.append(time.monotonic() - t0)

        reader = threading.Thread(target=read_stderr, daemon=True)
        reader.start()
        try:
            while proc.poll() is None:
                now = time.monotonic() - t0
                for pid, role in _processes(run_id, proc.pid).items():
                    kb = _rss_kb(pid)
                    if kb is not None:
                        roles[pid] = role
                        samples.setdefault(pid, []).append((now, kb))
                time.sleep(SAMPLE_S)  # the probe's period: it samples, it does not synchronise with anything
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
        reader.join(timeout=5.0)
        summary = json.loads((out / "summary.json").read_text())
        check = None
        rrd = out / "recording.rrd"
        if rrd.exists():
            res = subprocess.run([sys.executable, "-m", "coordinator.cli", "check", str(rrd), "--json"],
                                 capture_output=True, text=True, env=env, cwd=ROOT)
            try:
                check = {"exit": res.returncode, **json.loads(res.stdout)}
            except ValueError:
                check = {"exit": res.returncode}
    t_start = started[0] if started else 0.0
    done = [e["wall_s"] for e in summary.get("events", []) if e["source"] == "world" and e["kind"] == "done"]
    # the raw series and the run's summary next to the table, to look into a figure afterwards
    detail = {"duration_s": duration_s, "rate_hz": RATE_HZ, "t_start_s": t_start, "t_warm_s": t_start + warm_s,
              "t_last_tick_s": t_start + (done[0] if done else duration_s),
              "rss_kb": {f"{roles[p]} {p}": s for p, s in samples.items()}, "summary": summary, "check": check}
    DETAIL.parent.mkdir(exist_ok=True)
    DETAIL.write_text(json.dumps(detail, default=str))
    return rows_of(detail)


def rows_of(detail: dict) -> list[dict]:
    """The tables, from a run's detail (`bench/results/soak-detail.json` can be rendered again with this)."""
    series = {k: [(float(t), int(kb)) for t, kb in v] for k, v in detail["rss_kb"].items()}
    ghost = [v for k, v in series.items() if k.startswith("ghost reference")]
    # The ghost (the reference run of the same scenario, computed by a child at start) is logged into the recording
    # once, when it is done: a step in the coordinator's memory, not a growth. The slope is fitted after it.
    t_ghost = max(v[-1][0] for v in ghost) + GHOST_SETTLE_S if ghost else None
    t_flat = max(detail["t_warm_s"], t_ghost) if t_ghost is not None else detail["t_warm_s"]
    # the coordinator turns to trajectory.npz a moment before the world's done event is heard
    t_end = detail["t_last_tick_s"] - 2 * SAMPLE_S
    summary = detail["summary"]
    rows = _memory_rows(series, detail["t_warm_s"], t_ghost, t_flat, t_end)
    rows += _message_rows(summary)
    rows.append(_run_row(summary, detail["check"], detail["duration_s"], detail.get("rate_hz", RATE_HZ)))
    return rows


def _at(s: list[tuple[float, int]], t: float) -> float:
    """MB at the first sample from time t on (the last one if none)."""
    return next((kb for ts, kb in s if ts >= t), s[-1][1]) / 1024


def _memory_rows(series, t_warm: float, t_ghost: float | None, t_flat: float, t_end: float) -> list[dict]:
    rows = []
    for role in ("coordinator", "world", "agent", "ghost reference"):
        mine = [v for k, v in series.items() if k.rsplit(" ", 1)[0] == role]
        if not mine:
            continue
        if role == "ghost reference":  # a computation of its own, not a process that runs with the run
            rows.append({"section": SEC_MEMORY, "role": role, "processes": len(mine),
                         "peak": max(kb for v in mine for _, kb in v) / 1024})
            continue
        slopes = [x for x in (_slope_mb_per_min([(t, kb) for t, kb in v if t_flat <= t <= t_end]) for v in mine)
                  if x is not None]
        after = [kb / 1024 for v in mine for t, kb in v if t > t_end + 2 * SAMPLE_S]
        rows.append({"section": SEC_MEMORY, "role": role, "processes": len(mine),
                     "at warm-up": float(np.mean([_at(v, t_warm) for v in mine])),
                     "after the ghost": float(np.mean([_at(v, t_ghost) for v in mine])) if t_ghost else None,
                     "near the last tick": float(np.mean([_last_before(v, t_end) for v in mine])),
                     "slope MB/min": max(slopes, key=abs) if slopes else None,
                     "fitted over s": round(t_end - t_flat), "peak": max(after) if after else None})
    return rows


def _last_before(s: list[tuple[float, int]], t: float) -> float:
    before = [kb for ts, kb in s if ts <= t]
    return (before[-1] if before else s[-1][1]) / 1024


def _message_rows(summary: dict) -> list[dict]:
    links = summary.get("links", [])
    agents = [c for src, c in summary.get("counters", {}).items() if src.startswith("agent/")]

    def total(key: str) -> int:
        return int(sum(a.get(key, 0) for a in agents))

    sec = ("messages (published: per publisher; the rest per link, each state once per neighbour that hears it; "
           "received counts what arrived, the channel model then drops some)")
    return [
        {"section": sec, "what": "states", "published": total("states sent"),
         "superseded before publishing (counted)": total("states superseded"),
         "sent over links": sum(lk["sent"] for lk in links), "received": sum(lk["received"] for lk in links),
         "lost by zenoh (sequence gaps)": sum(lk["dropped_zenoh"] for lk in links),
         "dropped by the channel model": sum(lk["dropped_channel"] for lk in links),
         "longest put ms": max((a.get("longest put (ms)", 0) for a in agents), default=None)},
        {"section": sec, "what": "commands", "published": total("commands sent"),
         "superseded before publishing (counted)": total("commands superseded")},
    ]


def _run_row(summary: dict, check: dict | None, duration_s: float, rate_hz: float) -> dict:
    world = summary.get("counters", {}).get("world", {})
    agents = [c for src, c in summary.get("counters", {}).items() if src.startswith("agent/")]
    ticks = summary.get("n_steps") or 1
    conv = summary.get("convergence") or {}
    return {"section": "run and recording", "duration s": duration_s, "rate Hz": rate_hz,
            "ticks": f"{summary['ticks']}/{summary['n_steps']}",
            "world deadline misses %": 100.0 * world.get("deadline misses", 0) / ticks,
            "agent deadline misses %": 100.0 * sum(a.get("deadline misses", 0) for a in agents)
            / max(1, ticks * len(agents)),
            "counters missing": len(summary.get("counters_missing", [])),
            "coordinated": conv.get("coordinated"), "t_coordinated s": conv.get("t_coordinated_s"),
            "recording MB": (summary.get("recorder") or {}).get("bytes", 0) / 1e6,
            "recording readable": None if check is None else check["exit"] in (0, 1) and "ticks" in check,
            "recorded ticks": None if check is None else check.get("ticks"),
            "swarm check agrees": None if check is None else (check.get("summary_agrees") or {}).get("agrees")}


def summary(rows: list[dict]) -> list[str]:
    out = []
    for r in rows:
        if r.get("slope MB/min") is not None:
            flat = abs(r["slope MB/min"]) < FLAT_MB_PER_MIN
            out.append(f"{r['role']}: {'flat' if flat else 'NOT flat'} ({r['slope MB/min']:+.2f} MB/min over "
                       f"{r['fitted over s']} s, {r['at warm-up']:.0f} → {r['near the last tick']:.0f} MB; target "
                       f"|slope| < {FLAT_MB_PER_MIN:g} MB/min)")
    states = next((r for r in rows if r.get("what") == "states"), None)
    if states:
        z = states["lost by zenoh (sequence gaps)"]
        out.append(f"states lost without a decision (zenoh): {z} of {states['sent over links']:,} sent over links"
                   + (" — every other loss was the channel model's, or a supersession counted by its sender"
                      if z == 0 else ""))
    return out
