"""In-process runs (coordinator.run_in_process): the world, the agents and the coordinator of `swarm run`, the same
nodes, plan, supervisor, fault desk, collector and report, as threads on one MemoryNetwork. Lockstep equals the
reference swarm exactly as the real-process runs do (tests/test_runtime.py, test_hosted.py), in a fraction of their
time; live faults and crashes go through the fault desk and the launcher."""

from __future__ import annotations

import json
import math
import re
import time

import msgspec
import numpy as np
import pytest

from coordinator import RunResult, ThreadLauncher, run_in_process
from sim_world import run_reference
from swarm.scenario import EventSpec, Scenario
from tests import _runs as R
from tests import _support as S
from tests._support import CHANNELS, LAW_SCENARIOS, LINK_EVENTS, with_raw
from topology import build_schedule

SEED = 20261219
print(f"test_in_process seed {SEED}")


def equals_reference(sc: Scenario, result: RunResult):
    """tests/_support.py's assert_equals_reference on the run's own trajectory and summary."""
    return S.assert_equals_reference(sc, result.trajectory, result.summary)


@pytest.mark.parametrize("graph", ["ring", "switch"])
@pytest.mark.parametrize("law", sorted(LAW_SCENARIOS))
def test_in_process_lockstep_equals_reference(law, graph):
    sc = R.scenario(LAW_SCENARIOS[law], graph=graph, n_agents=6, duration_s=1.0, seed=SEED)
    _, summary = equals_reference(sc, S.run_memory(sc))
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    assert set(summary["exit_codes"]) == {"world", *(f"agent-{k}" for k in range(6))}
    links = summary["links"]
    assert links and all(link["dropped_zenoh"] == 0 and link["received"] == link["sent"] for link in links)
    assert summary["counters_missing"] == [] and summary["zenoh_topology"] == "memory"


@pytest.mark.parametrize("channel", sorted(CHANNELS))
@pytest.mark.parametrize("law", ["tc_general", "se2_steering", "lic"])
def test_in_process_lockstep_equals_reference_under_loss_delay_and_faults(law, channel):
    """Seeded loss, delay, Markov links and scripted fail / partition / kill events: the same decisions as the
    reference, and they really drop states."""
    sc = with_raw(R.scenario(LAW_SCENARIOS[law], graph="switch", n_agents=6, duration_s=1.0, seed=SEED),
                  CHANNELS[channel])
    tr, summary = equals_reference(sc, S.run_memory(sc))
    assert sum(link["dropped_channel"] for link in summary["links"]) > 0 and tr.adjacency.sum() > 0
    if any(e.action == "kill" for e in sc.events):  # a scripted kill is the run's, not a failure of a child
        assert not tr.alive[-1, 4] and summary["exit_codes"]["agent-4"] == 0


def test_in_process_lockstep_equals_reference_on_a_range_graph():
    sc = R.scenario("se2-steering-switch", graph="range", n_agents=6, duration_s=1.0, seed=SEED)
    tr, summary = equals_reference(sc, S.run_memory(sc))
    r = sc.lie_group().translation(tr.g)
    far = np.linalg.norm(r[:, :, None] - r[:, None, :], axis=-1) >= sc.graph.radius_m  # [t, k, j]
    counted = {(link["src"], link["dst"]): link["channel"].get("not used: out of range", 0)
               for link in summary["links"]}
    assert counted == {(j, k): int(far[:, k, j].sum()) for j in range(6) for k in range(6) if j != k}
    assert 0 < sum(counted.values()) < len(counted) * sc.n_steps  # some links in range, some not
    np.testing.assert_array_equal(tr.adjacency, ~far & ~np.eye(6, dtype=bool))


@pytest.mark.parametrize("per_process", [1, 3])
def test_in_process_lockstep_equals_reference_with_scripted_link_events(per_process):
    sc = with_raw(R.scenario(LAW_SCENARIOS["se2_steering"], graph="switch", n_agents=6, duration_s=1.0, seed=SEED),
               {"events": LINK_EVENTS})
    tr, summary = equals_reference(sc, S.run_memory(sc, agents_per_process=per_process))
    plain = run_reference(msgspec.structs.replace(sc, events=[]))
    changed = np.flatnonzero((tr.adjacency != plain.adjacency).any(axis=(1, 2)))
    assert len(changed) > 10 and changed.min() >= math.ceil(LINK_EVENTS[0]["t_s"] / sc.dt_s - 1e-9)
    by_link = {(lk["src"], lk["dst"]): lk["channel"] for lk in summary["links"]}
    assert by_link[(1, 2)].get("dropped: loss", 0) > 0 and by_link[(0, 1)].get("dropped: loss", 0) > 0
    assert by_link[(3, 4)].get("dropped: loss", 0) == 0


def _recorded() -> dict:
    from coordinator import RecordingOptions

    return {"recording": RecordingOptions(ghost=False)}


@pytest.mark.parametrize("law", sorted(LAW_SCENARIOS))
def test_in_process_hosted_blocks_equal_reference(law, tmp_path):
    # blocks 0-3 and 4-5: links inside a block are handed over in the host, links across go over the bus
    sc = R.scenario(LAW_SCENARIOS[law], graph="switch", n_agents=6, duration_s=1.0, seed=SEED)
    out = tmp_path / "run"
    _, summary = equals_reference(sc, S.run_memory(sc, agents_per_process=4, out_dir=out, **_recorded()))
    assert set(summary["exit_codes"]) == {"world", "agents-0-3", "agents-4-5"}
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    # each hosted agent reports as itself: every link of the schedule's union, its own counters
    links = summary["links"]
    assert {(lk["src"], lk["dst"]) for lk in links} == {(int(j), int(k)) for j, k in build_schedule(sc).union()}
    assert all(link["dropped_zenoh"] == 0 and link["received"] == link["sent"] for link in links)
    assert summary["counters_missing"] == []
    assert all(summary["counters"][f"agent/{k}"]["states sent"] == sc.n_steps for k in range(6))
    # the hosts report every in-link's latency to the recorder (links inside a block too): perfect links, no delay
    latency = R.rrd_link_latency(out / "recording.rrd")
    assert set(latency) == {(link["src"], link["dst"]) for link in links}
    assert all(np.isfinite(v).all() and (v >= 0).all() for v in latency.values())


@pytest.mark.parametrize("channel", sorted(CHANNELS))
def test_in_process_hosted_blocks_equal_reference_under_loss_delay_and_faults(channel, tmp_path):
    """Every link keeps its own seeded channel model inside a host: the same decisions as the reference."""
    sc = with_raw(R.scenario(LAW_SCENARIOS["se2_steering"], graph="switch", n_agents=6, duration_s=1.0, seed=SEED),
                  CHANNELS[channel])
    out = tmp_path / "run"
    tr, summary = equals_reference(sc, S.run_memory(sc, agents_per_process=3, out_dir=out, **_recorded()))
    assert sum(link["dropped_channel"] for link in summary["links"]) > 0 and tr.adjacency.sum() > 0
    # per-link latency as the hosts saw it, the channel model's delay included: never below the least delay the
    # model draws (uniform: delay − jitter), on every link that passed anything on
    latency = R.rrd_link_latency(out / "recording.rrd")
    union = {(int(j), int(k)) for j, k in build_schedule(sc).union()}
    assert latency and set(latency) <= union
    ch = sc.channel
    floor_ms = ch.delay_ms - ch.jitter_ms if ch.delay_dist == "uniform" else 0.0
    print(f"{channel}: link latency {min(v.min() for v in latency.values()):.1f}..."
          f"{max(v.max() for v in latency.values()):.1f} ms, floor {floor_ms:g} ms")
    assert all((v >= floor_ms).all() for v in latency.values())


@pytest.mark.parametrize("law", ["tc_general", "se2_steering", "lic_underactuated"])
def test_in_process_hosted_and_separate_agents_mix(law):
    """A block of four and agents 4 and 5 on their own (test_hosted.py asks for this mix with --external and
    hand-started processes): the run equals the reference."""
    sc = R.scenario(LAW_SCENARIOS[law], graph="switch", n_agents=6, duration_s=1.0, seed=SEED)
    _, summary = equals_reference(sc, S.run_memory(sc, agents_per_process=(4, 1, 1)))
    assert set(summary["exit_codes"]) == {"world", "agents-0-3", "agent-4", "agent-5"}
    assert summary["counters_missing"] == []
    assert all(summary["counters"][f"agent/{k}"]["states sent"] == sc.n_steps for k in range(6))


def test_in_process_switching_digraph_coordinates_as_the_reference_does():
    """The built-in lic-so3-switch, 1,800 lockstep ticks: no delivered snapshot is rooted, the deliveries are
    uniformly connected, the swarm coordinates, equal to the reference all along (test_runtime's real-process twin
    took two hosted blocks of three; here also)."""
    sc = R.scenario("lic-so3-switch", duration_s=18.0)
    result = S.run_memory(sc, agents_per_process=3)
    assert result.exit_code == 0
    _, summary = equals_reference(sc, result)
    uc, conv = summary["uniform_connectivity"], summary["convergence"]
    print(f"{uc['verdict']}; coordinated from t = {conv['t_coordinated_s']} s")
    assert uc["snapshots"]["rooted"] == 0 and not uc["snapshots"]["any_rooted"]
    assert uc["uniformly_connected"] and uc["common_roots"] == list(range(sc.n_agents))
    assert conv["coordinated"] and conv["t_coordinated_s"] < sc.duration_s - 1.0


def test_in_process_run_writes_the_run_directory_when_given_one(tmp_path):
    sc = R.scenario("lic-se2-ring", n_agents=3, duration_s=0.5, seed=SEED)
    result = S.run_memory(sc, out_dir=tmp_path / "run", run_id="in-process-files")
    tr, summary = R.load(tmp_path / "run")
    np.testing.assert_array_equal(tr.g, result.trajectory.g)
    assert summary == json.loads(json.dumps(result.summary, default=float))
    assert summary["recording"] is None and (tmp_path / "run" / "scenario.toml").exists()
    assert not (tmp_path / "run" / "run.json").exists()  # nobody reaches a memory bus from outside the process


def test_in_process_run_without_an_out_dir_writes_nothing_and_refuses_to_record(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = R.scenario("lic-se2-ring", n_agents=3, duration_s=0.3, seed=SEED)
    result = S.run_memory(sc, quiet=True)
    assert result.out_dir is None and list(tmp_path.iterdir()) == []
    from coordinator import RecordingOptions

    with pytest.raises(ValueError, match=r"^recording: give the run an out_dir"):
        run_in_process(sc, recording=RecordingOptions())


def test_in_process_run_imports_neither_zenoh_nor_rerun():
    assert S.foreign_modules_after([
        "from coordinator import run_in_process",
        "from swarm.scenario import load_scenario",
        "sc = load_scenario('lic-se2-ring', n_agents=3, duration_s=0.2)",
        "r = run_in_process(sc, clock='lockstep', quiet=True)",
        "assert r.summary['ticks'] == sc.n_steps and r.summary['failure'] is None, r.summary",
    ]) == []


# -- a run reached from outside: live faults, crashes ------------------------------------------------------------


def test_a_live_fault_through_the_fault_desk_applies_from_the_next_tick(live):
    """`swarm fail 0-1 --for 0.2s`, sent to the fault desk mid-run: acknowledged, recorded, applied by the receiving
    agent from the tick after the one it was computing, and the run from then on is the reference run with the same
    fault scripted at that tick (auto-heal included)."""
    sc = R.scenario("lic-se2-ring", n_agents=6, duration_s=3.0, seed=SEED)
    run = live(sc, "live-fault")
    run.wait_ticks(40)
    ack = run.ask(S.fault("fail", edge=(0, 1), for_s=0.2))
    assert re.fullmatch(r"ok: fail 0→1 for 0\.2 s \(t = \d+\.\d\d s\)", ack), ack
    assert run.ask(S.fault("fail", edge=(0, 9))).startswith("error: rejected (agent id")
    assert run.ask(S.fault("fail", edge=(0, 1)), secret=b"x" * 32).startswith("error: rejected (")
    result = run.join()
    summary = result.summary
    t = S.applied_from(summary, "agent/1", "link 0→1 failed for 0.2 s")
    asked = next(e for e in summary["events"] if e["source"] == "coordinator" and e["kind"] == "fault")
    print(f"fail 0→1 asked at t = {asked['t_s']} s, applied by agent 1 from tick {t}")
    assert asked["text"] == "fail 0→1 for 0.2 s" and asked["t_s"] is not None
    # The agent saw the fault after the world had published tick 39, so it applies it from tick 40 or later. The
    # coordinator's stamp is the newest tick its collector held, which trails or leads the agents by a thread's
    # scheduling: it bounds nothing. That the agent applies it whole from one tick on, auto-heal included, is what
    # the scripted reference below pins down.
    assert t >= 40, t
    a = result.trajectory.adjacency
    n_for = round(0.2 / sc.dt_s)
    assert a[t - 1, 1, 0] == 1 and a[t:t + n_for, 1, 0].sum() == 0 and a[t + n_for, 1, 0] == 1
    scripted = msgspec.structs.replace(sc, events=[EventSpec(t_s=t * sc.dt_s, action="fail", edge=(0, 1),
                                                             for_s=0.2)])
    equals_reference(scripted, result)


def test_a_crash_is_survived_and_is_an_event_of_the_run_not_its_failure(live):
    """The launcher's kill of agent 2 (its bus closed under it: tokens gone, nothing more sent, as a SIGKILL does):
    the world and the others see it go and run to the end; its exit code is a kill's, and the run does not fail."""
    sc = R.scenario("tc-biinvariant-so3-ring", graph="complete", n_agents=5, duration_s=3.0, seed=SEED)
    run = live(sc, "live-crash")
    run.wait_ticks(50)
    run.launcher.kill("agent-2")
    result = run.join()
    tr, summary = result.trajectory, result.summary
    assert result.exit_code in (0, 1), summary["failure"]
    assert summary["ticks"] == sc.n_steps and summary["failure"] is None
    assert summary["exit_codes"]["agent-2"] == -9 and all(
        c == 0 for name, c in summary["exit_codes"].items() if name != "agent-2"), summary["exit_codes"]
    lost = [e for e in summary["events"] if e["kind"] == "lost" and e["source"] == "agent/2"]
    assert len(lost) == 1, summary["events"]
    t_lost = round(lost[0]["t_s"] / sc.dt_s)
    assert 49 <= t_lost < sc.n_steps  # the 50th tick heard is tick 49
    assert not tr.alive[-1, 2] and tr.alive[-1].sum() == 4
    late = tr.g[-20:]
    assert np.allclose(late[:, 2], late[0, 2]) and not np.allclose(late[:, 0], late[0, 0])
    assert tr.adjacency[t_lost + 2:, :, 2].sum() == 0  # nobody used its state after it was gone
    assert summary["counters_missing"] == []  # a crashed agent is not expected to report
    # the rest still coordinate, over a delivered graph uniformly connected among the survivors
    assert summary["convergence"]["coordinated"], summary["convergence"]
    uc = summary["uniform_connectivity"]
    assert uc["uniformly_connected"] and uc["agents"] == [0, 1, 3, 4]


def test_kill_through_the_fault_desk_of_a_separate_and_of_a_hosted_agent(live):
    """`swarm kill K`: a separate agent is killed by the launcher, an agent of a hosted block is dropped by its host;
    both are recorded, acknowledged, and the run goes on; an agent not running is an error."""
    sc = R.scenario("tc-biinvariant-so3-ring", graph="complete", n_agents=6, duration_s=3.0, seed=SEED)
    run = live(sc, "live-kill", agents_per_process=(4, 1, 1))
    run.wait_ticks(40)
    assert run.ask(S.fault("kill", agent=5)).startswith("ok: kill agent 5 (t = ")
    assert run.ask(S.fault("kill", agent=1)).startswith("ok: kill agent 1 (t = ")
    assert run.ask(S.fault("kill", agent=5)) == "error: agent 5 is not running here"
    # the host's one agent token becomes the runs of its agents still there
    with run.bus.watch(run.keys.alive_all("agent")) as w:
        w.wait_alive([run.keys.alive("agent", "0-0"), run.keys.alive("agent", "2-3")], timeout=10.0)
        w.wait_gone([run.keys.alive("agent", "0-3")], timeout=10.0)
    result = run.join()
    tr, summary = result.trajectory, result.summary
    assert result.exit_code in (0, 1) and summary["ticks"] == sc.n_steps, summary["failure"]
    assert summary["exit_codes"] == {"world": 0, "agents-0-3": 0, "agent-4": 0, "agent-5": -9}
    assert not tr.alive[-1, 5] and not tr.alive[-1, 1] and tr.alive[-1].sum() == 4
    desk = [e["text"] for e in summary["events"] if e["source"] == "coordinator" and e["kind"] == "fault"]
    assert desk == ["kill agent 5", "kill agent 1"]
    # the host drops agent 1 at a tick, as if its robot had died; no token names it any more
    left = [e["text"] for e in summary["events"] if e["source"] == "agent/1" and e["kind"] == "left"]
    assert len(left) == 1 and left[0].startswith("killed (swarm kill) at tick "), summary["events"]
    lost = {e["source"] for e in summary["events"] if e["kind"] == "lost"}
    assert lost == {"agent/1", "agent/5"}
    # the host's one counters event carries its agents' own reports, filed under each agent
    assert summary["counters_missing"] == [] and "per_agent" not in summary["counters"]["host/0-3"]
    assert all(summary["counters"][f"agent/{k}"]["states sent"] > 0 for k in (0, 2, 3))


def test_a_hosted_block_that_dies_is_lost_as_its_agents_in_one_event(live, tmp_path):
    """A host is one agent token (alive/agent/0-3), not one per agent: when its process dies (the launcher's kill:
    its bus closed under it) the world stops integrating its four agents, the survivors stop waiting for their
    states (a lockstep tick would stall otherwise), and the collector and the recorder say so once for the block."""
    from coordinator import RecordingOptions
    from swarm.wire import Keys

    sc = R.scenario("tc-biinvariant-so3-ring", graph="complete", n_agents=6, duration_s=3.0, seed=SEED)
    run = live(sc, "live-host-crash", agents_per_process=(4, 1, 1), out_dir=tmp_path / "run",
               recording=RecordingOptions(ghost=False))
    run.wait_ticks(40)
    keys = Keys("live-host-crash")
    with run.bus.watch(keys.alive_all("agent")) as w:
        w.wait_alive([keys.alive("agent", "0-3"), keys.alive("agent", 4), keys.alive("agent", 5)], timeout=10.0)
        assert w.alive() == {keys.alive("agent", "0-3"), keys.alive("agent", 4), keys.alive("agent", 5)}
    run.launcher.kill("agents-0-3")
    result = run.join()
    tr, summary = result.trajectory, result.summary
    # the survivors run to the end; a host process killed by a signal is a process that failed (exit 3), as before
    assert summary["ticks"] == sc.n_steps and summary["exit_codes"]["agents-0-3"] == -9
    assert result.exit_code == 3 and all(c == 0 for name, c in summary["exit_codes"].items() if name != "agents-0-3")
    lost = [e for e in summary["events"] if e["kind"] == "lost"]
    assert [(e["source"], e["text"]) for e in lost] == [
        ("agents 0–3", "liveliness token gone (process died or disconnected)")], summary["events"]
    assert not tr.alive[-1, :4].any() and tr.alive[-1, 4:].all()
    assert np.allclose(tr.g[-20:, :4], tr.g[-20, :4])  # the world no longer moves them
    # nobody used their states after the world took them out (the collector's stamp of the event trails the
    # agents by its own scheduling; the world's record is the run's)
    t_dead = int(np.argmin(tr.alive[:, 0]))
    assert t_dead > 0 and not tr.alive[t_dead:, :4].any()
    assert tr.adjacency[t_dead + 1:, :, :4].sum() == 0
    assert summary["counters"]["world"]["agents lost"] == 4
    said = [text for _, _, text in R.rrd_events(tmp_path / "run" / "recording.rrd") if "lost" in text]
    assert said == ["agents 0–3 lost: liveliness token gone (process died or disconnected)"], said


def test_a_lockstep_run_whose_world_dies_fails_at_once_naming_it(live, capsys):
    """A lockstep tick barrier cannot be resumed: the run fails at once, naming the world, and is not restarted."""
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=30.0, seed=SEED)
    # the agents' own pose timeout (2 × stall) must not be what ends the run: the coordinator names the world first
    sc = msgspec.structs.replace(sc, runtime=msgspec.structs.replace(sc.runtime, stall_timeout_s=5.0))
    run = live(sc, "live-world-lockstep")
    run.wait_ticks(30)
    t0 = time.monotonic()
    run.launcher.kill("world")
    result = run.join()
    print(f"lockstep run ended {time.monotonic() - t0:.2f} s after the world's crash")
    assert result.exit_code == 3
    assert re.fullmatch(r"the world (exited with code -9|process is gone)", result.summary["failure"])
    assert result.summary["ticks"] < sc.n_steps
    said = capsys.readouterr().out
    assert "FAILED: the world" in said and "restart" not in said, said


def test_a_realtime_world_that_dies_is_restarted_from_its_checkpoint(live, tmp_path):
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=4.0, seed=SEED)
    run = live(sc, "live-world-realtime", clock="realtime", out_dir=tmp_path / "run")
    run.wait_ticks(100)  # the world writes its checkpoint every 0.2 s
    run.launcher.kill("world")
    result = run.join()
    summary = result.summary
    assert result.exit_code in (0, 1), summary["failure"]
    assert summary["ticks"] == sc.n_steps and summary["exit_codes"]["world"] == 0
    restarts = [e["text"] for e in summary["events"] if e["kind"] == "restart"]
    resumed = [e["text"] for e in summary["events"] if e["source"] == "world" and e["kind"] == "resumed"]
    assert restarts == ["world restarted from its checkpoint (1)"] and len(resumed) == 1, summary["events"]
    assert np.isfinite(result.trajectory.g).all()


def test_the_world_is_lost_before_its_token_reads_gone():
    """The supervisor reads the world's token as gone, then clears `world_lost` and restarts the world: a
    `world_lost` set after that read would have it kill and restart the new world too (seen as a second restart)."""
    from coordinator._collector import Collector
    from swarm.bus import MemoryNetwork
    from swarm.node import Node

    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=1.0, seed=SEED)
    with Node(sc, role="coordinator", index=0, run_id="lost-order", bus=MemoryNetwork().open(), secret=None) as node:
        col = Collector(node, sc, echo=lambda _line: None, realtime=True)
        seen = []
        record = col.record
        col.record = lambda *a, **kw: (seen.append((col.world_alive, col.world_lost.is_set())), record(*a, **kw))
        key = node.keys.alive("world")
        col.on_liveliness(key, True)
        col.on_liveliness(key, False)
        assert seen == [(False, True)] and [e["kind"] for e in col.events] == ["lost"]
        col.close()


def test_a_scripted_link_event_on_a_link_the_graph_lacks_is_refused_before_anything_runs():
    from swarm.scenario import GraphSpec, ScenarioError

    sc = msgspec.structs.replace(R.scenario("lic-se2-ring", n_agents=4), graph=GraphSpec(kind="ring"),
                                 events=[EventSpec(t_s=0.1, action="link", edge=(0, 2), loss=0.5)])
    with pytest.raises(ScenarioError, match=r"is not a link of the graph"):
        build_schedule(sc)
    launcher = ThreadLauncher()
    with pytest.raises(ScenarioError, match=r"is not a link of the graph"):
        run_in_process(sc, launcher=launcher)
    assert launcher.names() == []


# -- hostile input on every key ----------------------------------------------------------------------------------


def _put_hostile(run: S.Live, targets: list[str], messages: list, raw: list[bytes], *, rounds: int) -> None:
    """Each round: every raw payload unsigned (a process without the run secret), every message signed with the
    run secret (a participant with the secret but buggy output), on every target key."""
    from swarm.wire import Channel, States

    signer = Channel(States, secret=bytes.fromhex(S.LIVE_SECRET))
    for _ in range(rounds):
        for key in targets:
            for payload in raw:
                run.bus.put(key, payload)
            for m in messages:
                run.bus.put(key, signer.encode(m, key=key))


def test_garbage_and_nan_on_every_key_change_nothing_and_are_counted(live):
    """Unsigned garbage and signed, malformed states, commands and poses (NaN, a counter beyond the run, a foreign
    schema version) on a single agent's keys, the world's tick, the control and the events keys, mid-run: the
    lockstep run is still the reference, and every node that heard them counted each under its reason."""
    from swarm.wire import CmdRows, PoseRows, StateRows

    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=6.0, seed=SEED)
    run = live(sc, "hostile-single")
    keys, nan, enc, one = run.keys, float("nan"), msgspec.msgpack.encode, np.array([1])
    messages = [StateRows(5, 0.0, 0, one, np.array([10**6]), np.full((1, 3, 3), nan), np.full((1, 3), nan),
                          np.zeros((1, 3))).to_msg(),
                CmdRows(5, 10**6, one, np.array([[nan, 0.0, 0.0]]), np.zeros(1, int), np.zeros(0, int)).to_msg(),
                PoseRows(5, nan, one, np.ones((1, 3, 3))).to_msg(),
                msgspec.structs.replace(StateRows(5, 0.0, 0, one, one, np.zeros((1, 3, 3)), np.zeros((1, 3)),
                                                  np.zeros((1, 3))).to_msg(), v=99)]
    raw = [b"", b"\x00\xff garbage", b"\x93\x01\x02", enc([1, 2, 3])] + [enc(m) for m in messages]
    targets = [keys.poses("1-1"), keys.states("1-1"), keys.cmds("1-1"), keys.world_tick, keys.control("run"),
               keys.events]
    run.wait_ticks(20)
    _put_hostile(run, targets, messages, raw, rounds=5)
    assert run.ticks < sc.n_steps, "the run ended before the hostile input was all sent"
    result = run.join()
    _, summary = equals_reference(sc, result)
    assert set(summary["exit_codes"].values()) == {0} and summary["convergence"]["coordinated"]
    rejected = summary["rejected"]
    for who in ("world", "agent/1", "agent/2", "coordinator"):
        assert who in rejected and sum(rejected[who].values()) > 0, (who, rejected)
        assert any("bad signature" in k for k in rejected[who]), rejected[who]
    assert any("non-finite" in k for k in rejected["agent/2"]), rejected["agent/2"]
    # fully actuated: C is all of the algebra (a command outside C: test_runtime's SIGTERM / ctrl-c test)
    assert rejected["world"].get(f"{keys.cmds('1-1')} [xi non-finite]") == 5, rejected["world"]  # one per round


def test_garbage_and_forged_batches_on_hosted_keys_change_nothing_and_are_counted(live):
    """Unsigned and malformed batches (NaN, another block's agents, wrong lengths, a neighbour id outside the run,
    invalid rotations) on every hosted key of a lockstep run: the run still equals the reference, and every node
    that heard them counted them."""
    from swarm.wire import CmdRows, PoseRows, StateRows

    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=3.0, seed=SEED)
    run = live(sc, "hostile-hosted", agents_per_process=2)
    keys = run.keys
    nan, eye2, z = float("nan"), np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3))
    bad = [StateRows(5, 0.0, 0, np.array([0, 1]), np.array([9, 9]), np.full((2, 3, 3), nan), z, z).to_msg(),
           StateRows(5, 0.0, 0, np.array([2, 3]), np.array([9, 9]), eye2, z, z).to_msg(),  # another block's agents
           CmdRows(5, 5, np.array([0, 1]), np.zeros((1, 5)), np.zeros(2, int), np.zeros(0, int)).to_msg(),
           CmdRows(5, 5, np.array([0]), np.zeros((1, 3)), np.array([1]), np.array([7])).to_msg(),
           PoseRows(5, 0.0, np.array([0, 1]), np.full((2, 3, 3), 2.0)).to_msg()]
    raw = [b"", b"\x00\xff garbage", msgspec.msgpack.encode([1, 2, 3])] + [msgspec.msgpack.encode(m) for m in bad]
    targets = [keys.states("0-1"), keys.cmds("0-1"), keys.poses("0-1"), keys.poses("2-3")]
    run.wait_ticks(20)
    _put_hostile(run, targets, bad, raw, rounds=3)
    assert run.ticks < sc.n_steps, "the run ended before the hostile input was all sent"
    _, summary = equals_reference(sc, run.join())
    rejected = summary["rejected"]
    for who in ("world", "host/0-1", "host/2-3", "coordinator"):
        assert who in rejected and any("bad signature" in k for k in rejected[who]), (who, rejected)
    assert any("outside the key's block" in k for k in rejected["coordinator"]), rejected["coordinator"]
    assert any("non-finite" in k for k in rejected["host/2-3"]), rejected["host/2-3"]


@pytest.mark.realtime
def test_realtime_agents_wait_for_and_use_their_neighbours_states_of_the_same_tick():
    """Realtime, each agent having sent its tick-t state waits (bounded: runtime.same_tick_wait_periods of the
    period) for every in-neighbour's tick-t state before it steps: counted per agent in summary.json. With the wait
    off, no agent waits and nothing is counted."""
    sc = R.scenario("lic-se2-ring", n_agents=4, duration_s=1.0, seed=SEED)
    counts = {}
    for periods in (0.5, 0.0):
        run = msgspec.structs.replace(sc, runtime=msgspec.structs.replace(sc.runtime, same_tick_wait_periods=periods))
        result = run_in_process(run, clock="realtime", launcher=ThreadLauncher())
        assert result.exit_code in (0, 1), result.summary.get("failure")
        counts[periods] = {k: result.summary["counters"][f"agent/{k}"] for k in range(sc.n_agents)}
    for k, c in counts[0.5].items():
        same, late = c.get("ticks with every neighbour's state of the tick", 0), c.get("same-tick waits timed out", 0)
        assert same > 0, (k, c)
        # every step waited and says how the wait ended (commands put, not counting those a fresher one superseded)
        assert same + late >= c["commands sent"] > 0, (k, c)
    for c in counts[0.0].values():
        assert "ticks with every neighbour's state of the tick" not in c and "same-tick waits timed out" not in c


@pytest.mark.parametrize("name", ["tc-general-se2-ring", "lic-se2-ring", "formation-so3-polygon-ring",
                                  "splay-se2-pattern-ring"])
def test_in_process_lockstep_equals_reference_with_delay_compensation(name):
    """A constant 150 ms on every link, compensated: the agents predict each delayed neighbour's whole state
    (topology.neighbour_states: the auxiliaries led along the rate of the two newest states the link passed, the
    pose along the prediction velocity and a formation's pull) exactly as the reference does."""
    sc = R.scenario(name, duration_s=1.0, seed=SEED)
    sc = with_raw(sc, {"channel": {"delay_ms": 150.0, "delay_dist": "constant", "compensate_delay": True}})
    tr, _ = equals_reference(sc, S.run_memory(sc))
    first = math.ceil(0.15 / sc.dt_s - 1e-9)
    assert tr.adjacency[:first].sum() == 0 and tr.adjacency[first:].any(), f"the first states arrive at tick {first}"


@pytest.mark.parametrize("channel", [{"delay_ms": 1000.0, "delay_dist": "constant"},
                                     {"delay_ms": 1500.0, "jitter_ms": 300.0, "delay_dist": "uniform"}])
def test_in_process_lockstep_equals_reference_with_theorem_1_delay_weights(channel):
    """Theorem 1 compensated at delays where k·d·age exceeds its reach, so that each delayed edge is weighed by its
    age and its link's span (`Law.delay_weight`; with jitter the spans vary): the agents weigh exactly as the
    reference does."""
    sc = R.scenario("tc-general-se2-ring", duration_s=2.2, seed=SEED)
    sc = with_raw(sc, {"channel": channel | {"compensate_delay": True}})
    tr, _ = equals_reference(sc, S.run_memory(sc))
    assert tr.adjacency.any()
