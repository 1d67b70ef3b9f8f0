"""The exact pruned diameters and E_LIC of large swarms (swarm/_metrics.py `_pruned_max`) against the all-pairs
rule they replace above `ALL_PAIRS_MAX_N` agents, copied here as the oracle: on every built-in scenario's
reference run (the pruned path forced at the scenario's own N) and on larger random swarms."""

from __future__ import annotations

import numpy as np
import pytest

from sim_world import run_reference
from swarm import _metrics
from swarm import metrics as M
from swarm.lie import SE2, SE3, SO3, Rn
from swarm.report import error_series
from swarm.scenario import builtin_scenarios, load_scenario

SEED = 20261218


# -- the all-pairs oracle: every pair (k, j), as the metrics computed them for every N ----------------------------
def _oracle_diam(x: np.ndarray, w) -> np.ndarray:
    xs = x if w is None else x * w
    d = xs[..., :, None, :] - xs[..., None, :, :]
    return np.sqrt(np.max(np.sum(d * d, axis=-1), axis=(-2, -1)))


def _oracle_lic(G, g: np.ndarray, xi: np.ndarray, w) -> np.ndarray:
    xr = G.Ad_apply(g, xi)
    A = G.Ad(G.inverse(g))
    if w is not None:
        A = A * w[:, None]
    P = A @ np.swapaxes(xr, -1, -2)[..., None, :, :]  # P[.., k, :, j] = W Ad_{g_k}⁻¹ ξ^r_j
    n = xi.shape[-2]
    diag = np.arange(n)
    own = np.moveaxis(P[..., diag, :, diag], 0, -2)[..., None]
    return np.sqrt(np.max(np.sum((own - P) ** 2, axis=-2), axis=(-2, -1)))


def _oracle_phase(G, g, phases):
    v = np.arctan2(g[..., 1, 0], g[..., 0, 0]) - phases
    d = v[..., None, :] - v[..., :, None]
    return np.max(np.abs((d + np.pi) % (2.0 * np.pi) - np.pi), axis=(-2, -1))


def _close(got, want, what):
    scale = max(1.0, float(np.nanmax(np.abs(want)))) if np.isfinite(want).any() else 1.0
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-13 * scale, err_msg=what)


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_the_pruned_errors_equal_the_all_pairs_ones_on_every_builtin_scenario(name, monkeypatch):
    """Every error series of a built-in scenario's reference run, with the pruned path forced at its own N, equals
    the all-pairs series (the path the scenario takes at its size), to rounding."""
    sc = load_scenario(name, duration_s=min(3.0, load_scenario(name).duration_s))
    tr = run_reference(sc)
    want = error_series(sc, tr)
    monkeypatch.setattr(_metrics, "ALL_PAIRS_MAX_N", 1)
    got = error_series(sc, tr)
    assert got.keys() == want.keys()
    print(f"{name}: N = {sc.n_agents}, {len(tr.t)} samples, series {sorted(got)}")
    for key in want:
        _close(got[key], want[key], f"{name}: {key}")


@pytest.mark.parametrize("G", [SO3, SE2, SE3])
def test_the_pruned_diameter_and_e_lic_equal_the_oracle_on_a_large_swarm(G):
    """N = 300 agents, spread from wide to nearly converged (scales 1 to 1e-9), L = 2.5 m on SE(n)."""
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED}, {G.name}")
    n, L = 300, 2.5
    w = _metrics._weights(G, L)
    for scale in (1.0, 1e-3, 1e-9):
        g = G.exp(2.0 * rng.normal(size=(2, n, G.dim)))  # positions metres apart, any rotation
        xi = 0.4 + scale * rng.normal(size=(2, n, G.dim))
        _close(M.e_ric(G, xi, length_scale_m=L), _oracle_diam(xi, w), f"E_RIC at scale {scale}")
        _close(M.e_lic(G, g, xi, length_scale_m=L), _oracle_lic(G, g, xi, w), f"E_LIC at scale {scale}")


def test_the_pruned_diameter_follows_the_all_pairs_rule_on_nan_and_single_outliers():
    rng = np.random.default_rng(SEED)
    x = rng.normal(size=(3, 200, 3))
    x[1, 17, 2] = np.nan
    x[2, 5] *= 1e6  # one far outlier: the bound of everyone else is then far below it
    got = M.e_ric(SO3, x)
    assert np.isnan(got[1])
    _close(got[[0, 2]], _oracle_diam(x[[0, 2]], None), "outlier")


def test_the_phase_pattern_error_of_a_large_swarm_equals_all_pairs():
    rng = np.random.default_rng(SEED)
    n = 257
    theta = rng.uniform(-np.pi, np.pi, size=(4, n))
    theta[1] = np.linspace(0, 2 * np.pi, n, endpoint=False) + 1e-7 * rng.normal(size=n)  # near the pattern
    g = SE2.exp(np.stack([np.zeros_like(theta), np.zeros_like(theta), theta], axis=-1))
    phases = np.linspace(0, 2 * np.pi, n, endpoint=False)
    _close(M.phase_pattern_error(SE2, g, phases), _oracle_phase(SE2, g, phases), "phase pattern")


def _oracle_formation(G, g, h):
    e = G.log(G.inverse(G.inverse(h)[None, :, None] @ h[None, None, :])
              @ (G.inverse(g)[:, :, None] @ g[:, None, :]))  # (T, k, j, n)
    return np.sqrt(np.max(np.sum(e * e, axis=-1), axis=(-2, -1)))


@pytest.mark.parametrize("G", [SO3, Rn.of(3)], ids=["SO3", "R3"])
def test_the_formation_error_of_a_large_swarm_equals_all_pairs(G):
    """N = 200 agents from anywhere (rotations up to π apart) to nearly in formation (1e-9)."""
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED}, {G.name}")
    n = 200
    h = G.exp(rng.normal(size=(n, G.dim)))
    for scale in (3.0, 1e-3, 1e-9):
        g = G.exp(scale * rng.normal(size=(2, n, G.dim))) @ h[None]  # x = g h⁻¹ spread by `scale`
        _close(M.formation_error(G, g, h), _oracle_formation(G, g, h), f"E_formation at scale {scale}")


def test_agent_lists_read_as_ranges_and_counts_at_any_n():
    from swarm.text import agents_text

    assert agents_text([0, 1, 2, 7], 10) == "agents 0–2, 7"
    assert agents_text(range(10_000), 10_000) == "all 10,000 agents"
    assert agents_text([3]) == "agent 3" and agents_text([]) == "none" and agents_text([4, 5]) == "agents 4, 5"
    line = agents_text(range(0, 10_000, 2), 10_000)
    assert line == "agents 0, 2, 4, 6, 8, 10, 12, 14, … (5,000 in all, in 5,000 runs)" and len(line) < 80
