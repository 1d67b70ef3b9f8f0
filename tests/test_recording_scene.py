"""The recording package's seams: only coordinator/recording/_rerun.py imports Rerun; what is drawn
(coordinator/recording/_scene.py) is pure and does not depend on how ticks are batched; live faults draw the link
states topology gives for the same faults; and a whole in-process run, recorded, with a live fault through the
fault desk, read back from its .rrd."""

from __future__ import annotations

import ast
import itertools
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest

from coordinator.recording._scene import Connectivity, DeliveryRatio, LinkStates, TickBatch
from swarm.scenario import EventSpec
from swarm.trajectory import DeliveredEdges
from swarm.wire import SCHEMA_VERSION, Fault
from tests import _runs as R
from tests import _support as S

SEED = 20261221
print(f"test_recording_scene seed {SEED}")
ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("swarm", "topology", "agent", "sim_world", "coordinator", "bench")
THE_RERUN_MODULE = ROOT / "coordinator" / "recording" / "_rerun.py"


def _imported_tops(source: str) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_rerun_module_imports_rerun_or_pyarrow():
    offenders = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found = _imported_tops(path.read_text()) & {"rerun", "pyarrow"}
            if found and path != THE_RERUN_MODULE:
                offenders.append(f"{path.relative_to(ROOT)}: imports {', '.join(sorted(found))}")
    assert not offenders, "\n".join(offenders)
    assert _imported_tops(THE_RERUN_MODULE.read_text()) >= {"rerun", "pyarrow"}
    # the walk sees an import at any depth, lazy ones included
    assert _imported_tops("def f():\n    import rerun.blueprint as rrb\n") == {"rerun"}


def test_the_scene_and_the_file_format_load_without_rerun():
    code = ("import sys; import coordinator.recording._scene, coordinator.recording._format; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rerun', 'pyarrow')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def _batches(T: int, cuts: list[int]) -> list[slice]:
    edges = [0, *cuts, T]
    return [slice(a, b) for a, b in itertools.pairwise(edges)]


def test_link_states_of_live_faults_equal_topologys_for_the_same_faults_scripted():
    """Live faults queued at ticks (fail with auto-heal, partition, rejoin, fail, heal, a channel change) give, tick
    by tick, the link states of the same faults scripted: topology's ScriptedSchedule, the reference's rule. The
    delivered adjacency is the reference run's of the scripted scenario; the batches are cut across the faults."""
    from sim_world import run_reference

    sc = R.scenario("lic-se2-ring", n_agents=6, duration_s=2.0, seed=SEED)
    dt = sc.dt_s
    faults = [(20, dict(action="fail", edge=(0, 1), for_s=0.2)),
              (50, dict(action="partition", groups=((0, 1, 2), (3, 4, 5)))),
              (80, dict(action="rejoin")),
              (100, dict(action="fail", edge=(2, 3))),
              (130, dict(action="heal", edge=(2, 3))),
              (140, dict(action="link", edge=(4, 5), loss=0.0, delay_ms=0.0))]
    scripted = msgspec.structs.replace(sc, events=[
        EventSpec(t_s=t * dt, **{k: ([list(g) for g in v] if k == "groups" else v) for k, v in kw.items()})
        for t, kw in faults])
    ref = run_reference(scripted)
    T = len(ref.t)
    ticks = np.arange(T)
    alive, edges = np.asarray(ref.alive, dtype=bool), ref.edges

    live = LinkStates(sc)
    got = []
    for t, kw in faults:
        live.queue_fault(Fault(v=SCHEMA_VERSION, **kw), from_tick=t)
    for sl in _batches(T, [7, 19, 21, 55, 99, 131, 150]):
        got.append(live.states(ticks[sl], alive[sl], edges.take(sl)))
    got = [np.concatenate(parts) for parts in zip(*got, strict=True)]
    want = LinkStates(scripted).states(ticks, alive, edges)
    for name, a, b in zip(("nominal", "up", "lossy", "failed"), got, want, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    # and they are topology's: the links not drawn failed are the scripted schedule's edges at each tick
    topo = LinkStates(scripted).schedule
    for t in range(T):
        up_by_schedule = {tuple(e) for e in np.asarray(topo.edges_at(t, dt_s=dt)).tolist()}
        drawn = {live.links[e] for e in np.flatnonzero(~got[3][t])}  # not failed
        assert drawn == up_by_schedule, f"tick {t}"
    failed_01 = np.flatnonzero(got[3][:, live.index(0, 1)])
    assert failed_01.tolist() == list(range(20, 40))  # 0.2 s from tick 20, healed at 40
    assert got[3][50:80, live.index(2, 3)].all() and not got[3][80:100, live.index(2, 3)].any()
    assert got[3][100:130, live.index(2, 3)].all() and not got[3][130:, live.index(2, 3)].any()
    assert not got[2].any()  # the reference delivered every link that was up: nothing lossy


def test_delivery_ratios_and_connectivity_windows_do_not_depend_on_the_batches():
    sc = R.scenario("lic-se2-ring", n_agents=5, duration_s=2.0, seed=SEED)
    rng = np.random.default_rng(SEED)
    T, n = sc.n_steps, sc.n_agents
    adjacency = (rng.random((T, n, n)) < 0.7).astype(np.uint8)
    edges = DeliveredEdges.from_dense(adjacency)
    alive = np.ones((T, n), dtype=bool)
    alive[150:, 4] = False
    ticks = np.arange(T)

    def run(cuts):
        links = LinkStates(sc)
        ratio, conn = DeliveryRatio(links, sc.dt_s), Connectivity(sc)
        ratios, rows = [], []
        for sl in _batches(T, cuts):
            nominal, up, _, _ = links.states(ticks[sl], alive[sl], edges.take(sl))
            ratios.append(ratio.update(nominal, up))
            c = conn.update(ticks[sl], edges.take(sl), alive[sl])
            if c is not None:
                rows.append(np.stack([c.ticks, c.rooted, c.common_roots], axis=1))
        return np.concatenate(ratios), np.concatenate(rows)

    whole_ratio, whole_conn = run([])
    for cuts in ([1, 2, 3], [37, 99, 100, 101], list(range(5, T, 13))):
        ratio, conn = run(cuts)
        np.testing.assert_array_equal(ratio, whole_ratio)
        np.testing.assert_array_equal(conn, whole_conn)
    W = round(1.0 / sc.dt_s)
    links = LinkStates(sc)
    for e, (j, k) in enumerate(links.links):  # a ring: every link is nominal on every tick
        a = adjacency[:, k, j].astype(float)
        want = np.array([a[max(0, t - W + 1): t + 1].mean() for t in range(T)])
        np.testing.assert_allclose(whole_ratio[:, e], want, atol=1e-12)
    np.testing.assert_array_equal(whole_conn[:, 0], np.arange(W - 1, T))


@pytest.mark.parametrize("group", ["SE2", "SO3"])
def test_a_batch_of_ticks_is_drawn_from_arrays_alone(group):
    """The scene's geometry and estimates of a reference run: finite where they should be, one per agent."""
    from coordinator.recording._scene import Scene, estimates
    from sim_world import run_reference

    name = {"SE2": "lic-se2-ring", "SO3": "tc-general-so3-ring"}[group]
    sc = R.scenario(name, n_agents=4, duration_s=0.5, seed=SEED)
    scene = Scene(sc)
    b = TickBatch.of(run_reference(sc))
    P = scene.geometry.positions(b.g)
    est = estimates(scene.G, scene.law, b, P, circle_every=scene.circle_every)
    assert P.shape == (len(b), 4, 3) and np.isfinite(P).all()
    assert scene.trails.segments(b.g).shape == (len(b) * 4, 2, 3)
    if group == "SE2":
        assert est.points_ok.all() and len(est.circle_rows) == len(b) // scene.circle_every
    else:
        length = np.linalg.norm(est.axes[..., 1, :] - est.axes[..., 0, :], axis=-1)
        assert est.axes_ok.all() and np.allclose(length, 2.2)  # the rotation axis, 1.1 m either side


def test_an_in_process_run_is_recorded_with_a_live_fault_as_the_recorder_applies_it(live, tmp_path):
    """run_in_process with a recording and `swarm fail 0-1 --for 0.2s` through the fault desk: the file's truth is
    trajectory.npz with nothing to reconcile (every tick waited for its states and commands); link 0→1 is drawn
    failed on the ticks of the recorder's own window where it did not deliver, lossy where it did not deliver
    outside it; the delivery ratio is the delivered share of its last second."""
    from coordinator import RecordingOptions
    from coordinator.recording import read_recording

    sc = R.scenario("lic-se2-ring", n_agents=6, duration_s=3.0, seed=SEED)
    out = tmp_path / "run"
    run = live(sc, "recorded-live-fault", out_dir=out, recording=RecordingOptions(ghost=False))
    run.wait_ticks(60)
    assert run.ask(S.fault("fail", edge=(0, 1), for_s=0.2)).startswith("ok: fail 0→1")
    result = run.join()
    tr, summary = result.trajectory, result.summary
    rec = summary["recorder"]
    assert rec["failure"] is None and rec["ticks"] == sc.n_steps
    assert rec["reconciled_ticks"] == 0 and rec["late_messages"] == 0, rec
    path = out / "recording.rrd"
    got = read_recording(path)
    assert got.complete and not got.notes
    for name in ("t", "g", "xi", "aux", "adjacency", "alive"):
        np.testing.assert_array_equal(getattr(got.traj, name), getattr(tr, name), err_msg=name)

    (s,) = [t for t, level, text in R.rrd_events(path) if text == "live fault requested: fail 0→1 for 0.2 s"]
    n_for = round(0.2 / sc.dt_s)
    window = np.zeros(sc.n_steps, dtype=bool)
    window[s:s + n_for] = True
    delivered = tr.adjacency[:, 1, 0].astype(bool)
    print(f"the recorder applies fail 0→1 from tick {s}; agent 1 did not use 0's state at ticks "
          f"{np.flatnonzero(~delivered).tolist()}")
    assert (~delivered).sum() == n_for
    links = LinkStates(sc)
    at = links.index(0, 1)  # a ring draws every link on every tick, in the order of `links`
    ticks, colours = R.rrd_rows(path, "/world/links", "Arrows3D:colors")
    np.testing.assert_array_equal(ticks, np.arange(sc.n_steps))
    assert all(len(row) == len(links.links) for row in colours)

    def u32(rgba) -> int:
        r, g, b, a = rgba
        return (r << 24) | (g << 16) | (b << 8) | a

    from coordinator.recording._scene import FAILED, LOSSY, UP

    want = np.where(delivered, u32(UP), np.where(window, u32(FAILED), u32(LOSSY)))
    np.testing.assert_array_equal([row[at] for row in colours], want)
    assert (want == u32(FAILED)).sum() >= n_for - 2  # the two windows overlap but for a tick or two
    _, ratio = R.rrd_rows(path, "/links/delivery", "Scalars:scalars")
    W = round(1.0 / sc.dt_s)
    a = delivered.astype(float)
    np.testing.assert_allclose([r[at] for r in ratio], [a[max(0, t - W + 1): t + 1].mean() for t in range(len(a))],
                               atol=1e-12)


@pytest.mark.parametrize("group", ["SE2", "SO3"])
def test_the_formation_target_sits_on_a_reached_formation_and_follows_the_first_live_agent(group):
    """Slot k = x_a h_k with a the first live agent: on a reached formation (g_k = x h_k for one x) the slots are
    the agents' own poses; otherwise agent a sits on its slot and the others' lines show how far they are; with
    agent 0 dead the frame is agent 1's."""
    from coordinator.recording._scene import Geometry, formation_target
    from swarm.lie import get_group

    G = get_group(group)
    n = 4
    sc = R.scenario({"SE2": "formation-se2-line-switch", "SO3": "formation-so3-polygon-ring"}[group], n_agents=n)
    h = sc.formation_offsets()
    rng = np.random.default_rng(SEED)
    x = G.exp(rng.normal(size=G.dim) * 0.3)
    reached = x[None] @ h
    moved = reached @ G.exp(rng.normal(size=(n, G.dim)) * 0.2)
    geo = Geometry(G, n)
    g = np.stack([reached, moved])
    alive = np.ones((2, n), bool)
    alive[1, 0] = False
    b = TickBatch(ticks=np.arange(2), g=g, xi=np.zeros((2, n, G.dim)), aux=np.zeros((2, n, 1)), alive=alive,
                  edges=DeliveredEdges.empty(2, n))
    P = geo.positions(g)
    tg = formation_target(geo, h, b, P)
    assert tg.ok.all()
    np.testing.assert_allclose(tg.points[0], P[0], atol=1e-12)
    np.testing.assert_allclose(tg.axes[0][: n * geo.k_axes], geo.body_axes(reached[None], P[:1])[0], atol=1e-12)
    slots1 = geo.positions(moved[1] @ G.inverse(h[1]) @ h)
    np.testing.assert_allclose(tg.points[1], slots1, atol=1e-12)
    if group == "SO3":
        assert tg.lines is None  # attitudes are drawn at fixed points: a line to a slot says nothing
    else:
        np.testing.assert_allclose(tg.lines[1][1, 0], tg.lines[1][1, 1], atol=1e-12)  # agent 1 sits on its slot
        assert np.linalg.norm(tg.lines[1][2, 1] - tg.lines[1][2, 0]) > 1e-3


def test_a_formation_recording_draws_its_target_shape(tmp_path):
    """A formation run's recording has the target slots, lines and axes over time; a run of another law has none."""
    from coordinator.recording import log_trajectory
    from sim_world import run_reference

    for name, want in (("formation-se2-line-switch", True), ("lic-se2-ring", False)):
        sc = R.scenario(name, n_agents=4, duration_s=0.3, seed=SEED)
        path = tmp_path / f"{name}.rrd"
        log_trajectory(run_reference(sc), sc, path)
        over_time = {c.entity_path for c in R.rrd_chunks(path) if not c.is_static and c.num_rows}
        targets = {e for e in over_time if e.startswith("/world/target")}
        assert targets == ({"/world/target", "/world/target/lines", "/world/target/axes"} if want else set()), name


# -- a large swarm's decimated pictures --------------------------------------------------------------------------
def test_row_quantiles_equal_numpys_over_the_finite_entries():
    from coordinator.recording._decimate import row_quantiles

    rng = np.random.default_rng(SEED)
    x = rng.normal(size=(40, 23))
    x[rng.random(x.shape) < 0.3] = np.nan
    x[5] = np.nan
    qs = [0.0, 0.5, 0.9, 1.0]
    got = row_quantiles(x, qs)
    assert np.isnan(got[5]).all()
    keep = np.arange(40) != 5
    want = np.stack([np.quantile(r[np.isfinite(r)], qs) for r in x[keep]])
    np.testing.assert_allclose(got[keep], want, rtol=0, atol=1e-12)


def test_the_agents_drawn_in_full_and_the_views_follow_the_recording_options():
    from coordinator.recording._decimate import drawn
    from swarm.scenario import RecordingSpec

    small = R.scenario("tc-biinvariant-so3-ring", seed=SEED)  # 6 agents, the defaults: everything as ever
    d = drawn(small)
    assert d.full.tolist() == list(range(6)) and not d.decimated and d.graph_view and d.per_agent_series
    big = msgspec.structs.replace(small, n_agents=1000)
    d = drawn(big)
    assert len(d.full) == 32 and len(d.rest) == 968 and not d.graph_view and not d.per_agent_series
    assert np.array_equal(np.sort(np.r_[d.full, d.rest]), np.arange(1000))
    chosen = msgspec.structs.replace(small, recording=RecordingSpec(agents_in_full=[4, 1], graph_view_max_agents=6,
                                                                    series_max_agents=5))
    d = drawn(chosen)
    assert d.full.tolist() == [1, 4] and d.rest.tolist() == [0, 2, 3, 5] and d.graph_view and not d.per_agent_series


def test_link_summary_counts_the_states_and_the_in_degree_of_the_live_agents():
    from coordinator.recording._decimate import link_summary

    # 4 agents, 2 ticks: tick 0 edges 1→0, 2→0, 3→0 (receiver 0 hears three), tick 1 only 0→1, and agent 3 dead
    edges = DeliveredEdges.from_coo(np.array([0, 0, 0, 0, 1, 1]), np.array([0, 0, 0, 1, 1, 1]),
                                    np.array([1, 2, 3, 1, 0, 1]), n_samples=2, n_agents=4)  # (1, 1): a self-loop
    alive = np.array([[1, 1, 1, 1], [1, 1, 1, 0]], dtype=bool)
    up = np.array([[1, 1, 1, 0], [1, 0, 0, 0]], dtype=bool)
    lossy = np.array([[0, 0, 0, 1], [0, 1, 0, 0]], dtype=bool)
    failed = np.array([[0, 0, 0, 0], [0, 0, 1, 1]], dtype=bool)
    s = link_summary(up, lossy, failed, edges, alive)
    np.testing.assert_array_equal(s.counts, [[3, 1, 0], [1, 1, 2]])
    # in-degrees: tick 0 (3, 0, 0, 0) over all four; tick 1 (0, 1, 0) over the three alive, the self-loop left out
    np.testing.assert_allclose(s.in_degree[0], [0, 0, np.quantile([3, 0, 0, 0], 0.9), 3])
    np.testing.assert_allclose(s.in_degree[1], [0, 0, np.quantile([0, 1, 0], 0.9), 1])


def test_per_agent_disagreement_falls_as_a_large_swarm_coordinates_and_skips_the_dead():
    from coordinator.recording._decimate import disagreement_quantiles
    from sim_world import run_reference

    sc = msgspec.structs.replace(R.scenario("tc-biinvariant-so3-ring", n_agents=60, duration_s=6.0, seed=SEED),
                                 graph=msgspec.structs.replace(R.scenario("tc-biinvariant-so3-ring").graph,
                                                               kind="complete"))
    tr = run_reference(sc)
    G, law = sc.lie_group(), sc.build_law()
    alive = np.ones(tr.aux.shape[:2], dtype=bool)
    q = disagreement_quantiles(G, law, tr.aux, alive, length_scale_m=1.0)
    assert q.shape == (len(tr.t), 3) and np.isfinite(q).all()
    assert np.all(q[:, 0] <= q[:, 1] + 1e-12) and np.all(q[:, 1] <= q[:, 2] + 1e-12)  # p50 ≤ p90 ≤ max
    assert q[-1, 2] < q[0, 2] - 2.0  # the largest disagreement falls a hundredfold
    aux = tr.aux.copy()
    aux[:, 7] = 1e6  # agent 7 far off, but dead: not counted
    alive[:, 7] = False
    np.testing.assert_allclose(disagreement_quantiles(G, law, aux, alive, length_scale_m=1.0)[:, 2],
                               disagreement_quantiles(G, law, np.delete(tr.aux, 7, axis=1),
                                                      np.delete(alive, 7, axis=1), length_scale_m=1.0)[:, 2])


def test_the_cloud_of_so3_rotation_axes_sits_on_the_sphere_and_the_rest_at_their_positions():
    from coordinator.recording._scene import Scene, so3_ring_radius
    from sim_world import run_reference

    so3 = msgspec.structs.replace(R.scenario("tc-biinvariant-so3-ring", duration_s=0.2, seed=SEED), n_agents=100)
    scene = Scene(so3)
    b = TickBatch.of(run_reference(so3))
    rest = scene.drawn.rest
    pts, ok = scene.cloud_points(b.g[:, rest], b.xi[:, rest])
    assert pts.shape == (len(b), 68, 3) and ok.all()
    np.testing.assert_allclose(np.linalg.norm(pts, axis=-1), scene.sphere_radius_m)
    w = np.einsum("tkij,tkj->tki", b.g[:, rest], b.xi[:, rest])  # the world-frame angular velocity: its axis
    np.testing.assert_allclose(np.cross(pts, w), 0.0, atol=1e-9)
    assert (np.einsum("tki,tki->tk", pts, w) > 0).all()
    _, ok = scene.cloud_points(b.g[:1, rest], np.zeros((1, 68, 3)))
    assert not ok.any()  # no rotation, no axis: not drawn
    assert scene.sphere_radius_m < so3_ring_radius(32)  # inside the ring of the agents drawn in full
    assert scene.geometry.positions(b.g[:, scene.drawn.full]).shape == (len(b), 32, 3)
    se3 = msgspec.structs.replace(R.scenario("se3-steering-linear-switch", duration_s=0.2, seed=SEED), n_agents=40)
    scene = Scene(se3)
    b = TickBatch.of(run_reference(se3))
    pts, ok = scene.cloud_points(b.g[:, scene.drawn.rest], b.xi[:, scene.drawn.rest])
    np.testing.assert_allclose(pts, b.g[:, scene.drawn.rest][..., :3, 3])
    assert ok.all()


def test_an_in_process_decimated_recording_with_its_ghost_says_the_joins_in_one_line(tmp_path):
    """8 agents hosted in one block, [recording] thresholds low, the ghost on: the live recorder draws agents 1 and
    5 in full (the ghost too, and only them), the rest as the cloud, the link summary, and one line for the joins."""
    from coordinator import RecordingOptions, run_in_process
    from coordinator.recording import read_recording
    from swarm.scenario import RecordingSpec

    sc = msgspec.structs.replace(R.scenario("lic-se2-ring", n_agents=8, duration_s=1.0, seed=SEED),
                                 recording=RecordingSpec(agents_in_full=[5, 1], graph_view_max_agents=4,
                                                         series_max_agents=4))
    out = tmp_path / "run"
    result = run_in_process(sc, agents_per_process=8, out_dir=out, recording=RecordingOptions(ghost=True),
                            quiet=True)
    assert result.summary["recorder"]["failure"] is None and result.summary["recorder"]["ghost"] == "recorded"
    path = out / "recording.rrd"
    got = read_recording(path)
    np.testing.assert_array_equal(got.traj.g, result.trajectory.g)
    texts = [text for _, _, text in R.rrd_events(path)]
    assert "agents 0–7 joined" in texts and not any(t.startswith("agent 0 joined") for t in texts), texts
    for entity, per_tick in (("/world/agents", 2), ("/ghost/world/agents", 2), ("/world/cloud", 6)):
        ticks, rows = R.rrd_rows(path, entity, "Points3D:positions")
        assert len(ticks) == sc.n_steps and {len(r) for r in rows} == {per_tick}, entity
    entities = {c.entity_path for c in R.rrd_chunks(path)}
    assert {"/graph_summary/links", "/graph_summary/in_degree", "/errors/per_agent"} <= entities
    assert "/graph" not in entities and "/ghost/world/cloud" not in entities
