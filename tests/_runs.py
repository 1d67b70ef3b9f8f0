"""Helpers for tests that run the real distributed swarm: real processes, real zenoh on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import msgspec

from swarm.scenario import GraphSpec, Scenario, ScheduleSpec, load_scenario
from swarm.trajectory import Trajectory

ROOT = Path(__file__).resolve().parent.parent


def env(tmp_path: Path) -> dict:
    xdg = tmp_path / "xdg"
    xdg.mkdir(exist_ok=True)
    return {**os.environ, "XDG_CONFIG_HOME": str(xdg), "PYTHONPATH": str(ROOT)}


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "coordinator.cli", *args]


def scenario(name: str, *, graph: str | None = None, **overrides) -> Scenario:
    sc = load_scenario(name, **overrides)
    if graph == "switch":
        # three classes of 0.3 s each: every class is active within a one-second test run
        sc = msgspec.structs.replace(sc, graph=GraphSpec(kind="switch", schedule=ScheduleSpec(kind="periodic",
                                                                                            dwell_s=0.3)))
    elif graph is not None:
        sc = msgspec.structs.replace(sc, graph=GraphSpec(kind=graph))
    return sc


def write(sc: Scenario, tmp_path: Path, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(sc.to_toml())
    return path


def run(sc: Scenario, tmp_path: Path, *args: str, timeout: float = 180.0,
        default_out: bool = False) -> tuple[subprocess.CompletedProcess, Path]:
    """`swarm run` into tmp_path/run; default_out: without --out, from tmp_path, into the directory the run chose
    (its last line says which: `... wrote runs/<run-id>`)."""
    out = tmp_path / "run"
    where = [] if default_out else ["--out", str(out)]
    proc = subprocess.run(swarm_cmd("run", str(write(sc, tmp_path)), *where, *args), capture_output=True, text=True,
                          timeout=timeout, env=env(tmp_path), cwd=tmp_path if default_out else ROOT)
    if default_out:
        out = tmp_path / proc.stdout.rstrip().rsplit(" wrote ", 1)[-1]
    return proc, out


def load(out: Path) -> tuple[Trajectory, dict]:
    return Trajectory.load(out / "trajectory.npz"), json.loads((out / "summary.json").read_text())


def processes_of(run_id: str) -> list[int]:
    """PIDs whose command line names this run id (children of a run that should be gone)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if run_id.encode() in cmd:
            pids.append(int(d.name))
    return pids
