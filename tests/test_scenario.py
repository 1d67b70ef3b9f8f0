"""Scenario files: every built-in loads; every malformed file gets one clear error naming the field."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from swarm.scenario import Scenario, ScenarioError, builtin_scenarios, decode_scenario, initial_state, load_scenario
from swarm.trajectory import Trajectory
from tests import _support as S

BASE = S.BASE_SCENARIO_TOML


def test_builtins_cover_every_law_and_group():
    scs = [load_scenario(n) for n in builtin_scenarios()]
    from swarm.laws import LAWS

    assert {s.law for s in scs} == set(LAWS)
    assert {s.group for s in scs} >= {"SO3", "SE2", "SE3"}
    assert any(s.graph.kind == "switch" for s in scs)


def test_roundtrip_through_toml():
    for name in builtin_scenarios():
        sc = load_scenario(name)
        assert decode_scenario(sc.to_toml()) == sc


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ("colour = 'red'", "colour"),
        ("[gains]\nk_c = 'fast'", "gains.k_c"),
        ("[graph]\nkind = 'hexagon'", "graph.kind"),
        ("[graph]\nkindd = 'ring'", "graph.kindd"),
        ("[init]\naux = [[1.0, 2.0]]", "init.aux"),
        ("[init]\nposes = [[[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]]", "init.poses"),
        ("[graph]\nkind = 'edges'", "graph.edges"),
        ("[graph]\nkind = 'edges'\nedges = [[0, 9]]", "graph"),
        ("[actuation]\npreset = 'e1+u2e2'", "actuation.preset"),
        ("[graph.schedule]\nkind = 'periodic'\ndwell_s = -1.0", "graph.schedule.dwell_s"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nloss = 0.3", "events[0].edge"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 1]", "events[0]: `link` needs at least one of"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 1]\nloss = 1.5", "events[0].loss"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 1]\ndelay_ms = -4.0", "events[0].delay_ms"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 1]\njitter_ms = inf", "events[0].jitter_ms"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 1]\nloss = 0.1\nfor_s = 2.0", "events[0].for_s"),
        ("[[events]]\nt_s = 1.0\naction = 'link'\nedge = [0, 9]\nloss = 0.1", "events[0].edge"),
        ("[[events]]\nt_s = 1.0\naction = 'fail'\nedge = [0, 1]\nloss = 0.1", "events[0].loss"),
        ("[[events]]\nt_s = 1.0\naction = 'lnk'\nedge = [0, 1]", "events[0].action"),
        ("[recording]\nagents_in_ful = 3", "recording.agents_in_ful: unknown field"),
        ("[recording]\nagents_in_full = -1", "recording.agents_in_full"),
        ("[recording]\nagents_in_full = [0, 9]", "recording.agents_in_full: agent ids in 0..3"),
        ("[recording]\nagents_in_full = [1, 1]", "recording.agents_in_full: each agent id at most once"),
        ("[recording]\nagents_in_full = 'some'", "recording.agents_in_full"),
        ("[recording]\ngraph_view_max_agents = -1", "recording.graph_view_max_agents"),
        ("[recording]\nseries_max_agents = 1.5", "recording.series_max_agents"),
    ],
)
def test_malformed_scenario_names_the_field(extra, field):
    with pytest.raises(ScenarioError) as err:
        decode_scenario(BASE + extra)
    msg = str(err.value)
    assert "\n" not in msg
    assert field in msg, msg


def test_recording_options_pick_the_agents_drawn_in_full():
    from swarm.scenario import RecordingSpec

    assert decode_scenario(BASE).recording is None  # the defaults, and no [recording] table written back
    assert "[recording]" not in decode_scenario(BASE).to_toml()
    assert RecordingSpec().full_ids(6).tolist() == list(range(6))  # a small swarm: every agent in full
    evenly = RecordingSpec().full_ids(1000)
    assert len(evenly) == 32 and evenly[0] == 0 and np.all(np.diff(evenly) >= 31)
    sc = decode_scenario(BASE + "[recording]\nagents_in_full = [3, 1]\ngraph_view_max_agents = 0\n")
    assert sc.recording_spec.full_ids(4).tolist() == [1, 3] and sc.recording_spec.graph_view_max_agents == 0
    assert decode_scenario(sc.to_toml()) == sc


@pytest.mark.parametrize(
    ("replace", "field"),
    [
        (("n_agents = 4", "n_agents = 0"), "n_agents"),
        (("duration_s = 1.0", "duration_s = 1.0\ndt_s = 0.0"), "dt_s"),
        (("duration_s = 1.0", "duration_s = 1.0\ndt_s = -0.01"), "dt_s"),
        (("n_agents = 4", "n_agents = 'four'"), "n_agents"),
        (('group = "SE2"', 'group = "SE7"'), "group"),
        (('law = "se2_steering"', 'law = "flocking"'), "law"),
        (('group = "SE2"', 'group = "SO3"'), "law"),  # se2_steering does not fit SO(3)
    ],
)
def test_bad_values_name_the_field(replace, field):
    with pytest.raises(ScenarioError) as err:
        decode_scenario(BASE.replace(*replace))
    assert field in str(err.value), str(err.value)


def test_law_that_needs_full_actuation_is_refused():
    text = BASE.replace('law = "se2_steering"', 'law = "lic"') + "[actuation]\npreset = 'steering'\n"
    with pytest.raises(ScenarioError, match="full actuation"):
        decode_scenario(text)


def test_initial_eta_outside_C_is_refused():
    text = (BASE.replace('group = "SE2"', 'group = "SO3"').replace('law = "se2_steering"', 'law = "tc_biinvariant"')
            + "[actuation]\npreset = 'e1+u2e2'\n[init]\naux = " + str([[0.5, 0.1, 0.0]] * 4) + "\n")
    with pytest.raises(ScenarioError, match=r"init\.aux.*actuation set"):
        decode_scenario(text)


FORMATION = """
name = "f"
group = "SE2"
law = "formation"
n_agents = 4
duration_s = 1.0
"""
_EYE3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (FORMATION, "formation: law 'formation' needs a [formation] table"),
        (FORMATION + "[formation]\n", "formation: give either `shape` or `offsets`"),
        (FORMATION + "[formation]\nshape = 'line'\noffsets = " + str([_EYE3] * 4), "not both"),
        (FORMATION + "[formation]\nshape = 'star'", "formation.shape"),
        (FORMATION + "[formation]\nshape = 'cube'", "formation.shape: 'cube' is a 3D shape"),
        (FORMATION.replace('"SE2"', '"SE3"') + "[formation]\nshape = 'cube'", "formation.shape: 'cube' has 8 vertices"),
        (FORMATION.replace('"SE2"', '"SO3"') + "[formation]\nshape = 'grid'", "formation.shape"),
        (FORMATION + "[formation]\nshape = 'line'\nspacing_m = 0.0", "formation.spacing_m"),
        (FORMATION + "[formation]\nshape = 'line'\nspacing_m = nan", "formation.spacing_m"),
        (FORMATION + "[formation]\nshape = 'line'\naxis = [0.0, 0.0, 1.0]", "formation.axis"),
        (FORMATION + "[formation]\nshape = 'line'\nfacing = 'tangent'", "formation.facing"),
        (FORMATION + "[formation]\nshape = 'line'\nvelocity = [1.0, 0.0]", "formation.velocity"),
        (FORMATION + "[formation]\nshape = 'line'\nvelocity = [1.0, 0.0, nan]", "formation.velocity"),
        (FORMATION + "[formation]\noffsets = " + str([_EYE3] * 3), "formation.offsets: expected 4 matrices"),
        (FORMATION + "[formation]\noffsets = " + str([[[1.0, 0.0], [0.0, 1.0]]] * 4), "formation.offsets"),
        (FORMATION + "[formation]\noffsets = " + str([[[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]] * 4),
         "formation.offsets: SE2: rotation block not orthogonal"),
        (FORMATION + "[formation]\noffsets = " + str([_EYE3] * 3)[:-1] + ", [[1.0, 0.0, nan], [0.0, 1.0, 0.0], "
         "[0.0, 0.0, 1.0]]]", "formation.offsets: SE2: non-finite"),
        (FORMATION + "[formation]\nshape = 'line'\n[actuation]\npreset = 'steering'",
         "actuation: law 'formation' needs full"),
        (FORMATION.replace('"formation"', '"se2_steering"') + "[formation]\nshape = 'line'",
         "formation: only law 'formation'"),
        (FORMATION + "[formation]\nshape = 'line'\n[init]\naux = [[0.1, 0.0, 0.0]]",
         "init.aux: law 'formation' needs 4 rows of 3"),
        (FORMATION + "[formation]\nshape = 'line'\nvelocity = [1.0, 0.0, 0.0]\n[init]\naux = [[0.1]]", "init.aux"),
        (FORMATION + "[formation]\nshape = 'line'\n[init]\nrotation_max_rad = 4.0", "init.rotation_max_rad"),
        (FORMATION.replace('"SE2"', '"R2"') + "[formation]\nshape = 'line'\n[init]\nrotation_max_rad = 1.0",
         "init.rotation_max_rad: R2 has no rotations"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\nphases_rad = [0.0, 1.0]", "splay.phases_rad"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\ncoupling = 'offsets'\nphases_rad = [0.0, 1.0]",
         "splay.phases_rad: one angle per agent"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\ncoupling = 'kuramoto'", "splay.coupling"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\nk_phase = -1.0", "splay.k_phase"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\nharmonics = -1", "splay.harmonics"),
        (BASE.replace("se2_steering", "se2_splay") + "[splay]\nk_phas = 1.0", "splay.k_phas: unknown field"),
        (BASE + "[splay]\n", "splay: only law 'se2_splay'"),
        (BASE.replace("se2_steering", "se2_splay") + "omega0 = 0.0\n", "omega0"),
        (BASE + "omega0 = 1.0\n", "omega0: only used by laws"),
    ],
)
def test_bad_formation_or_splay_input_is_one_line_naming_the_field(text, field):
    with pytest.raises(ScenarioError) as err:
        decode_scenario(text)
    msg = str(err.value)
    assert "\n" not in msg
    assert field in msg, msg


def test_a_formation_scenario_starts_from_virtual_poses_and_explicit_aux_gets_its_offsets():
    """Drawn poses are the virtual poses x_k (g_k = x_k h_k, rotations within init.rotation_max_rad of the
    identity); explicit init.aux gives η only, the offsets are the formation's."""
    from swarm.lie import SO3

    sc = load_scenario("formation-so3-polygon-ring")
    g, aux = initial_state(sc)
    h = sc.formation_offsets()
    x = g @ np.swapaxes(h, -1, -2)
    assert np.linalg.norm(SO3.log(x), axis=-1).max() < sc.init.rotation_max_rad
    law = sc.build_law()
    np.testing.assert_array_equal(law.offsets_of(aux), h)
    import msgspec

    eta = np.full((sc.n_agents, 3), 0.1)
    explicit = msgspec.structs.replace(sc, init=msgspec.structs.replace(sc.init, aux=eta.tolist()))
    _, aux2 = initial_state(explicit)
    np.testing.assert_array_equal(aux2[:, :3], eta)
    np.testing.assert_array_equal(law.offsets_of(aux2), h)


def test_cli_refuses_a_bad_formation_with_exit_2_and_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(FORMATION + "[formation]\noffsets = " + str([_EYE3] * 3) + "\n")
    proc = subprocess.run([sys.executable, "-m", "coordinator.cli", "reference", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "formation.offsets" in proc.stderr, proc.stderr


def test_unknown_builtin_lists_the_known_ones():
    with pytest.raises(ScenarioError, match="se2-steering-switch"):
        load_scenario("no-such-scenario")


def test_initial_state_is_deterministic_and_explicit_values_win():
    sc = load_scenario("se2-steering-switch")
    g1, a1 = initial_state(sc)
    g2, a2 = initial_state(sc)
    assert np.array_equal(g1, g2) and np.array_equal(a1, a2)
    g3, _ = initial_state(load_scenario("se2-steering-switch", seed=99))
    assert not np.allclose(g1, g3)
    import msgspec

    explicit = msgspec.structs.replace(sc, init=msgspec.structs.replace(sc.init, poses=g1.tolist(), aux=a1.tolist()))
    g4, a4 = initial_state(explicit)
    np.testing.assert_array_equal(g4, g1)
    np.testing.assert_array_equal(a4, a1)


def test_cli_reference_writes_the_contract_for_every_builtin(tmp_path, capsys):
    # `swarm reference`'s own main, in this process: one interpreter start per built-in would be most of the time
    # (test_cli_reference_by_builtin_name_prints_the_convergence_table runs the command as a process)
    from coordinator.cli import main

    for name in builtin_scenarios():
        sc = load_scenario(name, duration_s=0.5)
        path = tmp_path / f"{name}.toml"
        path.write_text(sc.to_toml())
        out = tmp_path / name
        code = main(["reference", str(path), "--out", str(out)])
        assert code in (0, 1), capsys.readouterr()  # 1: not coordinated within half a second, as expected
        tr = Trajectory.load(out / "trajectory.npz")
        G = sc.lie_group()
        T, N = sc.n_steps, sc.n_agents
        law = sc.build_law()
        assert tr.t.shape == (T,)
        assert tr.g.shape == (T, N, G.matrix_dim, G.matrix_dim)
        assert tr.xi.shape == (T, N, G.dim)
        assert tr.aux.shape == (T, N, law.aux_dim)
        assert tr.adjacency.shape == (T, N, N)
        assert tr.group == sc.group and tr.law == sc.law
        assert isinstance(decode_scenario(tr.scenario_toml), Scenario)
        # g_{i+1} = g_i exp(dt ξ_i): the npz is self-consistent
        np.testing.assert_allclose(tr.g[1:], tr.g[:-1] @ G.exp(sc.dt_s * tr.xi[:-1]), atol=1e-12)


def test_cli_reports_scenario_errors_in_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE + "speed = 3\n")
    proc = subprocess.run([sys.executable, "-m", "coordinator.cli", "reference", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "speed" in proc.stderr


def test_cli_scenarios_lists_every_builtin(tmp_path):
    proc = S.swarm(tmp_path, "scenarios")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == len(builtin_scenarios())
    for line, name in zip(lines, builtin_scenarios(), strict=True):
        sc = load_scenario(name)
        assert line.split()[:5] == [name, sc.group, sc.law, str(sc.n_agents), sc.graph.kind], line
        assert sc.description and line.endswith(sc.description)


def test_cli_reference_by_builtin_name_prints_the_convergence_table(tmp_path):
    """A bare name (no such file in the working directory) runs the built-in; the table printed is the npz's."""
    from swarm import metrics as M

    out = tmp_path / "out"
    proc = S.swarm(tmp_path, "reference", "lic-se2-ring", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr  # 0: coordinated
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("lic-se2-ring: lic on SE2")
    assert lines[1].split() == ["metric", "E(0)", "E(end)", "t(1e-02)", "s", "t(1e-03)", "s", "rate", "1/s"]
    rows = {line.split()[0]: line.split() for line in lines[3:] if line.startswith("E_")}
    assert set(rows) == {"E_RIC", "E_LIC", "E_TC", "E_eta_r"}
    assert any(line.startswith("COORDINATED: E_LIC < 0.001 from t = ") for line in lines)
    sc = load_scenario("lic-se2-ring")
    tr = Trajectory.load(out / "trajectory.npz")
    assert tr.g.shape[:2] == (sc.n_steps, sc.n_agents) and tr.law == "lic"
    e_lic = M.e_lic(sc.lie_group(), tr.g, tr.xi)
    assert float(rows["E_LIC"][1]) == pytest.approx(e_lic[0], rel=1e-3)
    assert float(rows["E_LIC"][2]) == pytest.approx(e_lic[-1], rel=1e-3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "lic-se2-ring" and summary["convergence"]["coordinated"] is True


PURE_CORE = ["swarm.lie", "swarm.laws", "swarm.metrics", "swarm.scenario", "swarm.wire", "swarm.report",
             "swarm.trajectory", "swarm.bus", "topology", "sim_world", "agent"]  # the nodes too: they take a bus


def _foreign_modules(imports: list[str]) -> list[str]:
    """zenoh / rerun modules loaded by a fresh interpreter after `imports` and a short reference run."""
    return S.foreign_modules_after([*(f"import {m}" for m in imports), "from sim_world import run_reference",
                                    "from swarm.scenario import load_scenario",
                                    "run_reference(load_scenario('se2-steering-switch', duration_s=0.05))"])


def test_pure_numpy_core_imports_neither_zenoh_nor_rerun():
    assert _foreign_modules(PURE_CORE) == []
    # the probe sees the transport shell's import: the check above could fail
    assert "zenoh" in _foreign_modules([*PURE_CORE, "swarm.transport"])
