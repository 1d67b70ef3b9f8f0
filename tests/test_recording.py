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
from pathlib import Path

import msgspec
import numpy as np
import pytest

from swarm._scenario import ChannelSpec, LinkOverrideSpec
from swarm.scenario import EventSpec, GainsSpec, GraphSpec
from tests import _runs as R
from tests import _support as S

SEED = 3
EPS_LOG10 = -3.0  # eps = 1e-3, the scenarios' default
DELAY_MS = 100.0  # the faulted run's link 2 ⇝ 3: a constant channel-model delay
print(f"recording tests: seed {SEED}")
# the module-scoped runs (`faulted`, `partitioned`) are made once: all of this module's tests on one xdist worker
pytestmark = pytest.mark.xdist_group("recording")


def _sc(**kw):
    # k_c = k_p = 3 brings a 4-vehicle LIC ring within eps = 1e-3 in under two seconds, fault included
    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=2.0, seed=SEED)
    return msgspec.structs.replace(sc, gains=GainsSpec(k_c=3.0, k_p=3.0), **kw)


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    """A coordinated lockstep run with a scripted link failure 0 ⇝ 1 over [0.5, 0.8) s, link 2 ⇝ 3 delayed, and a
    scripted `link` event that changes no decision (jitter 0 on 1 ⇝ 2, a link without delay)."""
    tmp = tmp_path_factory.mktemp("faulted")
    sc = _sc(events=[EventSpec(t_s=0.5, action="fail", edge=(0, 1), for_s=0.3),
                     EventSpec(t_s=0.2, action="link", edge=(1, 2), jitter_ms=0.0)],
             channel=ChannelSpec(links=[LinkOverrideSpec(edge=(2, 3), delay_ms=DELAY_MS, delay_dist="constant")]))
    proc, out = R.run(sc, tmp)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return sc, out, tmp


@pytest.fixture(scope="module")
def partitioned(tmp_path_factory):
    """Two disjoint cliques {0, 1} and {2, 3}: never coordinated, never uniformly connected."""
    tmp = tmp_path_factory.mktemp("partitioned")
    sc = _sc(graph=GraphSpec(kind="edges", edges=[(0, 1), (1, 0), (2, 3), (3, 2)]))
    proc, out = R.run(sc, tmp, "--agents-per-process", "2")  # a hosted block per clique: fewer start-ups
    assert proc.returncode == 1, proc.stdout + proc.stderr
    return sc, out, tmp


# -- reading a recording back ------------------------------------------------------------------------


_rows, _static = R.rrd_rows, R.rrd_static


def _errors(path: Path) -> dict[str, np.ndarray]:
    """Series name → log10 error per tick, as logged under /errors."""
    names = _static(path, "/errors", "SeriesLines:names")
    _, rows = _rows(path, "/errors", "Scalars:scalars")
    values = np.asarray(rows, dtype=float)
    return {name.replace(" (target)", ""): values[:, i] for i, name in enumerate(names)}


# -- what the recording shows --------------------------------------------------------------------------


@pytest.mark.integration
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


@pytest.mark.integration
def test_the_ghost_is_the_reference_run_every_tick(faulted):
    """The ghost is read back from the reference's trajectory.npz a batch at a time: every tick, every pose."""
    from sim_world._reference import run_reference

    sc, out, _ = faulted
    ref = run_reference(sc)
    ticks, rows = _rows(out / "recording.rrd", "/ghost/world/agents", "Points3D:positions")
    np.testing.assert_array_equal(ticks, np.arange(sc.n_steps))
    pos = np.asarray(rows, dtype=float).reshape(sc.n_steps, sc.n_agents, 3)
    np.testing.assert_allclose(pos[..., :2], ref.g[..., :2, 2], atol=1e-5)  # positions are logged as float32
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recorder"]["ghost"] == "recorded" and summary["recorder"]["failure"] is None


@pytest.mark.integration
def test_scripted_fault_appears_at_its_time_and_in_the_link_states(faulted):
    sc, out, _ = faulted
    path = out / "recording.rrd"
    ticks, texts = _rows(path, "/events", "TextLog:text")
    events = {t[0]: int(k) for k, t in zip(ticks, texts, strict=True)}
    assert events["scripted fail 0→1 for 0.3 s"] == round(0.5 / sc.dt_s)
    assert events["scripted 0→1 healed after 0.3 s"] == round(0.8 / sc.dt_s)
    assert events["scripted link 1→2: jitter_ms 0"] == round(0.2 / sc.dt_s)
    # the joins heard together at start-up are one line per role
    assert "agents 0–3 joined" in events and "world joined" in events
    assert not any(text.startswith("agent 0 joined") for text in events)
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


@pytest.mark.integration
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


@pytest.mark.integration
def test_circle_centre_estimates_converge_to_the_reference_circle_centre(faulted):
    """SE(2): each agent's circle-centre estimate (from its own auxiliary state) ends on the reference's circle."""
    from sim_world._reference import run_reference
    from swarm import metrics as M

    sc, out, _ = faulted
    G, law = sc.lie_group(), sc.build_law()
    ref = run_reference(sc)
    truth = M.se2_circle_centres(G, ref.g[-1], ref.xi[-1]).centres_m  # (N, 2): the true motion's centres
    centre = truth.mean(axis=0)
    assert np.ptp(truth, axis=0).max() < 1e-3  # LIC: one common circle
    ticks, rows = _rows(out / "recording.rrd", "/world/estimate", "Points3D:positions")
    assert len(ticks) == sc.n_steps and all(len(r) == sc.n_agents for r in rows)
    first, last = (np.asarray(rows[i], dtype=float)[:, :2] for i in (0, -1))
    err0, err1 = (np.linalg.norm(x - centre, axis=1).max() for x in (first, last))
    print(f"circle-centre estimates: {err0:.3g} m from the reference's centre at t = 0, {err1:.3g} m at the end")
    assert err1 < 1e-3 < 0.1 < err0
    # and they are the agents' own estimates: the logged truth's aux, not the true velocities
    tr, _ = R.load(out)
    own = M.se2_circle_centres(G, tr.g[0], law.eta_left(tr.aux[0])).centres_m
    np.testing.assert_allclose(first, own, atol=1e-4)


@pytest.mark.parametrize("name", ["tc-general-se3-ring", "tc-general-so3-ring"])
def test_helix_and_rotation_axis_estimates_converge_to_the_true_axis(name, tmp_path):
    """SE(3) helix axis and SO(3) rotation axis, each agent's estimate, through the recorder's own logging code
    (the reference run logged by `log_trajectory`, as `swarm reference --rrd` does: no live run needed)."""
    from coordinator.recording import log_trajectory
    from sim_world._reference import run_reference
    from swarm import metrics as M

    sc = R.scenario(name, n_agents=4, duration_s=4.0, seed=SEED)
    G = sc.lie_group()
    ref = run_reference(sc)
    path = log_trajectory(ref, sc, tmp_path / "ref.rrd")
    ticks, rows = _rows(path, "/world/estimate/axes", "LineStrips3D:strips")
    np.testing.assert_array_equal(ticks, np.arange(sc.n_steps))

    def directions(row) -> np.ndarray:
        seg = np.asarray(row, dtype=float)  # (N, 2, 3): p − h·u, p + h·u
        d = seg[:, 1] - seg[:, 0]
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    if G.name == "SE3":
        true = M.se3_helix_from_velocity(G, ref.g[-1], ref.xi[-1])
        true_dir, true_point = true.direction, true.axis_point_m
    else:
        w = np.einsum("nij,nj->ni", G.rotation(ref.g[-1]), ref.xi[-1][:, -3:])
        true_dir, true_point = w / np.linalg.norm(w, axis=1, keepdims=True), None
    first, last = directions(rows[0]), directions(rows[-1])
    print(f"{name}: axis estimates spread {np.ptp(first, axis=0).max():.3g} at t = 0, "
          f"{np.ptp(last, axis=0).max():.3g} at the end; off the true axis by {np.abs(last - true_dir).max():.3g}")
    assert np.ptp(first, axis=0).max() > 0.1  # they start apart
    assert np.abs(last - true_dir).max() < 5e-3
    if true_point is not None:  # SE(3): the axis points too (each the foot of the perpendicular from the origin)
        _, pts = _rows(path, "/world/estimate", "Points3D:positions")
        assert np.abs(np.asarray(pts[-1], dtype=float) - true_point).max() < 5e-3


def _series(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(ticks, values (T, S), names) of a time series entity with named lines."""
    names = _static(path, entity, "SeriesLines:names")
    ticks, rows = _rows(path, entity, "Scalars:scalars")
    return ticks, np.asarray(rows, dtype=float).reshape(len(ticks), -1), names


@pytest.mark.integration
def test_delivery_ratio_follows_the_delivered_links_over_its_window(faulted):
    """The 1 s windowed ratio of each link is the delivered share of its scheduled ticks, exactly: the failed
    0 ⇝ 1 falls by the fault's 30 ticks in (at most) 100 and recovers a window after the heal."""
    sc, out, _ = faulted
    tr, _ = R.load(out)
    ticks, ratio, names = _series(out / "recording.rrd", "/links/delivery")
    np.testing.assert_array_equal(ticks, np.arange(sc.n_steps))
    W = round(1.0 / sc.dt_s)
    for i, name in enumerate(names):
        j, k = (int(x) for x in name.split("→"))
        a = tr.adjacency[:, k, j].astype(float)  # a ring: every link is scheduled every tick
        want = np.array([a[max(0, t - W + 1): t + 1].mean() for t in range(len(a))])
        np.testing.assert_allclose(ratio[:, i], want, atol=1e-12, err_msg=name)
    r01 = ratio[:, names.index("0→1")]
    fault, heal = round(0.5 / sc.dt_s), round(0.8 / sc.dt_s)
    assert np.all(r01[:fault] == 1.0) and r01[heal - 1] == pytest.approx(1 - (heal - fault) / min(W, heal))
    assert np.all(r01[fault:heal - 1 + W] < 1.0) and r01[heal - 1 + W] == 1.0  # the last failed tick leaves it
    # the delayed link delivers nothing over its first ⌈delay / dt⌉ ticks: a real first-window dip, not a fault
    r23 = ratio[:, names.index("2→3")]
    lag = round(DELAY_MS / 1e3 / sc.dt_s)
    assert r23[lag - 1] == 0.0 and r23[-1] == 1.0


@pytest.mark.integration
def test_per_link_latency_is_the_receivers_and_includes_the_channel_delay(faulted):
    """Reported by every agent for its in-links: the delayed 2 ⇝ 3 is at least its configured delay, the others
    are what crossing zenoh on this host costs (far less)."""
    sc, out, _ = faulted
    path = out / "recording.rrd"
    _, summary = R.load(out)
    links = {(lk["src"], lk["dst"]) for lk in summary["links"]}
    medians = {}
    for j, k in sorted(links):
        ticks, values, names = _series(path, f"/links/latency_ms/{j}-{k}")
        assert names == [f"{j}→{k}"] and len(ticks) >= 1, (j, k)
        assert np.all(np.isfinite(values)) and np.all(values >= 0.0)
        medians[(j, k)] = float(np.median(values))
    print("per-link latency, median ms:", {f"{j}→{k}": round(v, 2) for (j, k), v in medians.items()})
    assert medians.pop((2, 3)) >= DELAY_MS
    assert max(medians.values()) < DELAY_MS  # no other link is delayed by the channel model
    assert summary["recorder"]["link_reports"] >= sc.n_agents and summary["recorder"]["link_entries_unknown"] == 0
    assert summary["recorder"]["link_reports_rejected"] == {}
    # the coordinator-side latency of each sender's states is kept apart from the links'
    _, to_rec, names = _series(path, "/links/to_recorder_ms")
    assert names == [f"agent {k}" for k in range(sc.n_agents)] and np.all(to_rec >= 0)


def _roots_count(window: np.ndarray) -> int:
    """Agents that reach every other one along window[k, j] = 1 (j ⇝ k) edges: a root of the digraph."""
    n = len(window)
    reach = (window.T > 0) | np.eye(n, dtype=bool)  # reach[j, k]: j ⇝ k
    for _ in range(n):
        reach = reach | ((reach.astype(int) @ reach.astype(int)) > 0)
    return int(reach.all(axis=1).sum())


@pytest.mark.integration
def test_uniform_connectivity_windows_are_recomputed_from_the_delivered_links(faulted, partitioned):
    """Each tick's plotted window is the union of the delivered links of the last T: recomputed here from
    trajectory.npz. The faulted ring keeps every agent a root; the two cliques never have one."""
    for fixture, want_rooted in ((faulted, 1.0), (partitioned, 0.0)):
        sc, out, _ = fixture
        tr, _ = R.load(out)
        path = out / "recording.rrd"
        ticks, rooted = _rows(path, "/connectivity/window_rooted", "Scalars:scalars")
        _, common = _rows(path, "/connectivity/common_roots", "Scalars:scalars")
        W = round(1.0 / sc.dt_s)  # the schedule's tightest window is one tick: the plot's floor of 1 s applies
        np.testing.assert_array_equal(ticks, np.arange(W - 1, sc.n_steps))  # from the first full window on
        adj = tr.adjacency & ~np.eye(sc.n_agents, dtype=np.uint8)[None].astype(bool)
        roots = [_roots_count(adj[t - W + 1: t + 1].any(axis=0)) for t in ticks]
        np.testing.assert_array_equal(np.asarray(rooted, dtype=float).ravel(), np.where(np.array(roots) > 0, 1.0, 0.0))
        assert np.all(np.asarray(rooted, dtype=float) == want_rooted)
        assert np.asarray(common, dtype=float).ravel()[-1] == (sc.n_agents if want_rooted else 0)
    events = [text for _, _, text in R.rrd_events(partitioned[1] / "recording.rrd")]
    assert "delivered links: no root common to every 1 s window any more" in events


@pytest.mark.integration
def test_scenario_text_parses_back_to_the_scenario(faulted):
    from swarm._scenario import decode_scenario

    sc, out, _ = faulted
    (text,) = _static(out / "recording.rrd", "/scenario", "TextDocument:text")
    assert decode_scenario(text) == sc
    assert _static(out / "recording.rrd", "/scenario", "TextDocument:media_type") == ["text/plain"]


@pytest.mark.integration
def test_blueprint_opens_on_the_3d_view_the_graph_the_error_plots_and_the_event_log(faulted):
    """The file's blueprint store holds the views the recording promises, each on an origin the recording fills."""
    import rerun as rr

    from coordinator.recording import VIEW_3D

    _, out, _ = faulted
    path = out / "recording.rrd"
    reader = rr.chunk.RrdReader(path)
    (bp,) = reader.blueprints()
    views = {}
    for ch in reader.stream(store=bp):
        rb = ch.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            views[rb.column("ViewBlueprint:display_name").to_pylist()[-1][0]] = (
                rb.column("ViewBlueprint:class_identifier").to_pylist()[-1][0],
                rb.column("ViewBlueprint:space_origin").to_pylist()[-1][0])
    assert views[VIEW_3D] == ("3D", "/")
    assert views["delivered graph (j → k: j heard by k)"] == ("Graph", "/graph")
    assert views["coordination errors, log10"] == ("TimeSeries", "/errors")
    assert views["events"] == ("TextLog", "/events")
    assert views["link latency (ms), at the receiver"] == ("TimeSeries", "/links/latency_ms")
    chunks = R.rrd_chunks(path)
    over_time = {c.entity_path for c in chunks if not c.is_static and c.num_rows}
    static = {c.entity_path for c in chunks if c.is_static and c.num_rows}
    for name, (kind, origin) in views.items():  # a plot, a graph, a log: data over time; the scenario: static text
        filled = static if kind == "TextDocument" else over_time
        assert any(e == origin or e.startswith(origin.rstrip("/") + "/") for e in filled), f"{name}: {origin} empty"


def test_link_stats_messages_are_validated():
    from swarm.wire import SCHEMA_VERSION, Keys, LinkStats, channels_for

    sc = _sc()
    ch = channels_for(sc.lie_group(), n_agents=4, aux_dim=sc.build_law().aux_dim, secret=b"k" * 32,
                      n_steps=sc.n_steps)["links"]
    key = Keys("r").link_stats("2-3")

    def msg(**kw):
        base = dict(v=SCHEMA_VERSION, tick=5, t_s=0.05, agents=(2, 3), sources=((1,), (0, 2)), delivered=((5,), (5, 4)),
                    latency_ms=((1.0,), (2.0, 100.0)), latency_max_ms=((1.5,), (2.5, 101.0)))
        return LinkStats(**(base | kw))

    assert ch.decode(ch.encode(msg(), key=key), key=key) == msg()
    for bad, reason in ((msg(agents=(1, 3)), "agent id outside the key's block"),
                        (msg(sources=((1,), (0,))), "links length"),
                        (msg(sources=((2,), (0, 2))), "neighbour id"),
                        (msg(latency_ms=((float("nan"),), (2.0, 1.0))), "latency not finite and ≥ 0"),
                        (msg(latency_max_ms=((-1.0,), (2.5, 1.0))), "latency not finite and ≥ 0")):
        before = ch.rejected[(key, reason)]
        assert ch.decode(ch.encode(bad, key=key), key=key) is None
        assert ch.rejected[(key, reason)] == before + 1, (reason, ch.rejected)
    forged = ch.encode(msg(), key=Keys("r").link_stats("0-3"))  # signed for another key
    assert ch.decode(forged, key=key) is None and ch.rejected[(key, "bad signature")] == 1


def test_many_links_plot_the_mean_and_max_latency_and_unknown_links_are_counted(tmp_path):
    """Above the series cap (40 links of a 20-ring): one entity, the delivered-weighted mean and the max over the
    links that reported at a tick; an entry for a link the schedule never has is not drawn, and is counted."""
    import rerun as rr

    from coordinator.recording import RunLogger
    from swarm.wire import SCHEMA_VERSION, LinkStats

    sc = R.scenario("lic-se2-ring", n_agents=20, duration_s=1.0, seed=SEED)
    rec = rr.RecordingStream("lieswarm-test")
    rec.save(str(tmp_path / "x.rrd"))
    log = RunLogger(rec, sc)
    log.log_static()
    a = LinkStats(v=SCHEMA_VERSION, tick=10, t_s=0.1, agents=(1, 2), sources=((0, 2), (1,)), delivered=((3, 1), (4,)),
                  latency_ms=((10.0, 50.0), (20.0,)), latency_max_ms=((12.0, 60.0), (25.0,)))
    b = LinkStats(v=SCHEMA_VERSION, tick=20, t_s=0.2, agents=(5,), sources=((4, 9),), delivered=((2, 7),),
                  latency_ms=((8.0, 1e3),), latency_max_ms=((9.0, 2e3),))  # 9 ⇝ 5 is no link of the ring
    assert log.log_link_latency([b, a]) == 1
    rec.flush()
    rec.disconnect()
    ticks, rows, names = _series(tmp_path / "x.rrd", "/links/latency_ms")
    assert names == ["mean over links", "max over links"]
    np.testing.assert_array_equal(ticks, [10, 20])
    np.testing.assert_allclose(rows, [[(3 * 10 + 1 * 50 + 4 * 20) / 8, 60.0], [8.0, 9.0]])


@pytest.mark.integration
def test_recorded_truth_equals_trajectory_npz_and_check_agrees_with_summary(faulted):
    from coordinator.recording import read_recording

    _, out, tmp = faulted
    tr, summary = R.load(out)
    rec = read_recording(out / "recording.rrd")
    assert rec.complete and not rec.notes
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(rec.traj, name), getattr(tr, name), err_msg=name)
    proc = S.swarm(tmp, "check", str(out / "recording.rrd"), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = json.loads(proc.stdout)
    assert got["convergence"]["t_coordinated_s"] == summary["convergence"]["t_coordinated_s"]
    assert got["uniform_connectivity"]["window_s"] == summary["uniform_connectivity"]["window_s"]
    assert got["summary_agrees"]["agrees"]
    text = S.swarm(tmp, "check", str(out))  # a run directory works too, with the verdict table
    assert text.returncode == 0 and "COORDINATED and UNIFORMLY CONNECTED" in text.stdout


@pytest.mark.integration
def test_check_exits_1_for_a_partitioned_run_and_2_for_a_foreign_file(partitioned, tmp_path):
    _, out, tmp = partitioned
    proc = S.swarm(tmp, "check", str(out / "recording.rrd"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "NOT uniformly connected" in proc.stdout and "agrees with summary.json  yes" in proc.stdout
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    bad = S.swarm(tmp_path, "check", str(junk))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    other = tmp_path / "other.rrd"  # a real Rerun file, but not one of ours
    script = (f"import rerun as rr; r = rr.RecordingStream('x'); r.save({str(other)!r}); "
              "r.log('/p', rr.Points3D([[0, 0, 0]])); r.flush()")
    subprocess.run([*R.swarm_cmd()[:1], "-c", script], check=True, env=R.env(tmp_path))
    foreign = S.swarm(tmp_path, "check", str(other))
    assert foreign.returncode == 2 and "not a lieswarm recording" in foreign.stderr, foreign.stderr


@pytest.mark.integration
def test_a_truncated_recording_is_still_checked(faulted, tmp_path):
    from coordinator.recording import read_recording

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
    proc = S.swarm(tmp_path, "check", str(cut))
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    assert "INCOMPLETE" in proc.stdout and "cut short" in proc.stdout


@pytest.mark.integration
def test_a_run_killed_mid_way_leaves_a_readable_recording(tmp_path):
    from coordinator.recording import RecordingError, read_recording

    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=30.0, seed=SEED)
    out = tmp_path / "run"
    proc = subprocess.Popen(R.swarm_cmd("run", str(R.write(sc, tmp_path)), "--out", str(out), "--no-ghost",
                                        "--agents-per-process", "4"),  # one host: the recorder is the claim
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=R.env(tmp_path), cwd=R.ROOT)
    rrd = out / "recording.rrd"
    deadline = time.monotonic() + 60

    def has_ticks() -> bool:  # the scene's set-up alone can pass any size: wait for a tick to be in the file
        if not (rrd.exists() and rrd.stat().st_size > 100_000):
            return False
        try:
            return len(read_recording(rrd).traj.t) > 0
        except RecordingError:
            return False

    while time.monotonic() < deadline and not has_ticks():
        time.sleep(0.2)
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
    check = S.swarm(tmp_path, "check", str(rrd))
    assert check.returncode in (0, 1), check.stdout + check.stderr
    assert "INCOMPLETE" in check.stdout


def test_reference_rrd_round_trips(tmp_path):
    from coordinator.recording import read_recording
    from swarm.trajectory import Trajectory

    sc = _sc()
    proc = S.swarm(tmp_path, "reference", str(R.write(sc, tmp_path)), "--out", str(tmp_path / "ref"), "--rrd")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tr = Trajectory.load(tmp_path / "ref" / "trajectory.npz")
    rec = read_recording(tmp_path / "ref" / "recording.rrd")
    assert rec.complete and rec.meta["source"] == "reference"
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(rec.traj, name), getattr(tr, name), err_msg=name)
    assert S.swarm(tmp_path, "check", str(tmp_path / "ref")).returncode == 0


def test_a_decimated_recording_draws_the_chosen_agents_a_cloud_and_summaries_and_checks_exactly(tmp_path):
    """[recording] thresholds set low on 4 agents: agents 0 and 2 drawn in full, 1 and 3 as the cloud, the link
    summary instead of the graph view, per-agent disagreement quantiles; the truth and `swarm check` as ever."""
    import rerun as rr

    from coordinator.recording import RECORDING_SCHEMA, read_recording
    from swarm.scenario import RecordingSpec
    from swarm.trajectory import Trajectory

    sc = msgspec.structs.replace(_sc(), recording=RecordingSpec(agents_in_full=[2, 0], graph_view_max_agents=3,
                                                                series_max_agents=3))
    ref = tmp_path / "ref"
    proc = S.swarm(tmp_path, "reference", str(R.write(sc, tmp_path)), "--out", str(ref), "--rrd")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    path = ref / "recording.rrd"
    rec, tr = read_recording(path), Trajectory.load(ref / "trajectory.npz")
    assert rec.meta["schema"] == RECORDING_SCHEMA and rec.scenario == sc
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(rec.traj, name), getattr(tr, name), err_msg=name)
    check = S.swarm(tmp_path, "check", str(path))
    assert check.returncode == 0 and "verdict: COORDINATED and UNIFORMLY CONNECTED" in check.stdout, check.stdout
    T = len(tr.t)
    assert _static(path, "/world/agents", "Points3D:labels") == ["0", "2"]
    ticks, agents = _rows(path, "/world/agents", "Points3D:positions")
    assert len(ticks) == T and all(len(r) == 2 for r in agents)
    np.testing.assert_allclose(np.asarray(agents[-1])[:, :2], tr.g[-1, [0, 2], :2, 2], atol=1e-5)  # float32
    ticks, cloud = _rows(path, "/world/cloud", "Points3D:positions")
    assert len(ticks) == T and all(len(r) == 2 for r in cloud)
    np.testing.assert_allclose(np.asarray(cloud[-1])[:, :2], tr.g[-1, [1, 3], :2, 2], atol=1e-5)
    entities = {c.entity_path for c in R.rrd_chunks(path)}
    assert "/graph" not in entities
    names = _static(path, "/graph_summary/links", "SeriesLines:names")
    _, counts = _rows(path, "/graph_summary/links", "Scalars:scalars")
    assert names == ["up (delivered)", "lossy", "failed"] and len(counts) == T
    assert np.asarray(counts)[:, 0].max() == 8  # the 4-ring's 8 links, all delivered at some tick
    _, degree = _rows(path, "/graph_summary/in_degree", "Scalars:scalars")
    assert len(degree) == T and np.asarray(degree)[-1].tolist() == [2.0, 2.0, 2.0, 2.0]  # min, p50, p90, max
    _, q = _rows(path, "/errors/per_agent", "Scalars:scalars")
    q = np.asarray(q)
    assert q.shape == (T, 3) and q[-1, 2] < q[0, 2]  # the largest disagreement falls
    (bp,) = rr.chunk.RrdReader(path).blueprints()
    origins = {c.to_record_batch().column("ViewBlueprint:space_origin").to_pylist()[-1][0]
               for c in rr.chunk.RrdReader(path).stream(store=bp)
               if "ViewBlueprint:space_origin" in c.to_record_batch().schema.names}
    assert {"/graph_summary/links", "/graph_summary/in_degree"} <= origins and "/graph" not in origins


def _vulkan_missing() -> str:
    if ctypes.util.find_library("vulkan") is None:
        return "libvulkan1 is not installed (apt-get install -y mesa-vulkan-drivers libvulkan1)"
    icds = [p for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d") for p in Path(d).glob("*.json")]
    if not icds:
        return "no Vulkan driver (apt-get install -y mesa-vulkan-drivers)"
    return ""


@pytest.mark.integration
@pytest.mark.skipif(bool(_vulkan_missing()), reason=_vulkan_missing() or "vulkan present")
def test_headless_render_of_a_real_recording_is_not_blank(faulted, tmp_path):
    from PIL import Image

    from coordinator.recording import VIEW_3D, render_png

    _, out, _ = faulted
    rrd = tmp_path / "recording.rrd"
    shutil.copy(out / "recording.rrd", rrd)
    png = render_png(rrd, tmp_path / "view3d.png", size=(960, 600), view_name=VIEW_3D)
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[0] > 100 and img.shape[1] > 100
    colours = np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0)
    assert len(colours) > 50, "the 3D view is a flat fill"
    assert img.std() > 3.0
    # the agents' own colours are drawn (tab10 blue of agent 0, orange of agent 1), not only the grid
    for rgb in ((31, 119, 180), (255, 127, 14)):
        near = np.abs(img - np.asarray(rgb, dtype=float)).max(axis=-1) < 30
        assert near.sum() > 20, f"no pixel of agent colour {rgb}"


def _not_blank(png: Path) -> np.ndarray:
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert len(np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0)) > 50, "a flat fill"
    assert img.std() > 3.0
    return img


@pytest.mark.integration
@pytest.mark.skipif(bool(_vulkan_missing()), reason=_vulkan_missing() or "vulkan present")
def test_swarm_view_screenshot_renders_a_run_directory(faulted, tmp_path):
    """`swarm view RUN --screenshot PNG`: the whole viewer (3D view, graph, plots), headless, at a chosen time."""
    _, out, _ = faulted
    png = tmp_path / "view.png"
    proc = S.swarm(tmp_path, "view", str(out), "--screenshot", str(png), "--at", "1.0")
    assert proc.returncode == 0 and proc.stdout.strip() == f"wrote {png}", proc.stdout + proc.stderr
    img = _not_blank(png)
    for rgb in ((31, 119, 180), (255, 127, 14)):  # agents 0 and 1, in the 3D view and the graph view
        assert (np.abs(img - np.asarray(rgb, dtype=float)).max(axis=-1) < 30).sum() > 20, f"no pixel of {rgb}"


def test_a_screenshot_waits_for_the_load_and_a_still_picture_and_says_when_neither_comes():
    """render_png's waits against a stand-in for the viewer: the picture taken is the first of two alike, after the
    load; a load or a picture that never ends is an error once the deadline has passed, not a guess."""
    from types import SimpleNamespace

    from coordinator.recording import _viewer

    class Viewer:
        def __init__(self, pictures, loading=0):
            self.pictures, self.loading = list(pictures), loading

        def take_screenshot(self, view_id=None):
            return self.pictures.pop(0) if len(self.pictures) > 1 else self.pictures[0]

        def get_state(self):
            self.loading -= 1
            return SimpleNamespace(loading=[SimpleNamespace(status="Loading x.rrd…")] if self.loading >= 0 else [])

    far = time.monotonic() + 60
    assert _viewer._settled_picture(Viewer([b"toast", b"data", b"data", b"later"]), None, far) == b"data"
    with pytest.raises(RuntimeError, match="still changing"):
        _viewer._settled_picture(Viewer([b"a", b"b", b"c"]), None, time.monotonic())
    slow = Viewer([b"x"], loading=2)
    assert _viewer._loaded_state(slow, Path("x.rrd"), far).loading == [] and slow.loading == -1
    with pytest.raises(RuntimeError, match=r"x\.rrd: the viewer was still loading it after the timeout \(Loading"):
        _viewer._loaded_state(Viewer([b"x"], loading=5), Path("x.rrd"), time.monotonic())


def test_swarm_view_of_a_bad_run_is_a_one_line_error(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    shot = ("--screenshot", str(tmp_path / "x.png"))
    empty = tmp_path / "empty-run"
    empty.mkdir()
    cases = [(tmp_path / "nowhere", (), "no recording at"),
             (empty, shot, f"no recording at {empty / 'recording.rrd'}"),
             ("no-such-run-id", (), "no recording at runs/no-such-run-id/recording.rrd"),
             (junk, shot, "not a Rerun recording (no RRF2 header)")]
    procs = S.swarm_all(tmp_path, [("view", str(run), *extra) for run, extra, _ in cases])
    for (run, extra, why), proc in zip(cases, procs, strict=True):
        assert proc.returncode == 2 and why in proc.stderr, (run, extra, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.mark.integration
@pytest.mark.skipif(bool(_vulkan_missing()), reason=_vulkan_missing() or "vulkan present")
def test_live_stream_reaches_a_headless_viewer(tmp_path):
    """`swarm run --view-url URL` streams the live run, blueprint included, to a viewer already listening (here our
    own headless one: `--view` itself spawns a windowed viewer, which needs a display)."""
    from coordinator.recording import VIEW_3D, headless_viewer

    sc = _sc(duration_s=1.0)
    with headless_viewer(size=(800, 500)) as (client, url):
        proc, _ = R.run(sc, tmp_path, "--view-url", url, "--no-ghost", "--run-id", "view-live")
        assert proc.returncode in (0, 1), proc.stdout + proc.stderr  # 1 s: coordinated or not, it is streamed
        assert "WARN" not in proc.stderr, proc.stderr
        state = client.get_state()
        live = [r for r in state.recordings if r.store_id.endswith(":view-live")]
        assert len(live) == 1, state.recordings
        ticks = {tl.name: tl for tl in live[0].timelines}["tick"]
        assert ticks.start == 0 and ticks.end >= sc.n_steps - 1  # every tick reached the viewer
        assert VIEW_3D in {v.name for v in state.views}
    bad = S.swarm(tmp_path, "run", str(R.write(sc, tmp_path)), "--view-url", "http://127.0.0.1:9876")
    assert bad.returncode == 2 and "--view-url" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
