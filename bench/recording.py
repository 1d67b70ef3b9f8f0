"""Recording suite: the recorder's CPU as a share of the world's tick, and the .rrd size per 100 agent-minutes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from swarm.scenario import load_scenario

TITLE = "Recording: recorder CPU per world tick (target ≤ 5 %) and .rrd size per 100 agent-minutes"
ROOT = Path(__file__).resolve().parent.parent


def _run(sc, clock: str, tmp: Path) -> dict:
    (tmp / "sc.toml").write_text(sc.to_toml())
    out = tmp / f"run-{clock}"
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp), "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-m", "coordinator.cli", "run", str(tmp / "sc.toml"), "--clock", clock,
                    "--out", str(out), "--no-ghost"], env=env, cwd=ROOT, capture_output=True, timeout=900)
    return json.loads((out / "summary.json").read_text())


def run(quick: bool) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, clock, duration_s in (("se2-steering-switch", "lockstep", 10.0 if quick else 50.0),
                                        ("se2-steering-switch", "realtime", 10.0 if quick else 30.0)):
            sc = load_scenario(name, duration_s=duration_s)
            s = _run(sc, clock, Path(tmp))
            rec = s.get("recorder", {})
            ticks = max(1, s["ticks"])
            # lockstep: a world tick lasts what the whole swarm needs; realtime: the physics period
            tick_ms = 1e3 * s["wall_s"] / ticks if clock == "lockstep" else 1e3 * sc.dt_s
            cpu_us = rec.get("cpu_per_tick_us")
            rows.append({"scenario": name, "clock": clock, "N": sc.n_agents, "ticks": ticks,
                         "world tick ms": tick_ms, "recorder CPU µs/tick": cpu_us,
                         "share of tick": (cpu_us / 1e3 / tick_ms) if cpu_us else None,
                         "target ≤ 5 %": (cpu_us / 1e3 / tick_ms <= 0.05) if cpu_us else None,
                         "MB per 100 agent-min": rec.get("bytes_per_agent_minute", 0) * 100 / 1e6,
                         "rrd MB": rec.get("bytes", 0) / 1e6})
    return rows
