"""Soak: a long realtime run of 20 agents under bursty loss — resident memory stays flat, no message is lost
that the channel model did not decide, the recording stays readable. A benchmark, not a test (10 minutes)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from swarm.scenario import BurstSpec, ChannelSpec, GraphSpec, load_scenario

TITLE = "Soak: 20 agents, realtime, Gilbert–Elliott loss — memory, zenoh drops, recording"
ROOT = Path(__file__).resolve().parent.parent


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _processes(run_id: str) -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if run_id.encode() in cmd and b"coordinator.cli" in cmd:
            # the ghost is a `swarm reference` child of the coordinator: its memory is not the coordinator's
            role = ("world" if b"world" in cmd else "agent" if b"agent" in cmd
                    else "ghost reference" if b"reference" in cmd else "coordinator")
            out[int(d.name)] = role
    return out


def run(quick: bool) -> list[dict]:
    duration_s = 40.0 if quick else 600.0
    sc = load_scenario("tc-biinvariant-so3-ring", n_agents=20, duration_s=duration_s, dt_s=0.02)
    sc = msgspec.structs.replace(sc, graph=GraphSpec(kind="ring"),
                                 channel=ChannelSpec(burst=BurstSpec(p_enter=0.05, p_exit=0.2)))
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        (tmp_path / "sc.toml").write_text(sc.to_toml())
        run_id = f"soak-{os.getpid()}"
        out = tmp_path / "run"
        env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path), "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen([sys.executable, "-m", "coordinator.cli", "run", str(tmp_path / "sc.toml"),
                                 "--clock", "realtime", "--run-id", run_id, "--out", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=ROOT,
                                start_new_session=True)
        samples: dict[str, list[tuple[float, int]]] = {}
        t0 = time.monotonic()
        try:
            while proc.poll() is None:
                now = time.monotonic() - t0
                by_role: dict[str, int] = {}
                for pid, role in _processes(run_id).items():
                    kb = _rss_kb(pid)
                    if kb is not None:
                        by_role[role] = max(by_role.get(role, 0), kb)
                for role, kb in by_role.items():
                    samples.setdefault(role, []).append((now, kb))
                time.sleep(2.0)  # sampling period of the memory probe
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
        summary = json.loads((out / "summary.json").read_text())
        check = None
        rrd = out / "recording.rrd"
        if rrd.exists():
            check = subprocess.run([sys.executable, "-m", "coordinator.cli", "check", str(rrd)], capture_output=True,
                                   text=True, env=env, cwd=ROOT).returncode
    links = summary.get("links", [])
    rows = []
    for role, series in sorted(samples.items()):
        # after start-up (first 20 % of the run): growth of the largest process of that role
        settled = [kb for t, kb in series if t > 0.2 * duration_s] or [kb for _, kb in series]
        rows.append({"role": role, "duration_s": duration_s, "rss_start_mb": settled[0] / 1024,
                     "rss_end_mb": settled[-1] / 1024, "rss_max_mb": max(settled) / 1024,
                     "growth": settled[-1] / settled[0] if settled[0] else None})
    rows.append({"role": "links", "duration_s": duration_s,
                 "sent": sum(lk["sent"] for lk in links), "received": sum(lk["received"] for lk in links),
                 "dropped_zenoh": sum(lk["dropped_zenoh"] for lk in links),
                 "dropped_channel": sum(lk["dropped_channel"] for lk in links),
                 "ticks": f"{summary['ticks']}/{summary['n_steps']}",
                 "coordinated": summary.get("convergence", {}).get("coordinated"),
                 "swarm check exit": check})
    return rows
