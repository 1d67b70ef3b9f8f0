"""Helpers for tests that run the real distributed swarm: real processes, real zenoh on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np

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


# -- reading a Rerun recording back (rr.chunk.RrdReader) ------------------------------------------------


def rrd_chunks(path: Path, entity: str | None = None) -> list:
    import warnings

    import rerun as rr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [c for c in rr.chunk.RrdReader(path).stream() if entity is None or c.entity_path == entity]


def rrd_rows(path: Path, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(ticks, values) of a temporal component, in tick order; values are Python lists (one per row)."""
    ticks, values = [], []
    for ch in rrd_chunks(path, entity):
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        if component not in rb.schema.names:
            continue
        ticks += rb.column("tick").to_pylist()
        values += rb.column(component).to_pylist()
    order = np.argsort(ticks, kind="stable")
    return np.asarray(ticks, dtype=np.int64)[order], [values[i] for i in order]


def rrd_static(path: Path, entity: str, component: str):
    for ch in rrd_chunks(path, entity):
        rb = ch.to_record_batch()
        if ch.is_static and component in rb.schema.names:
            return rb.column(component).to_pylist()[-1]
    return None


def rrd_events(path: Path) -> list[tuple[int, str, str]]:
    """(tick, level, text) of the recording's /events log, in tick order."""
    ticks, texts = rrd_rows(path, "/events", "TextLog:text")
    _, levels = rrd_rows(path, "/events", "TextLog:level")
    return [(int(t), lv[0], tx[0]) for t, lv, tx in zip(ticks, levels, texts, strict=True)]


def rrd_link_latency(path: Path) -> dict[tuple[int, int], np.ndarray]:
    """(j, k) → the per-link latency series (ms) the receiving agents reported, as logged under /links/latency_ms."""
    prefix = "/links/latency_ms/"
    out = {}
    for entity in sorted({c.entity_path for c in rrd_chunks(path) if c.entity_path.startswith(prefix)}):
        j, k = (int(x) for x in entity[len(prefix):].split("-"))
        _, rows = rrd_rows(path, entity, "Scalars:scalars")
        out[(j, k)] = np.asarray(rows, dtype=float).ravel()
    return out
