"""The per-message and small-batch fast paths against the general forms they stand in for.

An agent process computes one agent with a few in-edges, and checks and authenticates every message it hears:
there the Lie operations run element by element over Python floats, the edge sums reduce in place, the pose
check reads the message's floats and the HMAC comes from cached hash states. Each must agree with the path it
replaces (the component-major batch path, bincount, LieGroup.validate, hmac.new)."""

from __future__ import annotations

import hashlib
import hmac
import os

import numpy as np
import pytest

import swarm._channels as channels
import swarm._lie as lie
from swarm._channels import Channel, channels_for
from swarm._lie import cross, rotate, rotate_t
from swarm._wire import PoseRows, StateRows, States
from swarm.laws import Neighbourhood
from swarm.lie import SE2, SE3, SO3
from topology._channel import LinkModel, LinkParams, uniform

SEED = 20261213
GROUPS = [SO3, SE2, SE3]
SIZES = [(), (1,), (3,), (2, 2), (lie._PER_ELEMENT_MAX,)]


def _both_paths(monkeypatch, fn):
    """fn() on the per-element path and on the component-major path."""
    small = fn()
    monkeypatch.setattr(lie, "_PER_ELEMENT_MAX", 0)
    large = fn()
    monkeypatch.undo()
    return small, large


@pytest.mark.parametrize("G", [SE2, SE3], ids=lambda G: G.name)
@pytest.mark.parametrize("n_pairs", [1, 3, lie._PER_ELEMENT_MAX], ids=str)
def test_per_element_relative_poses_are_the_batch_path_bit_for_bit(G, n_pairs, monkeypatch):
    """λ = g_k⁻¹ g_j element by element rounds as the entry-by-entry path: the reference and an agent agree."""
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED}")
    g = G.exp(3.0 * rng.standard_normal((8, G.dim)))
    k, j = rng.integers(0, 8, n_pairs), rng.integers(0, 8, n_pairs)
    for name, op in {"relative_at": lambda: G.relative_at(g, k, j), "relative": lambda: G.relative(g[k], g[j]),
                     "relative, one k": lambda: G.relative(g[k[0]], g[j])}.items():
        small, large = _both_paths(monkeypatch, op)
        assert small.shape == large.shape == (n_pairs, G.matrix_dim, G.matrix_dim), name
        np.testing.assert_array_equal(small, large, err_msg=name)
    np.testing.assert_allclose(G.relative(g[k], g[j]), np.linalg.inv(g[k]) @ g[j], atol=1e-12)


@pytest.mark.parametrize("G", GROUPS, ids=lambda G: G.name)
@pytest.mark.parametrize("lead", SIZES, ids=str)
def test_per_element_ops_equal_the_batch_path(G, lead, monkeypatch):
    rng = np.random.default_rng(SEED)
    x = rng.standard_normal((*lead, G.dim))
    y = rng.standard_normal((*lead, G.dim))
    # angles across the Taylor switch of the closed forms, and exactly zero
    x[..., -1] *= np.geomspace(1e-7, 3.0, max(1, x[..., -1].size)).reshape(x[..., -1].shape)
    if lead:
        x.reshape(-1, G.dim)[0] = 0.0
    g = G.exp(rng.standard_normal((*lead, G.dim)))
    ops = {"exp": lambda: G.exp(x), "inverse": lambda: G.inverse(g), "Ad_apply": lambda: G.Ad_apply(g, y),
           "Ad_inv_apply": lambda: G.Ad_inv_apply(g, y), "coad": lambda: G.coad(x, y),
           "bracket": lambda: G.bracket(x, y)}
    for name, op in ops.items():
        small, large = _both_paths(monkeypatch, op)
        assert small.shape == large.shape, name
        np.testing.assert_allclose(small, large, rtol=0, atol=1e-13, err_msg=name)
    # against the plain matrix forms
    np.testing.assert_allclose(G.inverse(g), np.linalg.inv(g), atol=1e-12)
    np.testing.assert_allclose(G.Ad_apply(g, y), np.einsum("...ij,...j->...i", G.Ad(g), y), atol=1e-12)
    np.testing.assert_allclose(G.coad(x, y), np.einsum("...ji,...j->...i", G.ad(x), y), atol=1e-12)


def test_per_element_ops_broadcast_like_the_batch_path(monkeypatch):
    rng = np.random.default_rng(SEED)
    g = SE3.exp(rng.standard_normal(6))
    y = rng.standard_normal((4, 6))
    small, large = _both_paths(monkeypatch, lambda: SE3.Ad_apply(g, y))
    assert small.shape == (4, 6)
    np.testing.assert_allclose(small, large, atol=1e-13, rtol=0)
    R, v = SO3.exp(rng.standard_normal((3, 3))), rng.standard_normal((3, 3))
    np.testing.assert_allclose(rotate(R, v), np.einsum("...ij,...j->...i", R, v), atol=1e-14)
    np.testing.assert_allclose(rotate_t(R, v), np.einsum("...ji,...j->...i", R, v), atol=1e-14)
    R2 = SE2.exp(rng.standard_normal((3, 3)))[:, :2, :2]
    np.testing.assert_allclose(rotate(R2, v[:, :2]), np.einsum("...ij,...j->...i", R2, v[:, :2]), atol=1e-14)
    np.testing.assert_allclose(cross(v, y[:3, :3]), np.cross(v, y[:3, :3]), atol=1e-14)


@pytest.mark.parametrize("n_edges", range(0, 8))
@pytest.mark.parametrize("shape", [(), (3,), (6,), (3, 3)], ids=str)
def test_one_agent_edge_sum_is_bincount_bit_for_bit(n_edges, shape):
    """An agent (N = 1) reduces its in-edges in place; the reference's bincount adds in the same order."""
    vals = np.random.default_rng(n_edges).standard_normal((n_edges, *shape)) * 10.0 ** np.arange(n_edges).reshape(
        -1, *([1] * len(shape)))
    nb = Neighbourhood(1, np.zeros(n_edges, dtype=np.intp), np.zeros((n_edges, 3, 3)), np.zeros((n_edges, 3)))
    many = Neighbourhood(2, np.zeros(n_edges, dtype=np.intp), np.zeros((n_edges, 3, 3)), np.zeros((n_edges, 3)))
    np.testing.assert_array_equal(nb.sum(vals), many.sum(vals)[:1])
    assert nb.sum(vals).shape == (1, *shape)


@pytest.mark.parametrize("G", [*GROUPS, lie.Rn.of(2)], ids=lambda G: G.name)
def test_message_pose_check_agrees_with_validate(G):
    ch = channels_for(G, n_agents=4, aux_dim=G.dim)
    check = ch["poses"].check
    rng = np.random.default_rng(SEED)
    d = G.matrix_dim
    cases = [G.random(rng) for _ in range(20)] + [G.identity()]
    for g in list(cases):  # perturbations on both sides of the tolerance, reflections
        for eps in (1e-8, 1e-3):
            b = g.copy()
            b[0, 0] += eps
            cases.append(b)
            b = g.copy()
            b[-1, 0] += eps
            cases.append(b)
        if G.space_dim:
            b = g.copy()
            b[: G.space_dim, 0] *= -1.0
            cases.append(b)
    for g in cases:
        try:
            G.validate(g)
            want = None
        except ValueError:
            want = "invalid pose"
        if G.space_dim == 0 and want and np.abs(g[-1] - np.eye(d)[-1]).max() <= 1e-6:
            want = None  # R^n: the message check looks at the last row only, as it always did
        got = check(PoseRows(0, 0.0, np.array([0]), g[None]))
        assert got == want, g


def test_hmac_tags_are_hmac_sha256():
    for n in (16, 32, 64, 65, 100):
        secret = os.urandom(n)
        ch = Channel(States, secret=secret)
        for key in ("", "swarm/r/block/3-3/state", "k" * 300):
            for size in (0, 1, 63, 64, 200, 4000):
                body = os.urandom(size)
                want = hmac.new(secret, key.encode() + b"\0" + body, hashlib.sha256).digest()[:16]
                assert ch._tag(key, body) == want
                assert ch._tag(key, body) == want  # from the cached state, twice


# Tags of the wire as it is: a signer and a verifier of different versions must agree byte for byte.
FIXED_TAGS = [
    (bytes(range(16)), "lieswarm/run1/agent/3/state", b"\x93\x01\x02\x03", "870b8e31d8faebc65f12d86479858f6e"),
    (bytes(range(16)), "lieswarm/run1/agent/3/state", b"", "dccde265987e5c9f3f7cc51b29959298"),
    (bytes(range(100)), "k" * 100, b"body", "00d0cd3da4c60953d067869873e3eff8"),  # secret and key > one block
    (bytes.fromhex("5a" * 32), "lieswarm/r\u00e9/x", bytes(1000), "deaf79946052ae71fbc6ef3baaf39322"),
]


@pytest.mark.parametrize(("secret", "key", "body", "tag"), FIXED_TAGS)
def test_hmac_tags_match_fixed_vectors(secret, key, body, tag):
    assert hmac.new(secret, key.encode() + b"\0" + body, "sha256").digest()[:16].hex() == tag
    ch = Channel(States, secret=secret)
    assert ch._tag(key, body).hex() == tag and ch._tag(key, body).hex() == tag  # fresh, then cached
    other = Channel(States, secret=secret)
    for i in range(channels._KEY_CACHE_MAX + 1):  # the cache full: further keys are computed each time, as right
        other._tag(f"filler/{i}", b"")
    assert key not in other._macs and other._tag(key, body).hex() == tag
    assert ch._tag(key + "x", body).hex() != tag and ch._tag(key, body + b"x").hex() != tag


def test_non_finite_values_are_rejected_even_when_the_sum_overflows():
    ch = channels_for(SO3, n_agents=4, aux_dim=3)["states"]
    g = np.eye(3)[None]
    for aux, ok in (((1e308, 1e308, 0.0), True), ((np.nan, 0.0, 0.0), False), ((np.inf, -np.inf, 0.0), False),
                    ((1e308, 1e308, np.inf), False)):
        rows = StateRows(0, 0.0, 0, np.array([1]), np.array([0]), g, np.array([aux]), np.zeros((1, 3)))
        assert (ch.decode(ch.encode(rows, key="")) is not None) == ok, aux


def test_a_lossless_link_decides_as_the_full_draw_would():
    for params in (LinkParams(), LinkParams(delay_ms=20.0, jitter_ms=5.0), LinkParams(delay_ms=7.0)):
        model = LinkModel(params, 1234, 2, 5)
        for i in range(200):
            d = model.decide(i, t_send_s=0.02 * i)
            assert d.delivered and d.reason is None
            assert d.delay_s == model._delay_s(i)
            assert uniform(1234, 2, 5, i, 1) >= params.loss  # what the skipped draw would have decided


def test_realtime_freshness_is_one_rule_for_single_and_hosted_agents():
    from topology import is_fresh

    kw = {"timeout_s": 0.25, "dt_s": 0.05}  # 0.25 s = 5 ticks
    now = 10_000_000_000
    assert is_fresh(now, now - 200_000_000, 100, 96, **kw)
    assert not is_fresh(now, now - 300_000_000, 100, 99, **kw)  # heard too long ago
    # after a stall, an old state that only just arrived is still old in sim time
    assert not is_fresh(now, now, 100, 94, **kw)
    # a hosted block judges every link at once, with the same answers
    rx = np.array([now - 200_000_000, now - 300_000_000, now])
    st = np.array([96, 99, 94])
    np.testing.assert_array_equal(is_fresh(now, rx, 100, st, **kw), [True, False, False])


def test_a_run_whose_last_tick_has_no_live_agent_is_judged_on_the_last_agents_alive():
    """A world can take one more tick after every agent has left (their tokens go at the stop before the world
    hears it): the report judges the agents that were there last, not an empty swarm."""
    from swarm.report import convergence_report, error_series
    from swarm.scenario import load_scenario
    from swarm.trajectory import Trajectory

    sc = load_scenario("se2-steering-switch", n_agents=4)  # under-actuated: it has a max V_k
    G, law, T = sc.lie_group(), sc.build_law(), 5
    alive = np.ones((T, 4), dtype=bool)
    alive[-1] = False
    tr = Trajectory(t=np.arange(T) * sc.dt_s, g=np.tile(G.identity(), (T, 4, 1, 1)), xi=np.zeros((T, 4, G.dim)),
                    aux=np.zeros((T, 4, law.aux_dim)), adjacency=np.zeros((T, 4, 4), np.uint8), group=G.name,
                    law=law.name, dt_s=sc.dt_s, alive=alive)
    assert tr.survivors().tolist() == [0, 1, 2, 3]  # judged on who was there last
    series = error_series(sc, tr)
    assert len(series["max V_k"]) == T and np.isfinite(series["max V_k"][:-1]).all()
    convergence_report(sc, tr)  # and the report is written
    tr.alive[:] = False  # a run nobody was ever alive in: judged on everyone, without a crash
    error_series(sc, tr)
