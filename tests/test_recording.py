"""Rerun recordings of real runs: what is logged, read back with rr.chunk.RrdReader, and `swarm check` / render.

Real processes over real zenoh (`swarm run SCENARIO --out DIR`), real .rrd files. Short scenarios: every run
here is 4 agents for 2 s.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import shutil
import signal
import subprocess
import time
import warnings
from pathlib import Path

import msgspec
import numpy as np
import pytest

from swarm.scenario import EventSpec, GainsSpec, GraphSpec
from tests import _runs as R

SEED = 3
EPS_LOG10 = -3.0  # eps = 1e-3, the scenarios' default


def _sc(**kw):
    # k_c = k_p = 3 brings a 4-vehicle LIC ring within eps = 1e-3 in under two seconds, fault included
    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=2.0, seed=SEED)
    return msgspec.structs.replace(sc, gains=GainsSpec(k_c=3.0, k_p=3.0), **kw)


def _swarm(tmp_path: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(R.swarm_cmd(*args), capture_output=True, text=True, timeout=timeout, env=R.env(tmp_path),
                          cwd=R.ROOT)


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    """A coordinated lockstep run with a scripted link failure 0 ⇝ 1 over [0.5, 0.8) s (and a scripted `link` event
    that changes no decision: jitter 0 on a link without delay)."""
    tmp = tmp_path_factory.mktemp("faulted")
    sc = _sc(events=[EventSpec(t_s=0.5, action="fail", edge=(0, 1), for_s=0.3),
                     EventSpec(t_s=0.2, action="link", edge=(2, 3), jitter_ms=0.0)])
    proc, out = R.run(sc, tmp)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return sc, out, tmp


@pytest.fixture(scope="module")
def partitioned(tmp_path_factory):
    """Two disjoint cliques {0, 1} and {2, 3}: never coordinated, never uniformly connected."""
    tmp = tmp_path_factory.mktemp("partitioned")
    sc = _sc(graph=GraphSpec(kind="edges", edges=[(0, 1), (1, 0), (2, 3), (3, 2)]))
    proc, out = R.run(sc, tmp)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    return sc, out, tmp


# -- reading a recording back ------------------------------------------------------------------------


def _chunks(path: Path, entity: str):
    import rerun as rr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [c for c in rr.chunk.RrdReader(path).stream() if c.entity_path == entity]


def _rows(path: Path, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(ticks, values) of a temporal component, in tick order; values are Python lists (one per row)."""
    ticks, values = [], []
    for ch in _chunks(path, entity):
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        if component not in rb.schema.names:
            continue
        ticks += rb.column("tick").to_pylist()
        values += rb.column(component).to_pylist()
    order = np.argsort(ticks, kind="stable")
    return np.asarray(ticks)[order], [values[i] for i in order]


def _static(path: Path, entity: str, component: str):
    for ch in _chunks(path, entity):
        rb = ch.to_record_batch()
        if ch.is_static and component in rb.schema.names:
            return rb.column(component).to_pylist()[-1]
    return None


def _errors(path: Path) -> dict[str, np.ndarray]:
    """Series name → log10 error per tick, as logged under /errors."""
    names = _static(path, "/errors", "SeriesLines:names")
    _, rows = _rows(path, "/errors", "Scalars:scalars")
    values = np.asarray(rows, dtype=float)
    return {name.replace(" (target)", ""): values[:, i] for i, name in enumerate(names)}


# -- what the recording shows --------------------------------------------------------------------------


def test_errors_logged_converge_for_a_coordinated_run_and_not_for_a_partitioned_one(faulted, partitioned):
    _, out, _ = faulted
    err = _errors(out / "recording.rrd")
    tr, summary = R.load(out)
    assert summary["recording"].endswith("recording.rrd")
    assert len(err["E_LIC"]) == len(tr.t)
    assert err["E_LIC"][-1] < EPS_LOG10 < err["E_LIC"][0]  # the law's target, from above eps to below it
    assert np.all(err["eps = 0.001"] == EPS_LOG10)

    _, out_p, _ = partitioned
    err_p = _errors(out_p / "recording.rrd")
    assert err_p["E_LIC"][-1] > EPS_LOG10  # two cliques never agree
    # and the logged errors are the report's: the same numbers at the end of the run
    summary_p = json.loads((out_p / "summary.json").read_text())
    final = {e["metric"]: e["final"] for e in summary_p["convergence"]["errors"]}
    assert err_p["E_LIC"][-1] == pytest.approx(np.log10(final["E_LIC"]), abs=1e-9)


def test_the_ghost_is_the_reference_run_every_tick(faulted):
    """The ghost is read back from the reference's trajectory.npz a batch at a time: every tick, every pose."""
    from sim_world._reference import run_reference

    sc, out, _ = faulted
    ref = run_reference(sc)
    ticks, rows = _rows(out / "recording.rrd", "/ghost/world/agents", "Points3D:positions")
    np.testing.assert_array_equal(ticks, np.arange(sc.n_steps))
    pos = np.asarray(rows, dtype=float).reshape(sc.n_steps, sc.n_agents, 3)
    np.testing.assert_allclose(pos[..., :2], ref.g[..., :2, 2], atol=1e-5)  # positions are logged as float32


def test_scripted_fault_appears_at_its_time_and_in_the_link_states(faulted):
    sc, out, _ = faulted
    path = out / "recording.rrd"
    ticks, texts = _rows(path, "/events", "TextLog:text")
    events = {t[0]: int(k) for k, t in zip(ticks, texts, strict=True)}
    assert events["scripted fail 0→1 for 0.3 s"] == round(0.5 / sc.dt_s)
    assert events["scripted 0→1 healed after 0.3 s"] == round(0.8 / sc.dt_s)
    assert events["scripted link 2→3: jitter_ms 0"] == round(0.2 / sc.dt_s)
    assert any(text.startswith("agent 0 joined") for text in events)
    # the delivered graph has 0 ⇝ 1 off exactly over the fault
    tr, _ = R.load(out)
    off = np.flatnonzero(tr.adjacency[:, 1, 0] == 0)
    assert off.min() == round(0.5 / sc.dt_s) and off.max() == round(0.8 / sc.dt_s) - 1
    # the 3D links: a red (failed) arrow on every tick of the fault, and no red one otherwise
    lt, colours = _rows(path, "/world/links", "Arrows3D:colors")
    red = np.array([any(c == _rgba_u32((235, 50, 50, 255)) for c in row) for row in colours])
    assert set(lt[red]) == set(range(round(0.5 / sc.dt_s), round(0.8 / sc.dt_s)))


def _rgba_u32(rgba) -> int:
    r, g, b, a = rgba
    return (r << 24) | (g << 16) | (b << 8) | a


def test_graph_view_edges_follow_the_delivered_adjacency(faulted):
    _, out, _ = faulted
    tr, _ = R.load(out)
    ticks, rows = _rows(out / "recording.rrd", "/graph", "GraphEdges:edges")
    assert len(ticks) >= 3  # the ring, the fault, the heal: written on change only
    change = {int(t): {(int(e["first"]) if isinstance(e, dict) else int(e[0]),
                        int(e["second"]) if isinstance(e, dict) else int(e[1])) for e in row}
              for t, row in zip(ticks, rows, strict=True)}
    current: set = set()
    n = tr.n_agents
    for i, t in enumerate(np.rint(tr.t / tr.dt_s).astype(int)):
        current = change.get(int(t), current)
        k, j = np.nonzero(tr.adjacency[i] & ~np.eye(n, dtype=bool))
        assert current == set(zip(j.tolist(), k.tolist(), strict=True)), f"tick {t}"


def test_recorded_truth_equals_trajectory_npz_and_check_agrees_with_summary(faulted):
    from coordinator._rrd_check import read_recording

    _, out, tmp = faulted
    tr, summary = R.load(out)
    rec = read_recording(out / "recording.rrd")
    assert rec.complete and not rec.notes
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(rec.traj, name), getattr(tr, name), err_msg=name)
    proc = _swarm(tmp, "check", str(out / "recording.rrd"), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = json.loads(proc.stdout)
    assert got["convergence"]["t_coordinated_s"] == summary["convergence"]["t_coordinated_s"]
    assert got["uniform_connectivity"]["window_s"] == summary["uniform_connectivity"]["window_s"]
    assert got["summary_agrees"]["agrees"]
    text = _swarm(tmp, "check", str(out))  # a run directory works too, with the verdict table
    assert text.returncode == 0 and "COORDINATED and UNIFORMLY CONNECTED" in text.stdout


def test_check_exits_1_for_a_partitioned_run_and_2_for_a_foreign_file(partitioned, tmp_path):
    _, out, tmp = partitioned
    proc = _swarm(tmp, "check", str(out / "recording.rrd"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "NOT uniformly connected" in proc.stdout and "agrees with summary.json  yes" in proc.stdout
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    bad = _swarm(tmp_path, "check", str(junk))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    other = tmp_path / "other.rrd"  # a real Rerun file, but not one of ours
    script = (f"import rerun as rr; r = rr.RecordingStream('x'); r.save({str(other)!r}); "
              "r.log('/p', rr.Points3D([[0, 0, 0]])); r.flush()")
    subprocess.run([*R.swarm_cmd()[:1], "-c", script], check=True, env=R.env(tmp_path))
    foreign = _swarm(tmp_path, "check", str(other))
    assert foreign.returncode == 2 and "not a lieswarm recording" in foreign.stderr, foreign.stderr


def test_a_truncated_recording_is_still_checked(faulted, tmp_path):
    from coordinator._rrd_check import read_recording

    _, out, _ = faulted
    tr, _ = R.load(out)
    data = (out / "recording.rrd").read_bytes()
    cut = tmp_path / "recording.rrd"
    cut.write_bytes(data[: int(0.6 * len(data))])
    rec = read_recording(cut)
    assert not rec.complete and any("cut short" in note for note in rec.notes)
    T = len(rec.traj.t)
    assert 0 < T < len(tr.t)
    np.testing.assert_array_equal(rec.traj.g, tr.g[:T])  # what is there is exact
    proc = _swarm(tmp_path, "check", str(cut))
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    assert "INCOMPLETE" in proc.stdout and "cut short" in proc.stdout


def test_a_run_killed_mid_way_leaves_a_readable_recording(tmp_path):
    from coordinator._rrd_check import read_recording

    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=30.0, seed=SEED)
    out = tmp_path / "run"
    proc = subprocess.Popen(R.swarm_cmd("run", str(R.write(sc, tmp_path)), "--out", str(out), "--no-ghost"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=R.env(tmp_path), cwd=R.ROOT)
    rrd = out / "recording.rrd"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (rrd.exists() and rrd.stat().st_size > 100_000):
        time.sleep(0.1)
    run_id = json.loads((out / "run.json").read_text())["run_id"]
    proc.send_signal(signal.SIGKILL)  # no stop(), no close(): the file ends wherever the writer was
    proc.wait()
    deadline = time.monotonic() + 20
    while R.processes_of(run_id) and time.monotonic() < deadline:
        time.sleep(0.2)  # the children stop by themselves once the coordinator's token is gone
    for pid in R.processes_of(run_id):
        os.kill(pid, signal.SIGKILL)
    rec = read_recording(rrd)
    assert not rec.complete and 0 < len(rec.traj.t) < sc.n_steps
    check = _swarm(tmp_path, "check", str(rrd))
    assert check.returncode in (0, 1), check.stdout + check.stderr
    assert "INCOMPLETE" in check.stdout


def test_reference_rrd_round_trips(tmp_path):
    from coordinator._rrd_check import read_recording
    from swarm.trajectory import Trajectory

    sc = _sc()
    proc = _swarm(tmp_path, "reference", str(R.write(sc, tmp_path)), "--out", str(tmp_path / "ref"), "--rrd")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tr = Trajectory.load(tmp_path / "ref" / "trajectory.npz")
    rec = read_recording(tmp_path / "ref" / "recording.rrd")
    assert rec.complete and rec.meta["source"] == "reference"
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(rec.traj, name), getattr(tr, name), err_msg=name)
    assert _swarm(tmp_path, "check", str(tmp_path / "ref")).returncode == 0


def _vulkan_missing() -> str:
    if ctypes.util.find_library("vulkan") is None:
        return "libvulkan1 is not installed (apt-get install -y mesa-vulkan-drivers libvulkan1)"
    icds = [p for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d") for p in Path(d).glob("*.json")]
    if not icds:
        return "no Vulkan driver (apt-get install -y mesa-vulkan-drivers)"
    return ""


@pytest.mark.skipif(bool(_vulkan_missing()), reason=_vulkan_missing() or "vulkan present")
def test_headless_render_of_a_real_recording_is_not_blank(faulted, tmp_path):
    from PIL import Image

    from coordinator._recorder import VIEW_3D, render_png

    _, out, _ = faulted
    rrd = tmp_path / "recording.rrd"
    shutil.copy(out / "recording.rrd", rrd)
    png = render_png(rrd, tmp_path / "view3d.png", size=(960, 600), view_name=VIEW_3D, settle_s=3.0)
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[0] > 100 and img.shape[1] > 100
    colours = np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0)
    assert len(colours) > 50, "the 3D view is a flat fill"
    assert img.std() > 3.0
    # the agents' own colours are drawn (tab10 blue of agent 0, orange of agent 1), not only the grid
    for rgb in ((31, 119, 180), (255, 127, 14)):
        near = np.abs(img - np.asarray(rgb, dtype=float)).max(axis=-1) < 30
        assert near.sum() > 20, f"no pixel of agent colour {rgb}"
