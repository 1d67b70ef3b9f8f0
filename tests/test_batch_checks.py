"""The array forms of per-row rules on large messages, against the rule applied one row at a time: the pose check
of a stack of poses (a block's states, the world's poses), a LinkStats report's checks, and the recorder's per-link
latency. A large swarm's messages take the array form, small ones the per-row one; both must decide alike."""

from __future__ import annotations

import itertools
from collections import defaultdict

import numpy as np
import pytest

from coordinator.recording._scene import MAX_SERIES, LinkLatency, LinkStates, link_latency
from swarm._channels import _links_reason
from swarm.lie import SE2, SE3, SO3
from swarm.scenario import load_scenario
from swarm.wire import SCHEMA_VERSION, LinkStats, PoseRows, channels_for

SEED = 20261218
print(f"test_batch_checks seed {SEED}")


@pytest.mark.parametrize("G", [SO3, SE2, SE3], ids=lambda G: G.name)
def test_a_stack_of_poses_is_judged_as_each_pose_alone(G):
    rng = np.random.default_rng(SEED)
    check = channels_for(G, n_agents=64, aux_dim=1)["poses"].check
    d = G.matrix_dim

    def ok(g) -> bool:
        return check(PoseRows(0, 0.0, np.arange(len(g)), g)) is None

    verdicts = []
    for trial in range(300):
        g = G.random(rng, (40,))
        i, r, c = rng.integers(40), rng.integers(d), rng.integers(d)
        kind = trial % 4
        if kind == 0:
            g[i, r, c] += rng.choice([-1, 1]) * rng.uniform(0, 4e-6)  # about the tolerance, on either side
        elif kind == 1:
            g[i, r] *= -1  # a reflection: det < 0
        elif kind == 2:
            g[i] = g[i] @ G.exp(1e-3 * rng.standard_normal(G.dim))  # still valid
        one_by_one = all(ok(g[j:j + 1]) for j in range(len(g)))
        assert ok(g) == one_by_one, (trial, i, r, c)
        verdicts.append(one_by_one)
    assert 0 < sum(verdicts) < len(verdicts)  # both verdicts occurred


def _report(rng, receivers: int, n_agents: int) -> dict:
    agents = np.sort(rng.choice(n_agents, receivers, replace=False)).tolist()
    sources, delivered, mean, peak = [], [], [], []
    for k in agents:
        src = sorted(rng.choice([j for j in range(n_agents) if j != k], rng.integers(0, 4), replace=False).tolist())
        sources.append(tuple(src))
        delivered.append(tuple(rng.integers(0, 20, len(src)).tolist()))
        m = rng.uniform(0, 50, len(src))
        mean.append(tuple(m.tolist()))
        peak.append(tuple((m + rng.uniform(0, 5, len(src))).tolist()))
    return dict(v=SCHEMA_VERSION, tick=int(rng.integers(0, 50)), t_s=0.0, agents=tuple(agents), sources=sources,
                delivered=delivered, latency_ms=mean, latency_max_ms=peak)


def _spoil(rng, fields: dict, n_agents: int) -> None:
    """One fault at a random receiver (some with no entry to spoil stay as they are)."""
    i = int(rng.integers(len(fields["agents"])))
    name = rng.choice(["sources", "delivered", "latency_ms", "latency_max_ms", "length"])
    row = list(fields["sources" if name == "length" else name][i])
    if name == "length":
        fields["delivered"][i] = (*fields["delivered"][i], 1)
        return
    if not row:
        return
    at = int(rng.integers(len(row)))
    row[at] = {"sources": rng.choice([-1, n_agents, fields["agents"][i]]), "delivered": -3,
               "latency_ms": rng.choice([float("nan"), float("inf"), -1.0]),
               "latency_max_ms": rng.choice([float("nan"), -0.5])}[name]
    fields[name][i] = tuple(row)


def test_a_large_link_report_gets_the_reason_of_its_first_failing_receiver():
    rng = np.random.default_rng(SEED)
    n = 60
    check = channels_for(SO3, n_agents=n, aux_dim=1)["links"].check
    reasons = set()
    for _ in range(400):
        fields = _report(rng, 30, n)
        for _ in range(int(rng.integers(0, 4))):
            _spoil(rng, fields, n)
        msg = LinkStats(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
        want = _links_reason(msg.agents, msg.sources, msg.delivered, msg.latency_ms, msg.latency_max_ms, n_agents=n)
        assert check(msg) == want
        reasons.add(want)
    assert reasons == {None, "links length", "neighbour id", "negative counter", "latency not finite and ≥ 0"}
    huge = _report(rng, 30, n)
    i = next(i for i, src in enumerate(huge["sources"]) if src)
    huge["delivered"][i] = (2**64 - 1, *huge["delivered"][i][1:])  # beyond int64
    msg = LinkStats(**{k: tuple(v) if isinstance(v, list) else v for k, v in huge.items()})
    assert check(msg) is None  # no crash, and the one-by-one verdict: a large count is no negative one


def _latency_one_by_one(reports, links: LinkStates) -> LinkLatency:
    """link_latency's rule, entry by entry."""
    per_link, by_tick, unknown = defaultdict(list), defaultdict(list), 0
    for msg in reports:
        for k, srcs, counts, means, peaks in zip(msg.agents, msg.sources, msg.delivered, msg.latency_ms,
                                                 msg.latency_max_ms, strict=True):
            for j, c, mean, peak in zip(srcs, counts, means, peaks, strict=True):
                e = links.index(j, k)
                if e is None:
                    unknown += 1
                    continue
                per_link[e].append((msg.tick, mean))
                by_tick[msg.tick].append((c, mean, peak))
    series, ticks, vals = {}, np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    if len(links.links) <= MAX_SERIES:
        for e, rows in sorted(per_link.items()):
            rows.sort()
            series[links.links[e]] = (np.array([t for t, _ in rows], dtype=np.int64),
                                      np.array([v for _, v in rows], dtype=float))
    elif by_tick:
        ticks = np.array(sorted(by_tick), dtype=np.int64)
        out = []
        for t in ticks.tolist():
            c, mean, peak = (np.asarray(x, dtype=float) for x in zip(*by_tick[t], strict=True))
            out.append((float((c * mean).sum() / max(c.sum(), 1.0)), float(peak.max())))
        vals = np.asarray(out, dtype=float).reshape(-1, 2)
    return LinkLatency(series, ticks, vals, unknown)


@pytest.mark.parametrize("n", [6, 40], ids=["per-link series", "mean and max"])
def test_link_latency_from_arrays_is_the_entry_by_entry_rule(n):
    rng = np.random.default_rng(SEED)
    sc = load_scenario("tc-biinvariant-so3-ring", n_agents=n)
    links = LinkStates(sc)
    assert (len(links.links) <= MAX_SERIES) == (n == 6)
    reports = []
    for _ in range(7):  # some on the same tick, some naming pairs that are no link of the schedule
        fields = _report(rng, int(rng.integers(1, n)), n)
        fields["tick"] = int(rng.integers(0, 4))
        reports.append(LinkStats(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}))
    got, want = link_latency(reports, links), _latency_one_by_one(reports, links)
    assert want.unknown > 0 and got.unknown == want.unknown
    assert got.per_link.keys() == want.per_link.keys() and (n > MAX_SERIES or want.per_link)
    for e, (t, v) in want.per_link.items():
        np.testing.assert_array_equal(got.per_link[e][0], t)
        np.testing.assert_array_equal(got.per_link[e][1], v)
    np.testing.assert_array_equal(got.ticks, want.ticks)
    np.testing.assert_array_equal(got.mean_max, want.mean_max)
    assert link_latency([], links).unknown == 0



def test_a_large_link_report_s_receivers_must_increase():
    from swarm._channels import _decreasing_somewhere

    rng = np.random.default_rng(SEED)
    for _ in range(200):
        ids = np.sort(rng.choice(10**6, 30, replace=False)).tolist()
        if rng.random() < 0.5:
            i = int(rng.integers(1, 30))
            ids[i] = ids[i - 1] - int(rng.integers(0, 2))  # a repeat or a step back
        want = any(b <= a for a, b in itertools.pairwise(ids))
        assert _decreasing_somewhere(tuple(ids)) == want
    assert _decreasing_somewhere((*range(20), 2**70, 5)) and not _decreasing_somewhere((*range(20), 2**70))


def test_delivery_windows_by_running_sums_are_the_prefix_sums():
    """DeliveryRatio's window counts, batch after batch (some shorter than the window, some longer)."""
    from coordinator.recording._scene import _window_sums

    rng = np.random.default_rng(SEED)
    W, E = 7, 13
    kept = np.zeros((0, 2, E), dtype=bool)
    for B in [1, 3, 12, 2, 7, 1, 20]:
        hist = np.concatenate([kept, rng.random((B, 2, E)) < 0.6])
        cs = np.concatenate([np.zeros((1, 2, E)), np.cumsum(hist, axis=0)], axis=0)
        ends = np.arange(len(kept) + 1, len(hist) + 1)
        starts = np.maximum(0, ends - W)
        nom, got = _window_sums(hist, len(kept), W)
        np.testing.assert_array_equal(nom, cs[ends, 0] - cs[starts, 0])
        np.testing.assert_array_equal(got, cs[ends, 1] - cs[starts, 1])
        kept = hist[-(W - 1):]
