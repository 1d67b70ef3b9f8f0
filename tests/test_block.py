"""The block controller (agent.BlockController) on its own: pure, no bus, no threads, clocks passed in. Blocks
exchanging states in memory reproduce the reference swarm; realtime freshness, out-of-order discard, live faults
from the next tick and the counters, each with injected clocks. And the world and agent nodes on an in-memory
bus (threads, no processes) reproduce the reference."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from agent import BlockController
from sim_world import run_reference, world_step
from swarm.scenario import ChannelSpec, Scenario, initial_state
from swarm.wire import SCHEMA_VERSION, Fault, StateRows
from tests import _runs as R
from tests._memory_run import blocks_of, run_in_memory
from tests._support import CHANNELS, LAW_SCENARIOS

SEED = 20261213
print(f"test_block seed {SEED}")


def _scenario(law: str, channel: str | None = None, **overrides) -> Scenario:
    sc = R.scenario(LAW_SCENARIOS[law], graph="switch", n_agents=6, duration_s=1.0, seed=SEED, **overrides)
    if channel is not None:
        sc = msgspec.convert(msgspec.to_builtins(sc) | CHANNELS[channel], Scenario)
    return sc


def _run_blocks(sc: Scenario, blocks: list[range]) -> dict:
    """A lockstep run of the blocks, each its own controller, states handed between them in memory (what the
    nodes send over the bus), the world stepped by the world node's own `world_step`."""
    ctrls = [BlockController(sc, ids, clock="lockstep") for ids in blocks]
    G, n = sc.lie_group(), sc.n_agents
    g, _ = initial_state(sc)
    T = sc.n_steps
    out = {"g": np.zeros((T, n, G.matrix_dim, G.matrix_dim)), "xi": np.zeros((T, n, G.dim)),
           "adjacency": np.zeros((T, n, n), dtype=np.uint8), "alive": np.ones((T, n), dtype=bool)}
    for t in range(T):
        sent, steps = [], []
        for c in ctrls:
            c.begin(t)
            agents = c.ids[c.active(c.ids)]
            rows = c.states_for(t, agents, g[agents], stamp_ns=t)
            c.receive(rows, now_ns=t, now_s=0.0, local=True)
            sent.append((c, rows))
        for c in ctrls:
            for other, rows in sent:
                if other is not c and len(rows.agents):
                    c.receive(rows, now_ns=t, now_s=0.0)
        for c, rows in sent:
            assert c.missing(t, rows.agents) == [], "a state handed over did not count as heard"
            if len(rows.agents):
                steps.append((rows.agents, c.step(t, rows.agents, rows.g)))
        xi = np.zeros((n, G.dim))
        alive = np.zeros(n, dtype=bool)
        for agents, step in steps:
            xi[agents], alive[agents] = step.xi, True
            out["adjacency"][t, step.used[:, 1], step.used[:, 0]] = 1
        out["g"][t], out["xi"][t], out["alive"][t] = g, xi, alive
        g = world_step(G, g, xi, alive, dt_s=sc.dt_s)
    return out


def _assert_equals_reference(sc: Scenario, got: dict) -> None:
    ref = run_reference(sc)
    for name in ("g", "xi"):
        err = np.abs(getattr(ref, name) - got[name]).max()
        assert err <= 1e-9, f"{name}: differs from the reference by {err:.3g}"
    np.testing.assert_array_equal(got["adjacency"], ref.adjacency)
    np.testing.assert_array_equal(got["alive"], ref.alive)


@pytest.mark.parametrize("channel", [None, *sorted(CHANNELS)])
@pytest.mark.parametrize("sizes", [[3, 3], [1, 4, 1], [1] * 6], ids=lambda s: "-".join(map(str, s)))
def test_blocks_exchanging_states_in_memory_equal_the_reference(sizes, channel):
    """Perfect and per-link paths, scripted faults and a kill included: however the swarm is cut into blocks."""
    sc = _scenario("se2_steering", channel)
    _assert_equals_reference(sc, _run_blocks(sc, blocks_of(sc.n_agents, sizes)))


@pytest.mark.parametrize("law", sorted(LAW_SCENARIOS))
def test_two_blocks_equal_the_reference_for_every_law(law):
    sc = _scenario(law)
    _assert_equals_reference(sc, _run_blocks(sc, blocks_of(sc.n_agents, [2, 4])))


def _ring3(**overrides) -> Scenario:
    """Agents 0, 1, 2 on a ring; realtime."""
    sc = R.scenario("tc-general-se3-ring", n_agents=3, duration_s=1.0, seed=SEED)
    return msgspec.structs.replace(sc, **overrides)


def _state_of(sc: Scenario, j: int, tick: int, seq: int, *, g=None, stamp_ns: int = 0) -> StateRows:
    G = sc.lie_group()
    g = initial_state(sc)[0][j] if g is None else g
    return StateRows(tick, tick * sc.dt_s, stamp_ns, np.array([j]), np.array([seq]), np.asarray(g)[None],
                     np.zeros((1, sc.build_law().aux_dim)), np.zeros((1, G.dim)))


def _own(c: BlockController, sc: Scenario, tick: int, now_ns: int) -> tuple[np.ndarray, np.ndarray]:
    g = initial_state(sc)[0][c.ids]
    c.begin(tick)
    c.receive(c.states_for(tick, c.ids, g, stamp_ns=now_ns), now_ns=now_ns, now_s=now_ns / 1e9, local=True)
    return c.ids, g


@pytest.mark.parametrize("per_link", [False, True], ids=["perfect", "per-link"])
def test_realtime_uses_a_neighbour_state_while_fresh_and_counts_it_too_old_after(per_link):
    """topology.is_fresh, with the clocks passed in: received within neighbour_timeout_s and no older in sim time."""
    sc = _ring3()
    if per_link:  # a scripted-free channel model that decides per message: the per-link path
        sc = msgspec.structs.replace(sc, channel=ChannelSpec(delay_ms=1e-6, delay_dist="constant"))
    c = BlockController(sc, range(1, 2), clock="realtime")
    assert c.perfect is not per_link
    timeout_ns = int(sc.runtime.neighbour_timeout_s * 1e9)
    t0 = 10**12
    c.receive(_state_of(sc, 0, 5, 5, stamp_ns=t0), now_ns=t0, now_s=t0 / 1e9)
    agents, g = _own(c, sc, 6, t0 + 1_000)
    step = c.step(6, agents, g, now_ns=t0 + 1_000, now_s=t0 / 1e9 + 1.0)
    assert step.used.tolist() == [[0, 1]]
    # heard long ago (wall clock): not used, counted
    agents, g = _own(c, sc, 7, t0 + timeout_ns + 10_000)
    step = c.step(7, agents, g, now_ns=t0 + timeout_ns + 10_000, now_s=t0 / 1e9 + 2.0)
    assert step.used.tolist() == [] and c.agent_counters[1]["neighbour states too old"] == 1
    # heard just now, but old in sim time (a stalled neighbour's backlog): not used either
    old_tick = 100 - int(sc.runtime.neighbour_timeout_s / sc.dt_s) - 1
    t1 = t0 + 3 * timeout_ns
    c.receive(_state_of(sc, 0, old_tick, 6, stamp_ns=t1), now_ns=t1, now_s=t1 / 1e9)
    agents, g = _own(c, sc, 100, t1)
    step = c.step(100, agents, g, now_ns=t1, now_s=t1 / 1e9 + 1.0)
    assert step.used.tolist() == [] and c.agent_counters[1]["neighbour states too old"] == 2
    report = c.agent_report(1)["links"]["0"]
    assert report["received"] == 2 and report["used"] == 1 and report["zenoh_dropped"] == 0


@pytest.mark.parametrize("per_link", [False, True], ids=["perfect", "per-link"])
def test_realtime_never_lets_an_older_state_replace_a_newer_one(per_link):
    """A state whose sequence number is not above the newest held is discarded and counted (dropped: out of
    order); the newer one stays in use. The per-link path judges at release, after the emulated delay: a message
    delayed past a later one is the older one."""
    sc = _ring3()
    if per_link:
        sc = msgspec.structs.replace(sc, channel=ChannelSpec(delay_ms=1e-6, delay_dist="constant"))
    c = BlockController(sc, range(1, 2), clock="realtime")
    G = sc.lie_group()
    newer = G.exp(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.3]))
    older = G.exp(np.array([-2.0, 0.0, 0.0, 0.0, 0.0, -0.3]))
    t0 = 10**12
    c.receive(_state_of(sc, 0, 5, 9, g=newer, stamp_ns=t0), now_ns=t0, now_s=1.0)
    if per_link:  # released first, then the older one arrives and is released after it
        agents, g = _own(c, sc, 6, t0)
        c.step(6, agents, g, now_ns=t0, now_s=2.0)
    c.receive(_state_of(sc, 0, 4, 8, g=older, stamp_ns=t0), now_ns=t0, now_s=2.0)
    agents, g = _own(c, sc, 7, t0 + 1_000)
    c.step(7, agents, g, now_ns=t0 + 1_000, now_s=3.0)
    assert c.link_channel_counts(0, 1).get("dropped: out of order") == 1, c.link_channel_counts(0, 1)
    # what k holds of 0 is the newer pose: the neighbourhood's λ is g_1⁻¹·newer
    k_pose = initial_state(sc)[0][1]
    held = c._g[0] if c.perfect else c._latest_link[(0, 1)][0][0]
    np.testing.assert_allclose(G.inverse(k_pose) @ held, G.inverse(k_pose) @ newer, atol=1e-12)


def test_a_live_fault_applies_from_the_tick_it_names_and_is_said_then():
    sc = msgspec.structs.replace(_ring3(), runtime=msgspec.structs.replace(_ring3().runtime, clock="lockstep"))
    c = BlockController(sc, range(0, 3), clock="lockstep")
    g0 = initial_state(sc)[0]

    def tick(t: int):
        events = c.begin(t)
        c.receive(c.states_for(t, c.ids, g0), now_ns=0, now_s=0.0, local=True)
        return events, {tuple(e) for e in c.step(t, c.ids, g0).used.tolist()}

    assert (0, 1) in tick(0)[1]
    # heard while tick 1 is being computed: it applies from tick 2, not to the tick in progress
    c.queue_fault(Fault(v=SCHEMA_VERSION, action="fail", edge=(0, 1)), from_tick=2)
    events, used = tick(1)
    assert events == [] and (0, 1) in used
    events, used = tick(2)
    assert events == [(1, "fault", "link 0→1 failed from tick 2")] and (0, 1) not in used and (1, 0) in used
    c.queue_fault(Fault(v=SCHEMA_VERSION, action="heal", edge=(0, 1)), from_tick=3)
    events, used = tick(3)
    assert events == [(1, "fault", "healed 0→1 from tick 3")] and (0, 1) in used
    # a `swarm kill` of an agent of the block: it leaves at the tick named, and the others go on without it
    c.queue_fault(Fault(v=SCHEMA_VERSION, action="kill", agent=2), from_tick=4)
    assert c.begin(4) == [(2, "left", "killed (swarm kill) at tick 4")]
    assert c.active(c.ids).tolist() == [True, True, False] and not c.all_gone
    # the per-link channel counts of the perfect path: link 0→1 was down at one tick of five
    assert c.link_channel_counts(0, 1) == {"arrived": 4, "delivered": 3, "used": 3, "dropped: link down": 1}


def test_counters_of_a_block_hearing_another():
    """received and zenoh_dropped per sender (a gap in its sequence numbers), used per link, and lockstep's wait:
    `missing` names the senders outside the block whose state of the tick has not come."""
    sc = _scenario("tc_general")
    a = BlockController(sc, range(0, 3), clock="lockstep")
    assert a.sources and set(a.sources) <= {3, 4, 5}
    g0 = initial_state(sc)[0]
    a.begin(0)
    a.receive(a.states_for(0, a.ids, g0[:3]), now_ns=0, now_s=0.0, local=True)
    assert a.missing(0, a.ids) == a.sources
    assert a.missing(0, a.ids, dead={a.sources[0]}) == a.sources[1:]
    j = a.sources[0]
    for tick, seq in ((0, 0), (1, 3)):  # seq 1 and 2 never came: lost on the way
        a.receive(_state_of(sc, j, tick, seq), now_ns=0, now_s=0.0)
    report = a.agent_report(next(k for k in a.ids.tolist() if j in a.in_neighbours[k]))["links"][str(j)]
    assert report["received"] == 2 and report["zenoh_dropped"] == 2


def test_world_and_agent_nodes_on_a_memory_bus_equal_the_reference(monkeypatch):
    """The world and the agent nodes themselves (their threads, locks and waits) on an in-memory bus, single
    agents and blocks mixed, a minimal coordinator starting and stopping them: lockstep ≡ reference."""
    monkeypatch.setenv("LIESWARM_SECRET", "ab" * 32)
    sc = _scenario("tc_general", "markov-links-scripted-faults")
    got = run_in_memory(sc, blocks=blocks_of(sc.n_agents, [3, 1, 2]))
    assert got["errors"] == [] and got["ticks"] == sc.n_steps, got.get("end")
    _assert_equals_reference(sc, got)
    counters = got["counters"]
    assert {"world", "host/0-2", "agent/3", "host/4-5"} <= set(counters)
    assert counters["agent/3"]["counters"]["states sent"] == sc.n_steps
    assert counters["agent/5"]["counters"]["commands sent"] == sc.n_steps


@pytest.mark.parametrize("name", ["formation-se2-line-switch", "splay-offsets"])
def test_a_rejoin_rebuilds_the_evolving_state_and_keeps_the_agents_own_constants(name):
    """A rejoining agent of a law whose state carries constants (a formation's offset h_k, a splay's phase offset):
    from a neighbour's state, the evolving columns are the neighbour's transported into k's frame and the constants
    stay k's own; with no neighbour heard, the evolving columns are initialised at k's pose, the constants kept.
    Either way the law then steps the agent without refusing its state."""
    if name == "splay-offsets":
        sc = R.scenario("splay-se2-switch", n_agents=3, duration_s=1.0, seed=SEED)
        sc = msgspec.convert(msgspec.to_builtins(sc) | {"splay": {"coupling": "offsets"}}, Scenario)
    else:
        sc = R.scenario(name, n_agents=3, duration_s=1.0, seed=SEED)
    law = sc.build_law()
    s = law.state_dim
    assert s < law.aux_dim  # the case: constants travel in the state
    g0, aux0 = initial_state(sc)
    for heard in (True, False):
        c = BlockController(sc, range(1, 2), clock="lockstep")
        own = c.aux[1].copy()
        if heard:
            rows = _state_of(sc, 0, 0, 1)
            rows = StateRows(rows.tick, rows.t_s, rows.stamp_ns, rows.agents, rows.seq, rows.g, aux0[[0]], rows.xi)
            c.begin(0)
            c.receive(rows, now_ns=0, now_s=0.0)
        how = c.adopt(1, g0[1], now_ns=0, now_s=0.0)
        assert how.startswith("adopted agent 0") if heard else how.startswith("no neighbour heard"), how
        np.testing.assert_array_equal(c.aux[1][s:], own[s:])
        assert np.isfinite(c.aux[1]).all()
        if heard:  # the neighbour's evolving state in k's frame: what the consensus pulls k towards
            from swarm.laws import Neighbourhood
            from topology import relative_poses
            lam, _ = relative_poses(sc.lie_group(), g0[[1]], [0], g0[[0]], [0])
            want = law.consensus(np.zeros((1, law.aux_dim)), Neighbourhood(1, np.zeros(1, np.intp), lam, aux0[[0]]))
            np.testing.assert_allclose(c.aux[1][:s], want[0][:s], atol=1e-12)
        agents, g = _own(c, sc, 1, 0)
        step = c.step(1, agents, g)
        assert np.isfinite(step.xi).all()


def test_a_realtime_step_after_skipped_ticks_takes_their_consensus_inside_the_step_bound():
    """An agent that skipped ticks (the world held its command over them) steps once over the whole span: the law's
    step of span·dt, never past the step bound's largest span (dt·k_c·d_max·span ≤ 1) nor the neighbour timeout."""
    from swarm.laws import Neighbourhood

    sc = _ring3()
    c = BlockController(sc, range(1, 2), clock="realtime")
    # the ring's in-degree 2: dt·k_c·2·span ≤ 1, and no more ticks than a neighbour's state stays fresh
    assert c.max_span == min(int(1.0 / (sc.dt_s * sc.gains.k_c * 2)), round(sc.runtime.neighbour_timeout_s / sc.dt_s))
    t0 = 10**12
    for span, want_span in ((1, 1), (3, 3), (10 * c.max_span, c.max_span)):
        c.receive(_state_of(sc, 0, 5, 5, stamp_ns=t0), now_ns=t0, now_s=t0 / 1e9)
        c.receive(_state_of(sc, 2, 5, 5, stamp_ns=t0), now_ns=t0, now_s=t0 / 1e9)
        aux = c.aux[[1]].copy()
        agents, g = _own(c, sc, 6, t0 + 1_000)
        lam = np.stack([sc.lie_group().relative(g[0], c._g[j]) for j in (0, 2)])
        nb = Neighbourhood(1, np.zeros(2, dtype=np.intp), lam, c._aux_j[[0, 2]])
        xi_want, aux_want = c.law.step(aux, nb, dt_s=want_span * sc.dt_s)
        step = c.step(6, agents, g, now_ns=t0 + 1_000, now_s=t0 / 1e9 + 0.001, span_ticks=span)
        assert step.used.tolist() == [[0, 1], [2, 1]]
        np.testing.assert_allclose(step.xi, xi_want, atol=1e-12)
        np.testing.assert_allclose(c.aux[[1]], aux_want, atol=1e-12)


def test_counts_of_a_block_s_agents_land_in_each_agent_s_report():
    sc = _scenario("tc_general")
    c = BlockController(sc, range(2, 6), clock="realtime")
    c.count(c.ids, "commands sent")
    c.count(c.ids, "commands sent")
    c.count(np.array([3, 5]), "deadline misses", 2)
    c.count([4], "deadline misses")
    c.agent_counters[4]["neighbour states too old"] += 1  # a counter of the block's own, kept alongside
    got = {k: c.agent_report(k)["counters"] for k in range(2, 6)}
    assert got == {2: {"commands sent": 2}, 3: {"commands sent": 2, "deadline misses": 2},
                   4: {"commands sent": 2, "deadline misses": 1, "neighbour states too old": 1},
                   5: {"commands sent": 2, "deadline misses": 2}}
