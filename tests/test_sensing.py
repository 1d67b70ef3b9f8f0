"""Relative sensing (`[sensing]`): the scenario section, the sensor model, the wire without absolute poses, the
world playing the sensors, lockstep ≡ reference with noise, private frames and frame invariance."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter

import msgspec
import numpy as np
import pytest

from agent import BlockController
from coordinator import ThreadLauncher, run_in_process
from sim_world import run_reference
from swarm.bus import MemoryNetwork
from swarm.laws import LAWS
from swarm.lie import SE2
from swarm.report import convergence_report
from swarm.scenario import Scenario, ScenarioError, builtin_scenarios, decode_scenario, initial_state, load_scenario
from swarm.wire import AnyMsg, Keys, StateRows, States, channels_for
from tests import _runs as R
from tests import _support as S
from topology import SensedEdges, SensorModel, build_schedule
from topology._channel import uniform
from topology._sensing import uniform_draws

TAG_BYTES = 16  # the HMAC tag under every signed message (swarm/_channels.py)

SEED = 20261218
print(f"test_sensing seed {SEED}")

BASE = S.BASE_SCENARIO_TOML


@pytest.mark.parametrize(
    ("sensing", "field"),
    [
        ("mode = 'relative'\nsigma_rot_rad = -0.1", "sensing.sigma_rot_rad"),
        ("mode = 'relative'\nsigma_trans_m = nan", "sensing.sigma_trans_m"),
        ("mode = 'relative'\nsigma_trans_m = inf", "sensing.sigma_trans_m"),
        ("mode = 'relative'\nfov_rad = 0.0", "sensing.fov_rad"),
        ("mode = 'relative'\nfov_rad = 6.5", "sensing.fov_rad"),
        ("mode = 'relative'\nfov_rad = -1.0", "sensing.fov_rad"),
        ("mode = 'relative'\nrange_m = 0.0", "sensing.range_m"),
        ("sigma_rot_rad = 0.1", "sensing.sigma_rot_rad"),  # a sensor's field in the shared mode
        ("mode = 'global'", "sensing.mode"),
        ("mode = 'relative'\nsigma = 0.1", "sensing.sigma"),
    ],
)
def test_bad_sensing_input_is_one_line_naming_the_field(sensing, field):
    with pytest.raises(ScenarioError) as err:
        decode_scenario(BASE + "[sensing]\n" + sensing + "\n")
    msg = str(err.value)
    assert "\n" not in msg and field in msg, msg


def test_fov_is_for_se2_and_se3_and_the_full_circle_is_allowed():
    decode_scenario(BASE + f"[sensing]\nmode = 'relative'\nfov_rad = {2 * math.pi!r}\n")
    so3 = BASE.replace('group = "SE2"', 'group = "SO3"').replace('"se2_steering"', '"lic"')
    with pytest.raises(ScenarioError, match=r"sensing\.fov_rad: .*SO3"):
        decode_scenario(so3 + "[sensing]\nmode = 'relative'\nfov_rad = 1.0\n")


def test_relative_mode_refuses_a_law_that_needs_an_absolute_quantity(monkeypatch):
    monkeypatch.setattr(LAWS["se2_steering"], "absolute_input", "a heading in the world frame")
    with pytest.raises(ScenarioError) as err:
        decode_scenario(BASE + "[sensing]\nmode = 'relative'\n")
    assert "sensing.mode" in str(err.value) and "'se2_steering' needs a heading in the world frame" in str(err.value)
    decode_scenario(BASE)  # the shared mode gives it one


def test_relative_mode_refuses_pose_delay_compensation():
    with pytest.raises(ScenarioError, match=r"channel\.compensate_delay"):
        decode_scenario(BASE + "[channel]\ncompensate_delay = true\n[sensing]\nmode = 'relative'\n")


def test_cli_refuses_a_bad_sensor_with_exit_2_and_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE + "[sensing]\nmode = 'relative'\nsigma_rot_rad = -1.0\n")
    proc = subprocess.run([sys.executable, "-m", "coordinator.cli", "reference", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "sensing.sigma_rot_rad" in proc.stderr


def test_the_sensing_section_round_trips_through_toml():
    sc = decode_scenario(BASE + "[sensing]\nmode = 'relative'\nsigma_rot_rad = 0.01\nrange_m = 4.0\n"
                         "private_frames = true\n")
    assert decode_scenario(sc.to_toml()) == sc
    assert msgspec.to_builtins(sc)["sensing"]["mode"] == "relative"


# -- the sensor model -------------------------------------------------------------------------------------------


def _relative(sc, **sensing):
    raw = msgspec.to_builtins(sc)
    raw["sensing"] = {"mode": "relative", **sensing}
    return msgspec.convert(raw, Scenario)


def test_the_vectorised_hash_is_the_channel_models_own():
    seed = SensorModel(R.scenario("lic-se2-ring"), np.zeros((0, 2))).seed
    src, dst = np.array([0, 3, 7, 11]), np.array([1, 2, 5, 0])
    got = uniform_draws(seed, src, dst, 1234, 17)
    want = [uniform(seed, j, k, 1234, 17) for j, k in zip(src.tolist(), dst.tolist(), strict=True)]
    np.testing.assert_array_equal(got, want)


def test_sensor_noise_is_gaussian_in_the_algebra_with_the_given_sigmas_and_a_function_of_link_and_tick():
    sc = _relative(R.scenario("tc-general-se3-ring", n_agents=2, seed=SEED), sigma_rot_rad=0.02, sigma_trans_m=0.1)
    G = sc.lie_group()
    sensor = SensorModel(sc, np.array([[0, 1], [1, 0]]))
    g = G.random(np.random.default_rng(SEED), (2,))
    lam = G.relative(g[0], g[1])  # the first edge by receiver: 1 ⇝ 0
    eps = G.log(G.inverse(lam) @ np.array([sensor.sense(g, t).lam[0] for t in range(4000)]))
    np.testing.assert_allclose(eps.std(axis=0), [0.1, 0.1, 0.1, 0.02, 0.02, 0.02], rtol=0.05)
    np.testing.assert_allclose(eps.mean(axis=0), 0.0, atol=0.01)
    one = sensor.sense(g, 77)
    np.testing.assert_array_equal(one.lam, sensor.sense(g, 77).lam)  # the same tick: the same draw
    np.testing.assert_array_equal(one.lam[0], sensor.sense(g, 77, receivers=np.array([0])).lam[0])  # any batch
    assert not np.array_equal(one.lam, sensor.sense(g, 78).lam)  # another tick: another draw


def test_range_and_field_of_view_decide_what_is_sensed():
    sc = _relative(R.scenario("se2-steering-switch", n_agents=4, seed=SEED), range_m=2.0, fov_rad=math.pi / 2)
    G = sc.lie_group()
    # agent 0 at the origin facing +x; 1 ahead (sensed), 2 behind (outside the cone), 3 ahead but too far
    g = G.from_parts(np.tile(np.eye(2), (4, 1, 1)), np.array([[0.0, 0.0], [1.0, 0.3], [-1.0, 0.0], [3.0, 0.0]]))
    sensed = SensorModel(sc, np.array([[1, 0], [2, 0], [3, 0]])).sense(g, 0)
    assert sensed.edges.tolist() == [[1, 0]]
    np.testing.assert_allclose(sensed.lam[0], G.relative(g[0], g[1]), atol=1e-15)  # σ = 0: exact


# -- lockstep ≡ reference, in process ----------------------------------------------------------------------------


def _equal_reference(sc, **kw):
    result = run_in_process(sc, clock="lockstep", launcher=ThreadLauncher(), quiet=True, **kw)
    assert result.exit_code in (0, 1), result.summary.get("failure")
    ref = run_reference(sc)
    tr = result.trajectory
    for name in ("g", "xi", "aux"):
        err = np.nanmax(np.abs(getattr(tr, name) - getattr(ref, name)))
        assert err <= 1e-9, f"{name}: relative-sensing lockstep differs from the reference by {err:.3g}"
    np.testing.assert_array_equal(tr.adjacency, ref.adjacency)
    return tr, result.summary


NOISY = {"SE2": {"sigma_rot_rad": 0.01, "sigma_trans_m": 0.02, "range_m": 4.0, "fov_rad": 4.0},
         "SE3": {"sigma_rot_rad": 0.01, "sigma_trans_m": 0.02, "range_m": 5.0, "fov_rad": 5.0},
         "SO3": {"sigma_rot_rad": 0.01}, "R2": {"sigma_trans_m": 0.02, "range_m": 4.0}}


@pytest.mark.parametrize(("name", "per_process"), [("se2-steering-switch", 1), ("tc-general-se3-ring", 3),
                                                   ("lic-so3-switch", 4), ("formation-r2-grid-complete", 1),
                                                   ("ric-se3-ring", 1)])
def test_relative_sensing_lockstep_equals_the_reference_with_noise(name, per_process):
    base = R.scenario(name, n_agents=6, duration_s=1.0, seed=SEED) if "formation" not in name else \
        R.scenario(name, duration_s=1.0, seed=SEED)
    sc = _relative(base, **NOISY[base.group])
    _, summary = _equal_reference(sc, agents_per_process=per_process)
    assert summary["rejected"] == {}  # the coordinator's decoders took every state: none carried a pose
    links = summary["links"]
    assert all("sensed" in lk for lk in links)
    sensed = sum(lk["sensed"] for lk in links)
    not_sensed = sum(lk["channel"].get("not used: not sensed", 0) for lk in links)
    assert sensed > 0 and sum(lk["used"] for lk in links) <= sensed
    if "range_m" in NOISY[base.group] and base.law != "ric":
        assert not_sensed > 0  # range and field of view really cut links
    assert all(lk["used"] + lk["channel"].get("not used: not sensed", 0) == lk["channel"].get("delivered", 0)
               for lk in links)


@pytest.mark.parametrize("per_process", [1, 3])
def test_relative_sensing_with_loss_and_a_range_graph_equals_the_reference(per_process):
    raw = msgspec.to_builtins(R.scenario("se2-steering-switch", n_agents=6, duration_s=1.0, seed=SEED))
    raw["channel"] = {"loss": 0.3, "delay_ms": 30.0, "jitter_ms": 10.0}
    raw["graph"] = {"kind": "range", "radius_m": 4.0}
    sc = _relative(msgspec.convert(raw, Scenario), sigma_rot_rad=0.01, sigma_trans_m=0.02, fov_rad=4.5)
    _, summary = _equal_reference(sc, agents_per_process=per_process)
    ch = [lk["channel"] for lk in summary["links"]]
    assert sum(c.get("dropped: loss", 0) for c in ch) > 0 and sum(c.get("not used: not sensed", 0) for c in ch) > 0


# -- no absolute pose on the wire ------------------------------------------------------------------------------


def test_a_relative_agents_states_carry_no_pose_and_one_that_does_is_rejected():
    sc = _relative(R.scenario("se2-steering-switch", n_agents=4, seed=SEED))
    G, law = sc.lie_group(), sc.build_law()
    ctrl = BlockController(sc, range(0, 2))
    rows = ctrl.states_for(0, np.array([0, 1]), None)
    assert rows.to_msg().g == b""
    relative = channels_for(G, n_agents=4, aux_dim=law.aux_dim, relative=True)["states"]
    key = Keys("t").states("0-1")
    assert relative.decode(relative.encode(rows, key=key), key=key) is not None
    with_pose = StateRows(0, 0.0, 0, np.array([0, 1]), np.array([0, 0]), G.identity((2,)), rows.aux, rows.xi)
    assert relative.decode(relative.encode(with_pose, key=key), key=key) is None
    assert [why for (_, why) in relative.rejected] == [
        "g: a pose in a state (sensing.mode = relative: no absolute pose on the wire)"]


def test_a_relative_run_puts_no_absolute_pose_on_the_bus():
    """Every message of an in-process relative run, tapped on its bus: no `Poses` at all, `States` with no pose, and
    what the agents sensed (`Sensed`) every tick."""
    sc = _relative(R.scenario("se2-steering-switch", n_agents=4, duration_s=0.3, seed=SEED), sigma_rot_rad=0.01)
    net = MemoryNetwork()
    tap_bus = net.open("tap")
    decoder = msgspec.msgpack.Decoder(AnyMsg)
    kinds: Counter = Counter()
    pose_bytes = []

    def tap(key: str, payload: bytes) -> None:
        msg = decoder.decode(payload[:-TAG_BYTES])  # the body under the run's HMAC tag
        kinds[type(msg).__name__] += 1
        if isinstance(msg, States):
            pose_bytes.append(len(msg.g))

    sub = tap_bus.subscribe("swarm/**", tap)
    try:
        result = run_in_process(sc, clock="lockstep", launcher=ThreadLauncher(net), agents_per_process=(1, 3),
                                secret_hex="5e" * 32, quiet=True)
    finally:
        sub.undeclare()
    assert result.exit_code in (0, 1) and result.summary["rejected"] == {}
    assert kinds["Poses"] == 0 and kinds["Sensed"] == 2 * sc.n_steps and kinds["States"] == 2 * sc.n_steps
    assert set(pose_bytes) == {0}


# -- private frames and frame invariance ------------------------------------------------------------------------


def _sensing(sc, **sensing):
    raw = msgspec.to_builtins(sc)
    raw["sensing"] = sensing
    return msgspec.convert(raw, Scenario)


@pytest.mark.parametrize("name", ["lic-se2-ring", "lic-so3-switch"])
def test_private_frames_break_the_shared_mode_and_leave_the_relative_mode_exactly_as_it_was(name):
    sc = R.scenario(name)
    plain = run_reference(sc)
    assert convergence_report(sc, plain).coordinated
    shared = _sensing(sc, private_frames=True)
    report = convergence_report(shared, run_reference(shared))
    assert not report.coordinated  # each receiver forms (f_k g_k)⁻¹ f_j g_j, not λ_jk
    final = {r.name: r.final for r in report.rows}[report.target]
    assert final > 1e3 * sc.convergence.eps, final
    for frames in (False, True):
        rel = _sensing(sc, mode="relative", private_frames=frames)
        tr = run_reference(rel)
        assert convergence_report(rel, tr).coordinated
        for field in ("g", "xi", "aux"):
            err = np.abs(getattr(tr, field) - getattr(plain, field)).max()
            assert err <= 1e-9, f"{field}: relative sensing with private frames={frames} differs by {err:.3g}"


def _relative_trajectory(tr) -> np.ndarray:
    """λ_jk(t) = g_k⁻¹ g_j of every pair at every recorded tick: (T, N, N, d, d), [t, k, j]."""
    g = tr.g
    return np.linalg.inv(g)[:, :, None] @ g[:, None, :]


@pytest.mark.parametrize(("name", "sensing"), [
    ("se2-steering-switch", {"sigma_rot_rad": 0.01, "sigma_trans_m": 0.02, "range_m": 6.0, "fov_rad": 5.0}),
    ("tc-general-se3-ring", {"sigma_rot_rad": 0.01, "sigma_trans_m": 0.02}),
])
def test_a_global_left_translation_of_the_start_leaves_every_relative_trajectory_as_it_was(name, sensing):
    base = R.scenario(name, duration_s=4.0, seed=SEED)
    G, law = base.lie_group(), base.build_law()
    g0, aux0 = initial_state(base)
    h = G.random(np.random.default_rng(SEED), (), position_scale=50.0)  # one rigid motion of the whole start
    print(f"left translation by\n{h}")
    for mode in ("shared", "relative"):
        extra = sensing if mode == "relative" else {}
        runs = []
        for start in (g0, h @ g0):
            raw = msgspec.to_builtins(base)
            # the auxiliary states are body-frame quantities: the same numbers wherever the swarm starts
            raw["init"] = {"poses": start.tolist(), "aux": aux0[:, :law.state_dim].tolist()}
            raw["sensing"] = {"mode": mode, **extra}
            runs.append(run_reference(msgspec.convert(raw, Scenario)))
        a, b = runs
        err = np.abs(_relative_trajectory(a) - _relative_trajectory(b)).max()
        assert err <= 1e-9, f"{mode}: the relative trajectories differ by {err:.3g}"
        np.testing.assert_allclose(b.xi, a.xi, atol=1e-9)
        np.testing.assert_allclose(b.aux, a.aux, atol=1e-9)
        assert np.abs(b.g - a.g).max() > 1.0  # the absolute poses really moved


# -- over zenoh, real processes -----------------------------------------------------------------------------------


@pytest.mark.integration
def test_relative_sensing_over_zenoh_equals_the_reference_with_noise(tmp_path):
    """World, a single agent and a hosted block as processes on loopback zenoh: noisy sensing, range, field of view
    and a lossy channel, lockstep ≡ the reference; no state carried a pose (none rejected), sensed links counted."""
    raw = msgspec.to_builtins(R.scenario("se2-steering-switch", n_agents=5, duration_s=1.0, seed=SEED))
    raw["channel"] = {"loss": 0.2}
    sc = _relative(msgspec.convert(raw, Scenario), **NOISY["SE2"])
    proc, out = R.run(sc, tmp_path, "--clock", "lockstep", "--agents-per-process", "4", "--no-record")
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    tr, summary = R.load(out)
    ref = run_reference(sc)
    for name in ("g", "xi", "aux"):
        err = np.abs(getattr(tr, name) - getattr(ref, name)).max()
        assert err <= 1e-9, f"{name}: the zenoh run differs from the reference by {err:.3g}"
    np.testing.assert_array_equal(tr.adjacency, ref.adjacency)
    assert summary["rejected"] == {} and all(code == 0 for code in summary["exit_codes"].values())
    links = summary["links"]
    assert sum(lk["sensed"] for lk in links) > 0 and sum(lk["channel"].get("dropped: loss", 0) for lk in links) > 0


@pytest.mark.integration
def test_the_recording_draws_what_each_agent_sensed_beside_what_it_heard(tmp_path):
    """A recorded relative run over zenoh: `/world/sensed` holds, every tick, one arrow per link whose receiver
    sensed its sender (the sensors recomputed from the recorded truth), beside the heard links of `/world/links`."""
    sc = _relative(R.scenario("se2-steering-switch", n_agents=5, duration_s=1.0, seed=SEED), range_m=4.0,
                   fov_rad=3.0)
    proc, out = R.run(sc, tmp_path, "--clock", "lockstep", "--agents-per-process", "3")  # hosts of 3 and 2 agents
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    tr, _ = R.load(out)
    sensor = SensorModel(sc, build_schedule(sc).union())
    want = [len(sensor.sense(tr.g[i], i).edges) for i in range(len(tr.t))]
    ticks, rows = R.rrd_rows(out / "recording.rrd", "/world/sensed", "Arrows3D:vectors")
    got = dict(zip(ticks.tolist(), (len(r) for r in rows), strict=True))
    assert [got.get(i, 0) for i in range(len(tr.t))] == want
    assert 0 < max(want) < len(sensor.candidates)  # range and field of view cut some links
    heard, _ = R.rrd_rows(out / "recording.rrd", "/world/links", "Arrows3D:vectors")
    assert len(heard) > 0


# -- the built-ins ---------------------------------------------------------------------------------------------------


RELATIVE = [n for n in builtin_scenarios() if "relative" in n]


def test_the_relative_builtins_cover_every_group_and_the_switching_digraph_with_loss():
    scs = [load_scenario(n) for n in RELATIVE]
    assert all(s.sensing.mode == "relative" and s.sensing.private_frames for s in scs)
    assert {s.group for s in scs} == {"SO3", "SE2", "SE3", "R2"}
    assert any(s.graph.kind == "switch" and s.channel.loss > 0 for s in scs)


@pytest.mark.parametrize("name", RELATIVE)
def test_every_relative_builtin_coordinates_above_its_noise_floor(name):
    sc = load_scenario(name)
    rep = convergence_report(sc, run_reference(sc))
    print(rep.text)
    assert rep.coordinated


# -- realtime and the rejoin rule -----------------------------------------------------------------------------------


def test_a_realtime_relative_run_senses_hears_and_rejects_nothing():
    sc = _relative(R.scenario("se2-steering-switch", n_agents=4, duration_s=1.0, seed=SEED), sigma_rot_rad=0.01,
                   range_m=6.0)
    result = run_in_process(sc, clock="realtime", agents_per_process=(1, 3), quiet=True)
    assert result.exit_code in (0, 1), result.summary.get("failure")
    summary = result.summary
    assert summary["rejected"] == {} and summary["ticks"] == sc.n_steps
    links = summary["links"]
    assert sum(lk["sensed"] for lk in links) > 0 and sum(lk["used"] for lk in links) > 0
    assert all(lk["used"] <= lk["sensed"] for lk in links)


def test_a_relative_rejoin_adopts_a_sensed_neighbours_aux_through_its_sensed_pose():
    sc = _relative(R.scenario("tc-general-se3-ring", n_agents=4, seed=SEED))
    G, law = sc.lie_group(), sc.build_law()
    ctrl = BlockController(sc, range(1, 2), clock="realtime")
    aux0 = np.arange(law.aux_dim, dtype=float) + 1.0
    heard = StateRows(5, 0.05, 0, np.array([0]), np.array([5]), np.zeros((1, 0, 0)), aux0[None],
                      np.zeros((1, G.dim)))
    ctrl.receive(heard, now_ns=0, now_s=0.0)
    lam = G.exp(np.array([[0.5, -0.2, 0.1, 0.3, 0.0, -0.4]]))
    how = ctrl.adopt(1, None, now_ns=0, now_s=0.0, sensed=SensedEdges(np.array([[0, 1]]), lam))
    assert how == "adopted agent 0's auxiliary state (sensed)"
    np.testing.assert_allclose(ctrl.aux[1], G.Ad_apply(lam, aux0[None])[0], atol=1e-12)  # Ad_λ η_j
    how = ctrl.adopt(1, None, now_ns=0, now_s=0.0, sensed=SensedEdges(np.zeros((0, 2), np.intp), lam[:0]))
    assert how == "no sensed neighbour heard: initialised in its own frame"


def test_a_relative_rejoin_keeps_the_constants_its_state_carries():
    sc = _relative(R.scenario("formation-r2-grid-complete", seed=SEED))
    law = sc.build_law()
    ctrl = BlockController(sc, range(2, 3), clock="realtime")
    own = ctrl.aux[2].copy()
    ctrl.adopt(2, None, now_ns=0, now_s=0.0, sensed=SensedEdges(np.zeros((0, 2), np.intp), np.zeros((0, 3, 3))))
    np.testing.assert_array_equal(ctrl.aux[2][law.state_dim:], own[law.state_dim:])  # its offset h_k


def test_topology_check_says_a_sensing_range_makes_the_schedule_an_upper_bound(tmp_path):
    proc = subprocess.run(R.swarm_cmd("topology", "check", "relative-r2-formation-grid-range", "--json"),
                          capture_output=True, text=True, timeout=120, cwd=R.ROOT, env=R.env(tmp_path))
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["upper_bound_only"] and "relative sensing" in got["note"]
    proc = subprocess.run(R.swarm_cmd("topology", "check", "relative-so3-lic-switch", "--json"),
                          capture_output=True, text=True, timeout=120, cwd=R.ROOT, env=R.env(tmp_path))
    assert "upper_bound_only" not in json.loads(proc.stdout)  # no range, no field of view: the schedule is it


@pytest.mark.parametrize("name", ["lic-se2-ring", "tc-biinvariant-so3-ring", "se3-steering-helical-switch",
                                  "formation-r2-grid-complete", "splay-se2-switch"])
def test_noiseless_relative_sensing_is_the_shared_mode(name):
    sc = R.scenario(name, duration_s=2.0, seed=SEED)
    shared, relative = run_reference(sc), run_reference(_relative(sc))
    for field in ("g", "xi", "aux"):
        assert np.abs(getattr(shared, field) - getattr(relative, field)).max() <= 1e-9, field
    np.testing.assert_array_equal(shared.adjacency, relative.adjacency)


def test_sensed_messages_are_decoded_strictly():
    from swarm.wire import SensedRows

    G = SE2
    ch = channels_for(G, n_agents=4, aux_dim=3, relative=True, n_steps=100)["sensed"]
    key = Keys("t").sensed("0-1")
    lam = G.exp(np.array([[0.1, 0.2, 0.3], [0.0, 1.0, -0.5], [2.0, 0.0, 0.1]]))

    def rows(**kw):
        base = {"tick": 3, "t_s": 0.03, "agents": np.array([0, 1]), "count": np.array([2, 1]),
                "sources": np.array([1, 3, 2]), "lam": lam}
        return SensedRows(**(base | kw))

    got = ch.decode(ch.encode(rows(), key=key), key=key)
    assert got is not None and got.edges().tolist() == [[1, 0], [3, 0], [2, 1]]
    np.testing.assert_array_equal(got.lam, lam)
    bad = {"self-loop": rows(sources=np.array([0, 3, 2])),
           "sources not increasing": rows(sources=np.array([3, 1, 2])),
           "count length": rows(count=np.array([2, 2])),
           "neighbour id": rows(sources=np.array([1, 7, 2])),
           "invalid pose": rows(lam=lam * np.array([1.0, 1.0, 1.0])[:, None] + np.eye(3) * 0.5),
           "agent id outside the key's block": rows(agents=np.array([0, 2]))}
    for why, msg in bad.items():
        assert ch.decode(ch.encode(msg, key=key), key=key) is None, why
    assert {reason for (_, reason) in ch.rejected} == set(bad)
