"""The fast paths of the reference swarm against the plain matrix forms they replace.

Small swarms (the world process, N = 6 in the runtime tests) integrate through np.matmul; large ones entry by
entry over component-major arrays. No other test reaches the large path, so it is pinned here: both give the
same pose to round-off, and a component-major pose behaves as an ordinary array."""

from __future__ import annotations

import numpy as np
import pytest

import sim_world._dynamics as dynamics
from sim_world import ReferenceSwarm
from sim_world._dynamics import apply_increment, integrate, orthonormalise
from swarm.laws import Neighbourhood, segment_sum
from swarm.lie import SE2, SE3, SO3, entries, pose_buffer
from swarm.scenario import load_scenario

SEED = 20261213
N_LARGE = 2 * dynamics._MATMUL_BELOW  # above the switch to the entry-by-entry path
GROUPS = [SO3, SE2, SE3]


def _poses(G, n, seed=SEED):
    rng = np.random.default_rng(seed)
    return G.random(rng, (n,)), G.exp(0.05 * rng.standard_normal((n, G.dim)))


@pytest.mark.parametrize("G", GROUPS, ids=lambda G: G.name)
def test_entry_path_equals_matmul_path(G, monkeypatch):
    g, h = _poses(G, N_LARGE)
    fast = apply_increment(G, g, h)
    fast_ortho = orthonormalise(G, g)
    monkeypatch.setattr(dynamics, "_MATMUL_BELOW", 10**9)
    slow = apply_increment(G, g, h)
    np.testing.assert_allclose(fast, slow, atol=1e-15, rtol=0)
    np.testing.assert_allclose(fast_ortho, orthonormalise(G, g), atol=1e-15, rtol=0)
    G.validate(fast)


@pytest.mark.parametrize("G", GROUPS, ids=lambda G: G.name)
def test_orthonormalise_removes_drift_on_both_paths(G, monkeypatch):
    g, _ = _poses(G, N_LARGE)
    k = G.space_dim
    drifted = g.copy()
    drifted[..., :k, :k] *= 1.0 + 1e-8
    for below in (dynamics._MATMUL_BELOW, 10**9):
        monkeypatch.setattr(dynamics, "_MATMUL_BELOW", below)
        R = orthonormalise(G, drifted)[..., :k, :k]
        assert np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(k))) < 1e-14


@pytest.mark.parametrize("G", [SE2, SE3], ids=lambda G: G.name)
def test_relative_at_is_relative_of_gathered_poses(G):
    rng = np.random.default_rng(SEED)
    g = G.random(rng, (50,))
    k, j = rng.integers(0, 50, 200), rng.integers(0, 50, 200)
    lam = G.relative_at(g, k, j)
    np.testing.assert_array_equal(lam, G.relative(g[k], g[j]))
    np.testing.assert_allclose(lam, np.linalg.inv(g[k]) @ g[j], atol=1e-13, rtol=0)


def test_component_major_pose_is_an_ordinary_array():
    g, _ = _poses(SE3, 7)
    buf, view = pose_buffer((7,), 4)
    buf[...] = entries(g, 2)
    assert view.shape == (7, 4, 4)
    np.testing.assert_array_equal(view, g)
    assert view.ravel().tolist() == g.ravel().tolist()
    np.testing.assert_array_equal(view[3], g[3])
    assert np.shares_memory(entries(view, 2), buf)  # read back without a copy
    np.testing.assert_array_equal(SE3.exp(np.zeros((2, 6))), np.broadcast_to(np.eye(4), (2, 4, 4)))


def test_integrate_is_apply_increment_of_exp():
    g, _ = _poses(SE3, N_LARGE)
    xi = np.random.default_rng(SEED).standard_normal((N_LARGE, 6))
    np.testing.assert_array_equal(integrate(SE3, g, xi, dt_s=0.01), apply_increment(SE3, g, SE3.exp(0.01 * xi)))


def test_neighbourhood_sum_is_add_at_bit_for_bit():
    """bincount adds in edge order as np.add.at does: the agent's N = 1 sum rounds as the reference's."""
    rng = np.random.default_rng(SEED)
    dst = np.sort(rng.integers(0, 30, 400))
    vals = rng.standard_normal((400, 6))
    expected = np.zeros((30, 6))
    np.add.at(expected, dst, vals)
    nb = Neighbourhood(30, dst, np.zeros((400, 4, 4)), vals)
    np.testing.assert_array_equal(nb.sum(vals), expected)
    np.testing.assert_array_equal(segment_sum(vals, dst, 30), expected)
    w = rng.uniform(0.0, 1.0, 400)
    np.add.at(weighted := np.zeros((30, 6)), dst, vals * w[:, None])
    np.testing.assert_array_equal(Neighbourhood(30, dst, np.zeros((400, 4, 4)), vals, w).sum(vals), weighted)


@pytest.mark.parametrize("name", ["tc-general-se3-ring", "se2-steering-switch"])
def test_large_reference_step_matches_matmul_path(name, monkeypatch):
    sc = load_scenario(name, n_agents=N_LARGE, duration_s=1.0)
    fast = ReferenceSwarm.from_scenario(sc)
    for _ in range(20):
        fast.step()
    monkeypatch.setattr(dynamics, "_MATMUL_BELOW", 10**9)
    slow = ReferenceSwarm.from_scenario(sc)
    for _ in range(20):
        slow.step()
    np.testing.assert_allclose(fast.g, slow.g, atol=1e-13, rtol=0)
    np.testing.assert_allclose(fast.aux, slow.aux, atol=1e-13, rtol=0)
