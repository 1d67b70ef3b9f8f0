"""The convergence report of a large swarm from bounded series (swarm/_bounds.py, `BoundedSeries`): the bounds hold
for the exact floats, and the report read from them is the report of the full arrays, figure for figure and
character for character, while evaluating the pairwise maxima exactly at a few samples only."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from sim_world import run_reference
from swarm import _bounds as B
from swarm import _metrics, _report
from swarm import metrics as M
from swarm.lie import SE2, SE3, SO3, Rn
from swarm.scenario import builtin_scenarios, load_scenario

SEED = 20261218


def _array_report(sc, tr, monkeypatch):
    """The report with every series a full array (the pairwise maxima at every sample)."""
    with monkeypatch.context() as m:
        whole = _report._error_series
        m.setattr(_report, "_error_series", lambda sc, traj, bounded: whole(sc, traj, bounded=False))
        return _report.convergence_report(sc, tr)


def _same_report(lazy, full, what):
    # repr: every float to the last bit, and NaN equal to NaN
    assert repr(lazy.rows) == repr(full.rows), what
    assert lazy.text == full.text, what
    assert repr(lazy.to_dict()) == repr(full.to_dict()), what
    assert (lazy.coordinated, lazy.t_coordinated_s) == (full.coordinated, full.t_coordinated_s), what


# One built-in scenario for each kind of error series the report builds (every aux kind, Theorem 1's E_TC on SE(2),
# a formation on SO(3), the splay's E_centre_m and phase error); the synthetic swarms below cover the groups and
# the non-finite cases.
BUILTINS = ("tc-general-se2-ring", "lic-se2-ring", "tc-biinvariant-se2-ring", "se2-steering-switch",
            "se2-circle-estimator-switch", "formation-so3-polygon-ring", "splay-se2-pattern-ring")


def test_the_sampled_builtins_cover_every_aux_kind():
    kinds = {load_scenario(n).build_law().aux_kind for n in BUILTINS}
    assert kinds >= {"eta_l", "eta_r", "abg", "centre"}, kinds
    assert set(BUILTINS) <= set(builtin_scenarios())


@pytest.mark.parametrize("name", BUILTINS)
def test_the_bounded_report_equals_the_array_report_on_builtin_scenarios(name, monkeypatch):
    """A built-in scenario's reference run at its full length (so its errors cross the thresholds), with the
    bounded path forced at its own N: the same rows, text, summary block and verdict as the arrays."""
    sc = load_scenario(name, record_every=20)
    tr = run_reference(sc)
    monkeypatch.setattr(_metrics, "ALL_PAIRS_MAX_N", 1)
    lazy, full = _report.convergence_report(sc, tr), _array_report(sc, tr, monkeypatch)
    print(f"{name}: N = {sc.n_agents}, {len(tr.t)} samples, t_eps {lazy.t_coordinated_s}")
    _same_report(lazy, full, name)


def _swarm(G, *, n, T, dt_s, decay, plateau, wobble, seed):
    """Poses metres apart (fixed), right velocities c + s(t)·δ_k with s = e^{−decay·t}·(1 + wobble·sin 3t) + plateau:
    E_LIC ∝ s(t); E_RIC stalls at diam{Ad_{g_k}⁻¹ c} unless c = 0 (c = 0 here when plateau is 0)."""
    rng = np.random.default_rng(seed)
    t = dt_s * np.arange(T)
    g = np.broadcast_to(G.exp(2.0 * rng.normal(size=(n, G.dim))), (T, n, G.matrix_dim, G.matrix_dim)).copy()
    s = np.exp(-decay * t) * (1.0 + wobble * np.sin(3.0 * t)) + plateau
    c = 0.4 * np.ones(G.dim) if plateau else np.zeros(G.dim)
    xr = c + s[:, None, None] * rng.normal(size=(1, n, G.dim))
    return t, g, G.Ad_inv_apply(g, xr)


def _series(G, g, xi, L, *, bounded):
    if bounded:
        ric, lic = B.e_ric_bounded(G, xi, length_scale_m=L), B.e_lic_bounded(G, g, xi, length_scale_m=L)
        return {"E_RIC": ric, "E_LIC": lic, "E_TC": M.BoundedSeries.maximum(ric, lic)}
    ric, lic = M.e_ric(G, xi, length_scale_m=L), M.e_lic(G, g, xi, length_scale_m=L)
    return {"E_RIC": ric, "E_LIC": lic, "E_TC": np.maximum(ric, lic)}


CASES = {  # name: (decay 1/s, plateau, wobble, samples made non-finite: (sample, agent, value))
    "converges": (1.5, 0.0, 0.0, ()),
    "stalls": (0.5, 2e-3, 0.0, ()),
    "straddles eps": (0.9, 0.0, 0.95, ()),
    "nan and inf inside": (1.5, 0.0, 0.0, ((40, 3, np.nan), (41, 7, np.inf), (60, 0, -np.inf))),
    "nan at the end": (1.5, 0.0, 0.0, ((-1, 5, np.nan),)),
}


@pytest.mark.parametrize("G", [SO3, SE2, SE3, Rn.of(3)], ids=lambda G: G.name)
@pytest.mark.parametrize("case", sorted(CASES))
def test_the_bounded_table_equals_the_array_table_on_a_large_swarm(G, case):
    """N = 300 agents (above ALL_PAIRS_MAX_N), 200 samples, L = 2.5 m: the convergence table, t_eps and rate of the
    bounded series are the arrays' to the last bit, NaN and inf included."""
    assert 300 > _metrics.ALL_PAIRS_MAX_N
    decay, plateau, wobble, bad = CASES[case]
    print(f"seed {SEED}, {G.name}, {case}")
    t, g, xi = _swarm(G, n=300, T=200, dt_s=0.05, decay=decay, plateau=plateau, wobble=wobble, seed=SEED)
    for i, k, v in bad:
        xi[i, k, 0] = v
    with np.errstate(invalid="ignore", over="ignore"):
        full = _series(G, g, xi, 2.5, bounded=False)
        lazy = _series(G, g, xi, 2.5, bounded=True)
        for name in full:
            e = lazy[name]
            for eps in (1e-2, 1e-3, 3e-3):
                assert repr(M.t_eps(t, e, eps)) == repr(M.t_eps(t, full[name], eps)), (name, eps)
                assert repr(M.t_eps(t, e, eps, interpolate=False)) == repr(
                    M.t_eps(t, full[name], eps, interpolate=False)), (name, eps)
            for hi, lo in ((1e-2, 1e-5), (1e-1, 1e-3)):
                assert repr(M.rate(t, e, hi=hi, lo=lo)) == repr(M.rate(t, full[name], hi=hi, lo=lo)), (name, hi)
        table = M.convergence_table({k: (t, v) for k, v in lazy.items()}, eps=(1e-2, 1e-3))
        want = M.convergence_table({k: (t, v) for k, v in full.items()}, eps=(1e-2, 1e-3))
    assert repr(table) == repr(want)
    assert M.format_table(table) == M.format_table(want)
    for name, e in lazy.items():  # the bounds hold wherever the sample was evaluated
        for i in e._values:
            v = full[name][i]
            assert np.isnan(v) or e.lo[i] <= v <= e.hi[i], (name, i, e.lo[i], v, e.hi[i])


@pytest.mark.parametrize("G", [SO3, SE2, SE3], ids=lambda G: G.name)
def test_the_bounds_hold_at_every_sample_and_are_tight_far_from_coordination(G):
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED}, {G.name}")
    _, g, xi = _swarm(G, n=400, T=30, dt_s=0.2, decay=1.0, plateau=0.0, wobble=0.0, seed=SEED)
    g = G.exp(3.0 * rng.normal(size=(*g.shape[:2], G.dim)))  # poses changing from sample to sample
    for L in (1.0, 0.3):
        for e, want in ((B.e_lic_bounded(G, g, xi, length_scale_m=L), M.e_lic(G, g, xi, length_scale_m=L)),
                        (B.e_ric_bounded(G, xi, length_scale_m=L), M.e_ric(G, xi, length_scale_m=L))):
            assert np.all(e.lo <= want) and np.all(want <= e.hi)
            assert np.all(e.lo > 0.2 * want)  # real pairs: within a few times the maximum
            assert e.n_exact == 0


@pytest.mark.parametrize("G", [SE2, SE3], ids=lambda G: G.name)
def test_the_gain_bound_is_above_the_adjoints_norm(G):
    rng = np.random.default_rng(SEED)
    h = G.exp(5.0 * rng.normal(size=(500, G.dim)))
    for L in (1.0, 2.5, 0.1):
        w = _metrics._weights(G, L)
        A = G.Ad(h) if w is None else G.Ad(h) * w[:, None]
        got = B._gain_bound(np.linalg.norm(G.translation(h), axis=-1), L)
        assert np.all(np.linalg.norm(A, ord=2, axis=(-2, -1)) <= got * (1 + 1e-12))


def test_a_converging_swarm_is_evaluated_exactly_at_a_few_samples(monkeypatch):
    """SE(3), N = 300, 200 samples from far to E_LIC ~ 1e-7: the table needs E(0), E(end), the samples around each
    threshold; the bounds decide the other samples."""
    calls = {"lic": 0, "diam": 0}
    row_lic, row_diam = _metrics._row_lic, _metrics._row_diameter

    def lic(*a):
        calls["lic"] += 1
        return row_lic(*a)

    def diam(*a):
        calls["diam"] += 1
        return row_diam(*a)

    monkeypatch.setattr(_metrics, "_row_lic", lic)
    monkeypatch.setattr(_metrics, "_row_diameter", diam)
    t, g, xi = _swarm(SE3, n=300, T=200, dt_s=0.05, decay=1.6, plateau=0.0, wobble=0.0, seed=SEED)
    series = _series(SE3, g, xi, 2.5, bounded=True)
    rows = M.convergence_table({k: (t, v) for k, v in series.items()}, eps=(1e-2, 1e-3))
    print(f"seed {SEED}: exact evaluations {calls}; {rows}")
    assert all(r.t_eps_s[1e-3] is not None and r.rate_per_s is not None for r in rows)  # every threshold crossed
    assert calls["lic"] <= 40 and calls["diam"] <= 40  # of 200 samples each


def test_the_report_of_a_large_reference_swarm_equals_the_array_report(monkeypatch):
    """A built-in law at N = 150 (above ALL_PAIRS_MAX_N) on a random digraph (the reference swarm): the report the run
    ends with."""
    sc = load_scenario("tc-general-se3-ring", n_agents=150, duration_s=5.0, record_every=5)
    sc = msgspec.structs.replace(sc, graph=msgspec.structs.replace(sc.graph, kind="random", p=0.1))
    tr = run_reference(sc)
    lazy, full = _report.convergence_report(sc, tr), _array_report(sc, tr, monkeypatch)
    print(lazy.text)
    _same_report(lazy, full, sc.name)


def test_a_bounded_series_answers_like_its_array():
    e = np.array([5.0, np.nan, 2e-3, 5e-4, np.inf, 8e-4, 1e-6, 2e-7])
    s = M.BoundedSeries.of(e)
    t = np.arange(len(e)) * 0.1
    for eps in (1e-3, 1e-2, 1e-5, 1e-9):
        assert repr(M.t_eps(t, s, eps)) == repr(M.t_eps(t, e, eps))
    assert repr(M.rate(t, s, hi=1e-2, lo=1e-6)) == repr(M.rate(t, e, hi=1e-2, lo=1e-6))
    assert len(M.BoundedSeries.of([])) == 0 and M.t_eps([], M.BoundedSeries.of([]), 1e-3) is None
    assert (s / 2.0).value(0) == 2.5 and s.value(-1) == 2e-7
    with pytest.raises(ValueError):
        M.BoundedSeries([0.0], [0.0, 1.0], float)
    with pytest.raises(ValueError):
        s / 0.0


def test_reference_trajectory_only_writes_the_trajectory_and_nothing_else(tmp_path, capsys):
    """What the ghost of a live recording runs: the reference's trajectory.npz, no report, exit 0 even when the run
    does not coordinate; with --rrd it is bad usage, not a recording left out."""
    from coordinator import cli
    from swarm.trajectory import Trajectory

    sc = load_scenario("tc-general-se3-ring", duration_s=1.0)  # far from coordinated after 1 s
    path = tmp_path / "sc.toml"
    path.write_text(sc.to_toml())
    assert cli.main(["reference", str(path), "--out", str(tmp_path / "ref"), "--trajectory-only"]) == 0
    out = capsys.readouterr().out
    assert "COORDINATED" not in out and sorted(p.name for p in (tmp_path / "ref").iterdir()) == ["trajectory.npz"]
    tr = Trajectory.load(tmp_path / "ref" / "trajectory.npz")
    np.testing.assert_array_equal(tr.g, run_reference(sc).g)
    with pytest.raises(SystemExit) as exc:
        cli.main(["reference", str(path), "--trajectory-only", "--rrd"])
    assert exc.value.code == 2
