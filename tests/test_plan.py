"""The run plan (coordinator/_plan.py), with nothing running: the option checks and their one-line texts, each
child's command line and environment, the coordinator's zenoh options, the run directory's layout."""

from __future__ import annotations

import sys
from pathlib import Path

import msgspec
import pytest

from coordinator import RecordingOptions, TopologyOptions, plan_run
from coordinator._plan import agent_blocks
from swarm.scenario import EventSpec, GraphSpec, ScenarioError
from swarm.wire import SECRET_ENV, SecretError
from tests import _runs as R

SECRET = "ab" * 32
ENV = {SECRET_ENV: SECRET, "HOME": "/home/x"}
SEED_EP = "tcp/127.0.0.1:7999"


def _sc(n: int = 6):
    return R.scenario("lic-se2-ring", n_agents=n, duration_s=1.0)


def _plan(tmp_path: Path, **kw):
    kw.setdefault("environ", ENV)
    kw.setdefault("out_dir", tmp_path / "run")
    kw.setdefault("run_id", "plan-test")
    return plan_run(kw.pop("sc", None) or _sc(), endpoint=lambda: SEED_EP, **kw)


@pytest.mark.parametrize(("kw", "text"), [
    ({"clock": "wallclock"}, "--clock: lockstep or realtime, not 'wallclock'"),
    ({"topology": TopologyOptions(zenoh_topology="mesh")}, "--topology: peer or router, not 'mesh'"),
    ({"topology": TopologyOptions(agents_per_process=0)}, "--agents-per-process: at least 1, got 0"),
    ({"topology": TopologyOptions(agents_per_process=(4, 1))},
     "agents_per_process: block sizes of at least 1 summing to 6, got [4, 1]"),
    ({"recording": RecordingOptions(view_url="http://x:1")},
     "--view-url 'http://x:1': a Rerun gRPC URL like rerun+http://127.0.0.1:9876/proxy"),
    ({"recording": RecordingOptions(record=False, view_url="rerun+http://127.0.0.1:9/proxy")},
     "--view and --view-url show the recording: they cannot be combined with --no-record"),
    ({"topology": TopologyOptions(external=True), "run_id": None},
     "--external: give the --run-id the world and agents were started with"),
    ({"topology": TopologyOptions(external=True)},
     "--external: give the zenoh endpoint the world and agents use (-e or --listen)"),
    ({"topology": TopologyOptions(external=True, connect=("tcp/10.0.0.2:7447",)), "environ": {}},
     f"--external: set ${SECRET_ENV} to the secret the world and agents were given"),
    ({"run_id": "a/b"}, "run id 'a/b': must be non-empty, without / * $ ? # [ ] or spaces"),
])
def test_bad_options_are_one_line_errors_before_anything_is_written(tmp_path, kw, text):
    with pytest.raises(ValueError) as exc:
        _plan(tmp_path, **kw)
    assert str(exc.value) == text
    assert not (tmp_path / "run").exists()


def test_external_without_a_run_id_is_refused_before_the_checks_that_need_the_network(tmp_path):
    # no endpoint and no secret either: the run id is what is said first
    with pytest.raises(ValueError, match=r"^--external: give the --run-id"):
        _plan(tmp_path, topology=TopologyOptions(external=True), run_id=None, environ={})


def test_view_without_a_display_is_refused_unless_it_streams_elsewhere(tmp_path, monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(ValueError, match=r"^--view: no display \(DISPLAY / WAYLAND_DISPLAY unset\); .*--view-url"):
        _plan(tmp_path, recording=RecordingOptions(view=True))
    assert _plan(tmp_path, recording=RecordingOptions(view=True, view_url="rerun+http://127.0.0.1:9/proxy"))


def test_a_bad_secret_a_missing_zenoh_config_and_a_bad_scripted_link_are_refused(tmp_path):
    with pytest.raises(SecretError, match=rf"\${SECRET_ENV} must be at least 16 bytes"):
        _plan(tmp_path, environ={SECRET_ENV: "abcd"})
    with pytest.raises(ValueError, match=r"^--zenoh-config: no file .*nope\.json5$"):
        _plan(tmp_path, topology=TopologyOptions(zenoh_config=tmp_path / "nope.json5"))
    sc = msgspec.structs.replace(_sc(), graph=GraphSpec(kind="ring"),
                                 events=[EventSpec(t_s=0.1, action="link", edge=(0, 2), loss=0.5)])
    with pytest.raises(ScenarioError, match=r"is not a link of the graph"):
        _plan(tmp_path, sc=sc)


def test_peer_children_mesh_over_the_seed_and_their_own_loopback_listeners(tmp_path):
    plan = _plan(tmp_path, clock="lockstep")
    out = tmp_path / "run"
    assert plan.seed_endpoint == SEED_EP and plan.network_text == "peer" and plan.spawn
    own = plan.coordinator_zenoh
    assert (own.mode, own.listen, own.connect, own.config_file, own.multicast_scouting) == (
        "peer", (SEED_EP,), (), None, False)
    base = (sys.executable, "-m", "coordinator.cli")
    args = (str(out / "scenario.toml"), "--run-id", "plan-test", "--clock", "lockstep",
            "-m", "peer", "-e", SEED_EP, "-l", "tcp/127.0.0.1:0")
    world = plan.child("world")
    assert world.argv == (*base, "world", *args, "--checkpoint", str(out / "world.ckpt.npz"))
    assert world.log == out / "logs" / "world.log"
    assert [c.name for c in plan.children] == ["world", *(f"agent-{k}" for k in range(6))]
    assert plan.child("agent-3").argv == (*base, "agent", "--id", "3", *args)
    assert plan.env[SECRET_ENV] == SECRET and plan.env["HOME"] == "/home/x" and plan.secret == bytes.fromhex(SECRET)
    assert plan.hosted_by == {}


def test_router_children_are_clients_and_config_and_scouting_reach_every_child(tmp_path, monkeypatch):
    conf = tmp_path / "z.json5"
    conf.write_text("{}")
    top = TopologyOptions(zenoh_topology="router", connect=("tcp/10.0.0.2:7447",), zenoh_config=conf.name,
                          multicast_scouting=True)
    monkeypatch.chdir(tmp_path)  # a relative --zenoh-config: the children get it absolute
    plan = _plan(tmp_path, topology=top, clock="realtime")
    own = plan.coordinator_zenoh
    assert (own.mode, own.listen, own.connect, own.config_file, own.multicast_scouting) == (
        "router", (SEED_EP,), ("tcp/10.0.0.2:7447",), str(conf.resolve()), True)
    for child in plan.children:
        tail = child.argv[child.argv.index("--clock"):]
        assert tail[:8] == ("--clock", "realtime", "-m", "client", "-e", SEED_EP, "--zenoh-config",
                            str(conf.resolve())), child.argv
        assert "--multicast-scouting" in tail


def test_a_tls_seed_makes_the_peers_listen_on_tls_too(tmp_path):
    plan = _plan(tmp_path, topology=TopologyOptions(listen="tls/127.0.0.1:7448"))
    assert plan.seed_endpoint == "tls/127.0.0.1:7448"
    argv = plan.child("agent-0").argv
    assert argv[argv.index("-l") + 1] == "tls/127.0.0.1:0"


def test_external_runs_spawn_nothing_and_join_the_network_they_are_given(tmp_path):
    plan = _plan(tmp_path, topology=TopologyOptions(external=True, connect=("tcp/10.0.0.2:7447",)))
    assert not plan.spawn and plan.seed_endpoint == "tcp/10.0.0.2:7447"
    assert plan.coordinator_zenoh.mode == "peer" and plan.coordinator_zenoh.listen == ()
    assert plan.coordinator_zenoh.connect == ("tcp/10.0.0.2:7447",)
    listening = _plan(tmp_path, topology=TopologyOptions(external=True, listen="tcp/0.0.0.0:7447"))
    assert listening.coordinator_zenoh.listen == ("tcp/0.0.0.0:7447",)


def test_agents_per_process_makes_hosted_blocks_and_a_sequence_mixes_them_with_single_agents(tmp_path):
    plan = _plan(tmp_path, sc=_sc(7), topology=TopologyOptions(agents_per_process=3))
    assert [c.name for c in plan.children] == ["world", "agents-0-2", "agents-3-5", "agents-6-6"]
    argv = plan.child("agents-3-5").argv
    assert argv[argv.index("agent") + 1:argv.index("agent") + 3] == ("--ids", "3-5")
    assert plan.hosted_by == {0: "agents-0-2", 1: "agents-0-2", 2: "agents-0-2", 3: "agents-3-5", 4: "agents-3-5",
                              5: "agents-3-5", 6: "agents-6-6"}
    mix = _plan(tmp_path, topology=TopologyOptions(agents_per_process=(4, 1, 1)))
    assert [(c.name, c.role, list(c.ids)) for c in mix.children[1:]] == [
        ("agents-0-3", "agents", [0, 1, 2, 3]), ("agent-4", "agent", [4]), ("agent-5", "agent", [5])]
    assert agent_blocks(4, 1) == [(range(k, k + 1), False) for k in range(4)]


def test_the_run_directory_layout_and_the_default_out_dir(tmp_path):
    plan = _plan(tmp_path)
    layout = plan.layout
    root = tmp_path / "run"
    assert (layout.root, layout.logs, layout.scenario, layout.run_json, layout.checkpoint, layout.trajectory,
            layout.summary, layout.recording) == (
        root, root / "logs", root / "scenario.toml", root / "run.json", root / "world.ckpt.npz",
        root / "trajectory.npz", root / "summary.json", root / "recording.rrd")
    assert _plan(tmp_path, out_dir=None).layout.root == Path("runs") / "plan-test"
    generated = _plan(tmp_path, run_id=None, out_dir=None)
    assert generated.run_id.startswith("lic-se2-ring-") and generated.layout.root == Path("runs") / generated.run_id


def test_a_secret_is_made_when_the_environment_has_none_and_an_empty_one_turns_authentication_off(tmp_path):
    made = _plan(tmp_path, environ={})
    assert len(bytes.fromhex(made.secret_hex)) == 32 and made.env[SECRET_ENV] == made.secret_hex
    off = _plan(tmp_path, environ={SECRET_ENV: ""})
    assert off.secret is None and off.env[SECRET_ENV] == ""


def test_a_memory_plan_has_the_same_children_without_command_lines_or_files(tmp_path):
    plan = plan_run(_sc(), network="memory", run_id="mem", environ=ENV, recording=RecordingOptions(record=False),
                    topology=TopologyOptions(agents_per_process=(2, 1, 3)))
    assert plan.layout is None and plan.coordinator_zenoh is None and plan.seed_endpoint is None
    assert plan.network_text == "memory"
    assert [(c.name, c.argv, c.log) for c in plan.children] == [
        ("world", (), None), ("agents-0-1", (), None), ("agent-2", (), None), ("agents-3-5", (), None)]
    with pytest.raises(ValueError, match=r"^recording: give the run an out_dir"):
        plan_run(_sc(), network="memory", environ=ENV)
    assert plan_run(_sc(), network="memory", environ=ENV, out_dir=tmp_path / "m").layout.root == tmp_path / "m"


def test_children_get_one_blas_thread_unless_the_environment_sets_a_count(tmp_path):
    assert _plan(tmp_path).env["OPENBLAS_NUM_THREADS"] == "1"
    for var in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"):  # a count the user chose: theirs
        env = _plan(tmp_path, environ={**ENV, var: "4"}).env
        assert env[var] == "4" and {v for v in env if v.endswith("_NUM_THREADS")} == {var}
