"""Channel models, link schedules and scripted faults (pure), and what they do to coordination."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from sim_world import run_reference
from swarm.report import convergence_report
from swarm.scenario import (
    BurstSpec,
    ChannelSpec,
    EventSpec,
    GraphSpec,
    InitSpec,
    LinkOverrideSpec,
    Scenario,
    ScenarioError,
    ScheduleSpec,
    load_scenario,
)
from topology import (
    InLink,
    LinkFaults,
    LinkModel,
    LinkParams,
    base_edges,
    build_in_links,
    build_schedule,
    channel_seed,
    complete,
    link_params,
    path,
    random_directed,
    survivor_connectivity,
    to_adjacency,
    uniform_connectivity,
)

SEED = 20261213
print(f"test_channel seed {SEED}")


def decisions(params: LinkParams, n: int, *, src=0, dst=1, seed=SEED):
    model = LinkModel(params, seed, src, dst)
    return [model.decide(i, t_send_s=0.01 * i) for i in range(n)]


def test_decisions_are_a_pure_function_of_seed_link_and_index():
    p = LinkParams(loss=0.3, delay_ms=20.0, jitter_ms=10.0)
    assert decisions(p, 500) == decisions(p, 500)
    assert decisions(p, 500) != decisions(p, 500, src=2)
    assert decisions(p, 500) != decisions(p, 500, seed=SEED + 1)
    # skipping messages (a realtime seq gap) does not shift later decisions
    model = LinkModel(p, SEED, 0, 1)
    assert [model.decide(i, t_send_s=0.0) for i in (3, 10, 11)] == [decisions(p, 12)[i] for i in (3, 10, 11)]


def test_bernoulli_loss_rate():
    d = decisions(LinkParams(loss=0.3), 20000)
    lost = np.mean([not x.delivered for x in d])
    assert lost == pytest.approx(0.3, abs=0.015)
    assert {x.reason for x in d if not x.delivered} == {"loss"}


def test_gilbert_elliott_is_bursty_with_the_stationary_loss():
    p_enter, p_exit = 0.05, 0.2
    d = decisions(LinkParams(burst=(p_enter, p_exit, 0.0, 1.0)), 40000)
    lost = np.array([not x.delivered for x in d])
    assert lost.mean() == pytest.approx(p_enter / (p_enter + p_exit), abs=0.02)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]  # lengths of loss bursts
    assert runs.mean() == pytest.approx(1 / p_exit, rel=0.15)
    independent = decisions(LinkParams(loss=float(lost.mean())), 40000)
    runs_b = np.diff(np.flatnonzero(np.diff(np.r_[0, [int(not x.delivered) for x in independent], 0])))[::2]
    assert runs.mean() > 3 * runs_b.mean()


@pytest.mark.parametrize("dist", ["uniform", "normal", "lognormal"])
def test_delay_distributions(dist):
    d = np.array([x.delay_s for x in decisions(LinkParams(delay_ms=40.0, jitter_ms=10.0, delay_dist=dist), 20000)])
    assert d.mean() == pytest.approx(0.040, rel=0.03)
    expected_std = 10.0 / np.sqrt(3) if dist == "uniform" else 10.0
    assert d.std() == pytest.approx(expected_std / 1e3, rel=0.06)
    assert d.min() >= 0.0
    if dist == "uniform":
        assert d.min() >= 0.030 - 1e-12 and d.max() <= 0.050 + 1e-12
    const = {x.delay_s for x in decisions(LinkParams(delay_ms=40.0, jitter_ms=10.0, delay_dist="constant"), 50)}
    assert const == {0.04}


def test_blackout_drops_by_send_time():
    d = decisions(LinkParams(blackouts_s=((0.5, 1.0),)), 200)
    dropped = [i for i, x in enumerate(d) if not x.delivered]
    assert dropped == list(range(50, 100)) and all(d[i].reason == "blackout" for i in dropped)


def test_inlink_delays_by_ticks_uses_each_message_once_and_discards_late_arrivals():
    link = InLink(LinkModel(LinkParams(delay_ms=25.0), SEED, 0, 1), 0.01)  # 25 ms = arrival 3 ticks later
    for t in range(6):
        link.offer(t, f"m{t}", up=True)
    assert [link.take(t) for t in range(4)] == [None, None, None, (0, "m0")]
    assert link.take(4) == (1, "m1") and link.take(4) is None  # once
    # out of order: a message sent earlier that arrives after a newer one is discarded and counted
    link2 = InLink(LinkModel(LinkParams(), SEED, 0, 1), 0.01)
    link2._in_flight = [(5, 3, "late"), (4, 4, "newer")]
    assert link2.take(4) == (4, "newer") and link2.take(5) is None
    assert link2.counts["dropped: out of order"] == 1
    down = InLink(LinkModel(LinkParams(), SEED, 0, 1), 0.01)
    down.offer(0, "x", up=False)
    assert down.take(0) is None and down.counts["dropped: link down"] == 1


def base(**kw) -> Scenario:
    return Scenario(name="t", group="SE2", law="se2_steering", n_agents=6, duration_s=kw.pop("duration_s", 20.0),
                    seed=SEED, **kw)


def _roots(edges, n) -> list[int]:
    """Agents from which every other agent is reachable along j ⇝ k (one snapshot)."""
    return uniform_connectivity(to_adjacency(edges, n)[None], dt_s=1.0, window_s=1.0, delta_s=1.0).common_roots


def _edge_set(edges) -> set[tuple[int, int]]:
    return {(int(j), int(k)) for j, k in edges}


def test_path_graph_is_a_chain_and_its_directed_form_a_tree_rooted_at_0():
    n = 7
    assert _edge_set(path(n, directed=True)) == {(k, k + 1) for k in range(n - 1)}
    assert _edge_set(path(n)) == {(k, k + 1) for k in range(n - 1)} | {(k + 1, k) for k in range(n - 1)}
    directed = path(n, directed=True)
    # a rooted spanning tree: n − 1 links, every agent but the root hears exactly one, all reachable from 0
    assert len(directed) == n - 1
    assert np.array_equal(np.bincount(directed[:, 1], minlength=n), [0] + [1] * (n - 1))
    assert _roots(directed, n) == [0]
    assert _roots(path(n), n) == list(range(n))
    assert len(path(1)) == 0 and _edge_set(path(2, directed=True)) == {(0, 1)}


def test_random_directed_is_seeded_loop_free_and_has_density_p():
    n, p = 40, 0.3

    def draw(seed):
        return random_directed(n, p=p, rng=np.random.default_rng(seed))

    a = draw(SEED)
    assert np.array_equal(a, draw(SEED)) and not np.array_equal(a, draw(SEED + 1))
    assert len(a) and np.all(a[:, 0] != a[:, 1]) and len(_edge_set(a)) == len(a)
    assert len(a) / (n * (n - 1)) == pytest.approx(p, abs=0.03)
    assert _edge_set(a) != _edge_set(a[:, ::-1])  # directed: j ⇝ k does not bring k ⇝ j
    assert len(random_directed(n, p=0.0, rng=np.random.default_rng(SEED))) == 0
    assert _edge_set(random_directed(5, p=1.0, rng=np.random.default_rng(SEED))) == _edge_set(complete(5))
    # through a scenario: graph.seed, else the scenario seed, picks the graph; the other streams do not move it
    sc = base(graph=GraphSpec(kind="random", p=p))
    e = base_edges(sc)
    assert np.array_equal(e, base_edges(base(graph=GraphSpec(kind="random", p=p), init=InitSpec(position_scale=1.0))))
    assert np.array_equal(e, base_edges(base(graph=GraphSpec(kind="random", p=p, seed=SEED))))
    assert not np.array_equal(e, base_edges(base(graph=GraphSpec(kind="random", p=p, seed=SEED + 1))))
    assert np.array_equal(build_schedule(sc).edges_at(123, dt_s=sc.dt_s), e)


def test_markov_links_have_the_requested_mean_up_and_down_times():
    sc = base(duration_s=400.0, graph=GraphSpec(kind="ring", schedule=ScheduleSpec(kind="markov", mean_up_s=2.0,
                                                                                      mean_down_s=0.5)))
    sched = build_schedule(sc)
    on = np.array([[(0, 1) in {tuple(e) for e in sched.edges_at(i, dt_s=sc.dt_s)}] for i in range(sc.n_steps)])[:, 0]
    edges = np.diff(np.r_[0, on.astype(int), 0])
    ups = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert on.mean() == pytest.approx(2.0 / 2.5, abs=0.05)
    assert ups.mean() * sc.dt_s == pytest.approx(2.0, rel=0.25)


def test_scripted_events_fail_heal_partition_rejoin():
    events = [EventSpec(t_s=1.0, action="fail", edge=(0, 1), for_s=1.0),
              EventSpec(t_s=3.0, action="partition", groups=[[0, 1, 2], [3, 4, 5]]),
              EventSpec(t_s=4.0, action="rejoin"), EventSpec(t_s=5.0, action="kill", agent=2)]
    sc = base(duration_s=6.0, graph=GraphSpec(kind="complete"), events=events)
    sched = build_schedule(sc)

    def has(i, e):
        return e in {tuple(int(x) for x in r) for r in sched.edges_at(i, dt_s=sc.dt_s)}

    assert has(99, (0, 1)) and not has(100, (0, 1)) and not has(199, (0, 1)) and has(200, (0, 1))
    assert has(100, (1, 0))
    assert not has(300, (0, 3)) and has(300, (0, 2)) and has(400, (0, 3))
    assert not has(500, (2, 0)) and not has(500, (0, 2)) and sched.killed_at(500) == {2}
    assert sched.killed_at(499) == set()


def test_scripted_link_event_changes_the_links_decisions_exactly_from_its_tick():
    """`action = "link"` at t = 0.5 s (tick 50): messages sent before it are decided by the scenario's channel, from
    it on by the patched one (loss, delay and jitter replaced; blackouts kept); a later event patches again."""
    channel = ChannelSpec(delay_ms=10.0, blackouts_s=[(1.2, 1.3)])
    events = [EventSpec(t_s=0.5, action="link", edge=(0, 1), loss=0.4, delay_ms=30.0, jitter_ms=20.0),
              EventSpec(t_s=1.005, action="link", edge=(0, 1), loss=0.0)]  # between ticks: from tick 101
    sc = base(duration_s=2.0, channel=channel, events=events)
    seed = channel_seed(sc)
    link = build_in_links(sc, 1)[0]
    untouched = build_in_links(sc, 1)[2]  # 2 ⇝ 1: no event names it
    got = []
    for t in range(sc.n_steps):
        link.advance(t)
        got.append(link.model.decide(t, t_send_s=t * sc.dt_s))
        untouched.advance(t)
    old = LinkParams(delay_ms=10.0, blackouts_s=((1.2, 1.3),))
    first = LinkParams(loss=0.4, delay_ms=30.0, jitter_ms=20.0, blackouts_s=((1.2, 1.3),))
    second = LinkParams(delay_ms=30.0, jitter_ms=20.0, blackouts_s=((1.2, 1.3),))
    want = [LinkModel(p, seed, 0, 1).decide(t, t_send_s=t * sc.dt_s)
            for t, p in ((t, old if t < 50 else first if t < 101 else second) for t in range(sc.n_steps))]
    assert got == want
    before = [LinkModel(old, seed, 0, 1).decide(t, t_send_s=t * sc.dt_s) for t in range(sc.n_steps)]
    assert got[:50] == before[:50] and got[50] != before[50]  # tick 50 itself is the first one changed
    assert any(not d.delivered and d.reason == "loss" for d in got[50:101])
    assert all(d.delivered or d.reason == "blackout" for d in got[101:])
    assert untouched.model.params == link_params(sc.channel)
    # through the receiving end the reference and the agents use: the first message sent at tick 50 is the
    # first one the loss can drop
    link = build_in_links(sc, 1)[0]
    for t in range(sc.n_steps):
        link.offer(t, t, up=True)
        if t == 49:
            assert link.counts["dropped: loss"] == 0
    assert link.counts["dropped: loss"] == sum(not d.delivered and d.reason == "loss" for d in want) > 0


def test_scripted_link_event_on_a_link_the_graph_does_not_have_is_refused(tmp_path):
    sc = base(graph=GraphSpec(kind="ring"), events=[EventSpec(t_s=1.0, action="link", edge=(0, 2), loss=0.5)])
    with pytest.raises(ScenarioError, match=r"events\[0\]\.edge: \[0, 2\] is not a link of the graph"):
        build_schedule(sc)
    # `swarm run` says so before it starts anything (its children would each fail on it)
    from coordinator._run import run_swarm

    with pytest.raises(ScenarioError, match=r"events\[0\]\.edge: \[0, 2\] is not a link of the graph"):
        run_swarm(sc, out_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_link_faults_partition_cuts_agents_named_in_no_group():
    f = LinkFaults()
    f.split([[0, 1], [2, 3]])
    assert not f.is_down(0, 1) and f.is_down(1, 2) and f.is_down(4, 0) and f.is_down(0, 4)


def test_range_graph_uses_only_links_within_the_radius_and_counts_the_others():
    """kind = "range": j's state reaches k, but k uses it only while the two are closer than radius_m (read from
    λ_jk, i.e. the world distance ‖r_j − r_k‖); every unused message is counted on its link."""
    from sim_world import ReferenceSwarm

    radius = 3.0
    sc = base(duration_s=5.0, graph=GraphSpec(kind="range", radius_m=radius))
    swarm = ReferenceSwarm.from_scenario(sc)
    G, n = sc.lie_group(), sc.n_agents
    others = ~np.eye(n, dtype=bool)
    out_of_range = np.zeros((n, n), dtype=int)  # [k, j]
    near_record = []
    for _ in range(sc.n_steps):
        r = G.translation(swarm.g)
        near = (np.linalg.norm(r[None, :] - r[:, None], axis=-1) < radius) & others  # near[k, j]
        _, edges = swarm.step()
        assert _edge_set(edges) == {(int(j), int(k)) for k, j in zip(*np.nonzero(near), strict=True)}
        out_of_range += ~near & others
        near_record.append(near[others])
    near_record = np.array(near_record)
    # the test means something: about half the links out of range, and links entering and leaving it
    assert 0.2 < near_record.mean() < 0.8 and np.abs(np.diff(near_record.astype(int), axis=0)).sum() >= 5
    assert set(swarm.links) == {(j, k) for j in range(n) for k in range(n) if j != k}  # bounded by complete
    for (j, k), link in swarm.links.items():
        assert link.counts["not used: out of range"] == out_of_range[k, j], (j, k)
        assert link.counts["used"] + link.counts["not used: out of range"] == sc.n_steps


def test_per_link_override_applies_to_exactly_that_link():
    """[[channel.links]] replaces the default model on its directed link only: here 20 % loss everywhere, none
    on 0 ⇝ 1, all lost on 1 ⇝ 2, a 30 ms delay on 3 ⇝ 4 — and its reverse links keep the default."""
    from sim_world import ReferenceSwarm

    overrides = [LinkOverrideSpec(edge=(0, 1)), LinkOverrideSpec(edge=(1, 2), loss=1.0),
                 LinkOverrideSpec(edge=(3, 4), delay_ms=30.0)]
    sc = base(duration_s=5.0, channel=ChannelSpec(loss=0.2, links=overrides))
    swarm = ReferenceSwarm.from_scenario(sc)
    adj = np.zeros((sc.n_steps, sc.n_agents, sc.n_agents), dtype=np.uint8)
    for i in range(sc.n_steps):
        _, edges = swarm.step()
        adj[i, edges[:, 1], edges[:, 0]] = 1
    counts = {edge: link.counts for edge, link in swarm.links.items()}
    assert set(counts) == _edge_set(base_edges(sc))  # one receiving end per link of the ring, both directions
    n = sc.n_steps
    assert counts[(0, 1)]["delivered"] == n and counts[(0, 1)]["dropped: loss"] == 0
    assert counts[(1, 2)]["dropped: loss"] == n and adj[:, 2, 1].sum() == 0
    assert counts[(3, 4)]["dropped: loss"] == 0 and counts[(3, 4)]["delivered"] == n - 3  # 3 ticks in flight
    assert adj[:3, 4, 3].sum() == 0 and adj[3:, 4, 3].all()
    for edge, c in counts.items():
        assert c["arrived"] == n
        if edge not in {(0, 1), (1, 2), (3, 4)}:  # the default model, reverse links included
            assert c["dropped: loss"] / n == pytest.approx(0.2, abs=0.06), edge
            assert c["delivered"] + c["dropped: loss"] == n
            assert adj[:, edge[1], edge[0]].sum() == c["delivered"]


def test_uniformly_connected_under_bursty_loss_and_delay_still_coordinates():
    """30 % bursty loss (Gilbert–Elliott) and 20 ± 10 ms delay on the switching digraph."""
    sc = load_scenario("se2-steering-switch", duration_s=120.0)
    sc = msgspec.structs.replace(sc, channel=ChannelSpec(burst=BurstSpec(p_enter=0.1, p_exit=0.233), delay_ms=20.0,
                                                         jitter_ms=10.0))
    tr = run_reference(sc)
    # of the links the switching digraph schedules (what a run on perfect links delivers, tick by tick)
    schedule = build_schedule(sc)
    scheduled = sum(len(schedule.edges_at(i, dt_s=sc.dt_s)) for i in range(sc.n_steps))
    delivered = tr.adjacency.sum() / scheduled
    rep = convergence_report(sc, tr)
    uc = survivor_connectivity(tr)
    print(rep.text, f"\ndelivered fraction {delivered:.2f}; {uc['verdict']}")
    assert 0.4 < delivered < 0.8
    assert uc["uniformly_connected"]
    assert rep.coordinated


def test_delay_compensation_predicts_the_neighbours_whole_state_from_its_stamped_velocity():
    """receive(compensate_delay=True) moves j's tick-0 state, read at tick 3, on by its age d = 3 dt along its
    last applied ξ_j: λ_jk = g_k⁻¹·g_j·exp(d·ξ_j) and aux_j = Ad_{exp(d·ξ_j)}⁻¹ aux_j (law `lic`, aux an algebra
    element); the inertial quantity in k's frame, Ad_λ aux_j, is the one j stamped. Without compensation both as
    sent."""
    from swarm.laws import get_law
    from swarm.lie import SE3
    from topology import receive

    law = get_law("lic")(SE3)
    rng = np.random.default_rng(SEED)
    dt = 0.01
    g_j, g_k = SE3.random(rng, (2,), position_scale=2.0)
    xi_j = np.array([1.0, -0.4, 0.2, 0.3, -0.8, 1.5])
    aux_j = rng.standard_normal(6)
    got = {}
    for compensate in (False, True):
        link = InLink(LinkModel(LinkParams(delay_ms=25.0), SEED, 0, 1), dt)  # arrives 3 ticks after it was sent
        link.offer(0, (g_j, aux_j, xi_j), up=True)
        assert receive(law, [link], 2, g_k, dt_s=dt, radius_m=None, compensate_delay=compensate)[0] == []
        sources, lam, aux = receive(law, [link], 3, g_k, dt_s=dt, radius_m=None, compensate_delay=compensate)
        assert sources == [0] and lam.shape == (1, 4, 4) and aux.shape == (1, 6)
        got[compensate] = lam[0], aux[0]
    h = SE3.exp(3 * dt * xi_j)
    np.testing.assert_allclose(got[False][0], SE3.inverse(g_k) @ g_j, atol=1e-14)
    np.testing.assert_array_equal(got[False][1], aux_j)
    np.testing.assert_allclose(got[True][0], SE3.inverse(g_k) @ g_j @ h, atol=1e-14)
    np.testing.assert_allclose(got[True][1], SE3.Ad_inv_apply(h, aux_j), atol=1e-14)
    # the prediction is j's true pose now if j kept ξ_j over the delay, as the world integrates it
    step = SE3.exp(dt * xi_j)
    np.testing.assert_allclose(got[True][0], SE3.inverse(g_k) @ (g_j @ step @ step @ step), atol=1e-12)
    assert np.max(np.abs(got[True][0] - got[False][0])) > 1e-2
    # pose and aux of one instant: what the consensus reads, Ad_λ aux_j, is unchanged
    np.testing.assert_allclose(SE3.Ad_apply(got[True][0], got[True][1]), SE3.Ad_apply(got[False][0], got[False][1]),
                               atol=1e-12)
    # an undelayed message is used as sent
    link = InLink(LinkModel(LinkParams(), SEED, 0, 1), dt)
    link.offer(5, (g_j, aux_j, xi_j), up=True)
    _, lam, aux = receive(law, [link], 5, g_k, dt_s=dt, radius_m=None, compensate_delay=True)
    np.testing.assert_allclose(lam[0], SE3.inverse(g_k) @ g_j, atol=1e-14)
    np.testing.assert_array_equal(aux[0], aux_j)


def test_delay_compensation_leads_the_auxiliaries_along_their_consensus_rate():
    """j's states of ticks 0 and 1, each read 3 ticks later: the first as the frame prediction leaves it (no earlier
    state of j on the link), the second moved on along the consensus rate the two give, over the bounded horizon
    H = min(a, 1/(r(1 + r a))), r = k_c·d_k. What the consensus reads, Ad_λ aux_j in k's frame, is j's inertial
    X_j(1) + H·(X_j(1) − X_j(0))/dt, whatever j's frame did between the stamps (docs/math.md#delay-compensation)."""
    from swarm.laws import Gains, get_law
    from swarm.lie import SE3
    from topology import receive

    law = get_law("lic")(SE3, gains=Gains(k_c=2.0))
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED}")
    dt = 0.01
    g_j0, g_k = SE3.random(rng, (2,), position_scale=2.0)
    xi_j = np.array([1.0, -0.4, 0.2, 0.3, -0.8, 1.5])
    g_j1 = g_j0 @ SE3.exp(dt * xi_j)
    aux0, aux1 = rng.standard_normal(6), rng.standard_normal(6)
    link = InLink(LinkModel(LinkParams(delay_ms=25.0), SEED, 0, 1), dt)  # 3 ticks
    link.offer(0, (g_j0, aux0, xi_j), up=True)
    link.offer(1, (g_j1, aux1, xi_j), up=True)
    _, lam, aux = receive(law, [link], 3, g_k, dt_s=dt, radius_m=None, compensate_delay=True)
    np.testing.assert_allclose(SE3.Ad_apply(lam[0], aux[0]), SE3.Ad_apply(SE3.inverse(g_k) @ g_j0, aux0), atol=1e-12)
    _, lam, aux = receive(law, [link], 4, g_k, dt_s=dt, radius_m=None, compensate_delay=True)
    a, r = 3 * dt, 2.0 * 1
    H = min(a, 1.0 / (r * (1.0 + r * a)))
    x0, x1 = SE3.Ad_apply(g_j0, aux0), SE3.Ad_apply(g_j1, aux1)  # the inertial quantities j stamped
    np.testing.assert_allclose(SE3.Ad_apply(lam[0], aux[0]), SE3.Ad_apply(SE3.inverse(g_k), x1 + H * (x1 - x0) / dt),
                               atol=1e-10)
    # without compensation: as sent
    link = InLink(LinkModel(LinkParams(delay_ms=25.0), SEED, 0, 1), dt)
    link.offer(0, (g_j0, aux0, xi_j), up=True)
    link.offer(1, (g_j1, aux1, xi_j), up=True)
    receive(law, [link], 3, g_k, dt_s=dt, radius_m=None, compensate_delay=False)
    _, _, aux = receive(law, [link], 4, g_k, dt_s=dt, radius_m=None, compensate_delay=False)
    np.testing.assert_array_equal(aux[0], aux1)


def test_the_lead_horizon_is_bounded_and_gated_per_law():
    """H(a) = min(a, 1/(r(1 + r a))): the whole age while r·a is small, then at most 1/r and falling, so the
    delayed term of the consensus stays a contraction at any delay; a law's `aux_lead_from` gates the auxiliaries'
    lead (Theorem 1: never; Theorem 2 and the αβγ steering laws: from r·a ≥ 1), not the pull's (gain given)."""
    from swarm.laws import Gains, get_law
    from swarm.lie import SE2

    ages = np.array([0.01, 0.1, 0.3, 1.0, 2.0, 10.0])
    lic = get_law("lic")(SE2, gains=Gains(k_c=1.0))
    h = lic.lead_horizon(ages, np.full(len(ages), 2))
    np.testing.assert_allclose(h, np.minimum(ages, 1.0 / (2.0 * (1.0 + 2.0 * ages))))
    assert np.all(h <= ages) and np.all(2.0 * h < 1.0) and h[0] == ages[0] and h[-1] < 0.03
    assert np.all(get_law("tc_general")(SE2).lead_horizon(ages, np.full(len(ages), 2)) == 0.0)
    gated = get_law("tc_biinvariant")(SE2).lead_horizon(ages, np.full(len(ages), 2))
    np.testing.assert_array_equal(gated > 0, 2.0 * ages >= 1.0)
    pull = get_law("tc_general")(SE2).lead_horizon(ages, np.full(len(ages), 2), gain=1.0)
    np.testing.assert_allclose(pull, h)


_RING6 = """
name = "compensation-{law}"
group = "SE2"
law = "{law}"
n_agents = 6
duration_s = {duration}
seed = 4
record_every = 10
[gains]
k_c = 2.0
k_p = 2.0
[graph]
kind = "ring"
[channel]
delay_ms = {delay}
delay_dist = "constant"
compensate_delay = {compensate}
"""


def _t_eps_compensated(law: str, delay_ms: float, duration_s: float) -> dict[bool, float | None]:
    from swarm.scenario import decode_scenario

    out = {}
    for compensate in (False, True):
        sc = decode_scenario(_RING6.format(law=law, duration=duration_s, delay=delay_ms,
                                           compensate=str(compensate).lower()))
        out[compensate] = convergence_report(sc, run_reference(sc)).t_coordinated_s
    print(f"{law}, {delay_ms:g} ms: t_eps without / with compensation {out[False]} / {out[True]}")
    return out


@pytest.mark.parametrize("law", ["lic", "tc_general"])
def test_delay_compensation_is_never_slower_at_a_short_and_a_long_delay(law):
    """SE(2) ring of 6, k_c = k_p = 2, constant delay on every link: with compensation the law coordinates no later
    than without at 250 ms, and at least 5 % sooner at 600 ms. Predicting the pose alone (aux as sent) made Theorem 1
    slower at 250 ms and kept it from coordinating at all at 600 ms. Theorem 1 leads no auxiliary (its TC is set by
    the q loop); it weighs a delayed edge down where k·d·age exceeds 1.2 (at 600 ms, 2.4; at 250 ms, 1: the step is
    the uncompensated one to round-off). (L1) leads ξ^r along its consensus rate, and is faster at both
    (docs/math.md#delay-compensation)."""
    # each run ≈ 1.2× the uncompensated time to coordinate (lic 6.8 s, 20.1 s; tc_general 6.5 s, 28.0 s)
    runs = {"lic": ((250.0, 9.0), (600.0, 24.0)), "tc_general": ((250.0, 9.0), (600.0, 33.0))}[law]
    for delay_ms, duration_s in runs:
        t = _t_eps_compensated(law, delay_ms, duration_s)
        assert t[False] is not None and t[True] is not None, t
        assert t[True] <= t[False] + 1e-6, t
        if law == "lic" or delay_ms == 600.0:
            assert t[True] <= 0.95 * t[False], t


def test_theorem_1_weighs_a_delayed_edge_by_its_age_only_where_the_receiver_compensates():
    """`Law.delay_weight`: min(1, reach/(r a)) with r = gain·d_k/span, so r·a stays at most the reach; 1 (to the
    bit) where r·a is within it; None without ages, where the law reads messages as if fresh. Theorem 1's step is
    then the uncompensated one wherever every weight is 1."""
    from swarm.laws import Gains, Neighbourhood, get_law
    from swarm.lie import SE2

    law = get_law("tc_general")(SE2, gains=Gains(k_c=1.0, k_p=2.0))
    rng = np.random.default_rng(7)
    dst = np.array([0, 0, 1])  # agent 0 hears two messages, agent 1 one
    lam, aux_j = SE2.exp(0.3 * rng.standard_normal((3, 3))), rng.standard_normal((3, 3))
    aux = rng.standard_normal((2, 3))
    fresh = Neighbourhood(2, dst, lam, aux_j)
    assert law.delay_weight(fresh, gain=2.0, reach=1.2) is None
    ages, span = np.array([0.2, 1.0, 1.0]), np.array([1, 1, 4])
    nb = Neighbourhood(2, dst, lam, aux_j, age_s=ages, span=span)
    w = law.delay_weight(nb, gain=2.0, reach=1.2)
    r = 2.0 * np.array([2, 2, 1]) / span  # gain · d_k / span
    np.testing.assert_allclose(w, np.minimum(1.0, 1.2 / (r * ages)))
    assert w[0] == 1.0 and w[1] == pytest.approx(0.3) and w[2] == 1.0
    short = Neighbourhood(2, dst, lam, aux_j, age_s=np.full(3, 0.1), span=np.ones(3, dtype=np.int64))
    for a, b in zip(law.step(aux, short, dt_s=0.01), law.step(aux, fresh, dt_s=0.01), strict=True):
        np.testing.assert_array_equal(a, b)
    weighed = law.step(aux, nb, dt_s=0.01)
    assert not np.allclose(weighed[0], law.step(aux, fresh, dt_s=0.01)[0])


@pytest.mark.parametrize("name", ["formation-so3-polygon-ring", "ric-se3-ring"])
def test_delay_compensation_is_faster_for_the_formation_and_a_consensus_law(name):
    """The built-ins at 300 ms and 1 s on every link: compensated, no later than without at either, and at least
    5 % sooner at 300 ms. The formation leads its pull over the bounded horizon (along its common motion alone it
    was 19 % slower at 1 s); (L0) leads ξ along its consensus rate (docs/benchmarks.md#margins)."""
    # each run ≈ 1.2× the uncompensated time to coordinate (formation 10.3 s, 19.8 s; ric 10.8 s, 23.5 s)
    durations_s = {"formation-so3-polygon-ring": (13.0, 24.0), "ric-se3-ring": (13.0, 28.0)}[name]
    for delay_ms, duration_s in zip((300.0, 1000.0), durations_s, strict=True):
        t = {}
        for compensate in (False, True):
            sc = load_scenario(name)
            sc = load_scenario(name, duration_s=duration_s, record_every=10, channel=msgspec.structs.replace(
                sc.channel, delay_ms=delay_ms, jitter_ms=0.0, delay_dist="constant", compensate_delay=compensate))
            t[compensate] = convergence_report(sc, run_reference(sc)).t_coordinated_s
        print(f"{name}, {delay_ms:g} ms: t_eps without / with compensation {t[False]} / {t[True]}")
        assert t[False] is not None and t[True] is not None, t
        assert t[True] <= t[False] + 1e-6, t
        if delay_ms == 300.0:
            assert t[True] <= 0.95 * t[False], t


def test_delay_compensation_is_faster_where_the_law_reads_relative_poses():
    """A splay's relative headings read λ_jk itself: a delayed heading is ω0 τ behind, a bias every pull shares.
    Compensated, the pattern forms at 250 ms and at 600 ms; without, not within the run (docs/math.md#splay-circles).
    """
    name = "splay-se2-pattern-ring"
    for delay_ms in (250.0, 600.0):
        t = {}
        for compensate in (False, True):
            sc = load_scenario(name, record_every=10)
            sc = load_scenario(name, record_every=10, channel=msgspec.structs.replace(
                sc.channel, delay_ms=delay_ms, jitter_ms=0.0, delay_dist="constant", compensate_delay=compensate))
            t[compensate] = convergence_report(sc, run_reference(sc)).t_coordinated_s
        print(f"{name}, {delay_ms:g} ms: t_eps without / with compensation {t[False]} / {t[True]}")
        assert t[True] is not None, t
        assert t[False] is None or t[True] < t[False], t
