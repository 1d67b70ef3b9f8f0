"""Recording suite: the recorder's CPU as a share of the world's tick, the .rrd size per 100 agent-minutes, and a
large swarm's recording against its raw float64 truth.

The size rows record the reference swarm of the scale suite's scenario (`tc-biinvariant-so3-ring`, 20 Hz, 10 s)
through `log_trajectory`, the path of `swarm reference --rrd` and of the live recorder's logging: raw truth =
N · ticks · (d² + n + m) · 8 bytes (g, ξ, aux as float64), the target ≤ 1.25× it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from swarm.scenario import load_scenario

TITLE = ("Recording: recorder CPU per world tick (target ≤ 5 %), .rrd size per 100 agent-minutes, and a large "
         "swarm's .rrd against its raw truth (target ≤ 1.25×)")
SIZE_SCENARIO, SIZE_DT_S, SIZE_DURATION_S, SIZE_TARGET = "tc-biinvariant-so3-ring", 0.05, 10.0, 1.25
ROOT = Path(__file__).resolve().parent.parent


def _run(sc, clock: str, tmp: Path) -> dict:
    (tmp / "sc.toml").write_text(sc.to_toml())
    out = tmp / f"run-{clock}"
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp), "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-m", "coordinator.cli", "run", str(tmp / "sc.toml"), "--clock", clock,
                    "--out", str(out), "--no-ghost"], env=env, cwd=ROOT, capture_output=True, timeout=900)
    return json.loads((out / "summary.json").read_text())


def size_row(n: int, tmp: Path, *, name: str = SIZE_SCENARIO, dt_s: float = SIZE_DT_S,
             duration_s: float = SIZE_DURATION_S) -> dict:
    """The reference swarm of N agents recorded, against its raw float64 truth."""
    import time

    import msgspec

    from coordinator.recording import log_trajectory
    from sim_world import run_reference

    sc = msgspec.structs.replace(load_scenario(name, n_agents=n, duration_s=duration_s), dt_s=dt_s)
    traj = run_reference(sc)
    G, law = sc.lie_group(), sc.build_law()
    ticks = len(traj.t)
    raw = n * ticks * (G.matrix_dim ** 2 + G.dim + law.aux_dim) * 8
    path = tmp / f"size-{n}.rrd"
    t0 = time.process_time()
    log_trajectory(traj, sc, path, source="reference")
    cpu_s = time.process_time() - t0
    size = path.stat().st_size
    path.unlink()
    return {"section": "size", "scenario": name, "N": n, "ticks": ticks, "raw truth MB": raw / 1e6,
            "recording MB": size / 1e6, "ratio": size / raw, f"target ≤ {SIZE_TARGET}×": size / raw <= SIZE_TARGET,
            "logging CPU s": cpu_s}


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
        for n in (1000,) if quick else (1000, 10_000):
            rows.append(size_row(n, Path(tmp)))
    return rows
