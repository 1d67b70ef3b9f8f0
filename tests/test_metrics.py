"""Coordination metrics (docs/math.md#metrics) on constructed records with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.lie import SE2, SE3, SO3, Rn
from swarm.metrics import (
    abg_disagreement,
    abg_inertial,
    convergence_table,
    d_lic,
    d_ric,
    e_lic,
    e_ric,
    e_tc,
    eta_disagreement_left,
    eta_disagreement_right,
    format_table,
    lyapunov_vk,
    monotone_certificate,
    rate,
    reconstruct_xi,
    se2_circle_centres,
    se3_helix,
    se3_helix_from_velocity,
    t_eps,
    weighted_norm,
    xi_right,
)
from topology import tightest_window, uniform_connectivity

GROUPS = [SO3, SE2, SE3, Rn.of(2)]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _brute_e_lic(G, g, xi, weights=None):
    """max_{k,j} ‖ξ^l_k − Ad_{λ_jk} ξ^l_j‖ by explicit loops (the residual form of (L1))."""
    out = np.zeros(g.shape[0])
    for t in range(g.shape[0]):
        for k in range(g.shape[1]):
            for j in range(g.shape[1]):
                lam = G.relative(g[t, k], g[t, j])
                res = xi[t, k] - G.Ad_apply(lam, xi[t, j])
                out[t] = max(out[t], np.linalg.norm(res if weights is None else weights * res))
    return out


# ---------------------------------------------------------------------------------------------------
# Velocity errors


@pytest.mark.parametrize("G", GROUPS, ids=lambda G: G.name)
def test_e_ric_e_lic_zero_exactly_when_coordinated(G, rng):
    T, N = 3, 5
    g = G.random(rng, (T, N))
    same = np.broadcast_to(rng.standard_normal(G.dim), (T, N, G.dim))
    assert np.all(e_ric(G, same) == 0.0)
    eta = rng.standard_normal((T, 1, G.dim))
    compatible = G.Ad_inv_apply(g, np.broadcast_to(eta, (T, N, G.dim)))
    assert np.max(e_lic(G, g, compatible)) < 1e-12
    xi = rng.standard_normal((T, N, G.dim))
    assert np.all(e_ric(G, xi) > 0.1)
    assert np.all(e_lic(G, g, xi) > 0.1)
    if not issubclass(G, Rn):  # on non-abelian groups RIC and LIC are different conditions
        assert np.all(e_lic(G, g, same) > 0.1)
        assert np.all(e_ric(G, compatible) > 0.1)
        assert np.all(e_tc(G, g, same) > 0.1) and np.all(e_tc(G, g, compatible) > 0.1)


@pytest.mark.parametrize("G", [SO3, SE2, SE3], ids=lambda G: G.name)
def test_e_lic_matches_loops_pairs_and_chunks(G, rng):
    T, N = 4, 6
    g = G.random(rng, (T, N))
    xi = rng.standard_normal((T, N, G.dim))
    ref = _brute_e_lic(G, g, xi)
    np.testing.assert_allclose(e_lic(G, g, xi), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_lic(G, g, xi, chunk_mb=1e-6), ref, rtol=1e-12, atol=1e-12)
    allp = np.array([(k, j) for k in range(N) for j in range(N)])
    np.testing.assert_allclose(e_lic(G, g, xi, pairs=allp), ref, rtol=1e-12, atol=1e-12)
    # A subset of pairs can only lower the maximum; one pair equals its own residual.
    one = np.array([[2, 4]])
    lam = G.relative(g[:, 2], g[:, 4])
    np.testing.assert_allclose(
        e_lic(G, g, xi, pairs=one), np.linalg.norm(xi[:, 2] - G.Ad_apply(lam, xi[:, 4]), axis=-1), rtol=1e-12
    )
    if issubclass(G, (SE2, SE3)):  # ‖(v, ω)‖²_W = ‖v‖²/L² + ‖ω‖²: scale the v rows by 1/L
        w = np.r_[np.full(G.space_dim, 0.5), np.ones(G.dim - G.space_dim)]
        ref_w = _brute_e_lic(G, g, xi, weights=w)
        np.testing.assert_allclose(e_lic(G, g, xi, length_scale_m=2.0), ref_w, rtol=1e-12)
        assert np.all(ref_w < ref)
    brute_ric = np.max(np.linalg.norm(xi[:, :, None] - xi[:, None], axis=-1), axis=(1, 2))
    np.testing.assert_allclose(e_ric(G, xi, chunk_mb=1e-6), brute_ric, rtol=1e-14)
    dev = xi - xi.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(e_ric(G, xi, rms=True), np.sqrt(np.mean(np.sum(dev**2, -1), -1)), rtol=1e-14)
    assert np.all(e_ric(G, xi, rms=True) < e_ric(G, xi))


@pytest.mark.parametrize("G", [SO3, SE2, SE3], ids=lambda G: G.name)
def test_frame_independence(G, rng):
    T, N, dt = 6, 4, 0.05
    g0 = G.random(rng, (N,))
    xis = 0.7 * rng.standard_normal((T - 1, N, G.dim))
    g = [g0]
    for i in range(T - 1):
        g.append(g[-1] @ G.exp(dt * xis[i]))
    g = np.stack(g)
    h = G.random(rng)
    hg = h @ g
    xi_g, xi_hg = reconstruct_xi(G, g, dt), reconstruct_xi(G, hg, dt)
    np.testing.assert_allclose(e_ric(G, xi_hg), e_ric(G, xi_g), rtol=1e-9)
    np.testing.assert_allclose(e_lic(G, hg[:-1], xi_hg), e_lic(G, g[:-1], xi_g), rtol=1e-9)
    np.testing.assert_allclose(e_lic(G, hg[:-1], xi_hg, rms=True), e_lic(G, g[:-1], xi_g, rms=True), rtol=1e-9)
    inv = eta_disagreement_right(G, hg[:-1], xi_hg, invariant=True)
    np.testing.assert_allclose(inv, eta_disagreement_right(G, g[:-1], xi_g, invariant=True), rtol=1e-9)
    if issubclass(G, (SE2, SE3)):  # the absolute diam{ξ^r} does move with the frame
        absolute = eta_disagreement_right(G, hg[:-1], xi_hg)
        assert np.max(np.abs(absolute - eta_disagreement_right(G, g[:-1], xi_g))) > 1e-3


def test_weighted_norm_and_xi_right(rng):
    x = np.array([2.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    assert weighted_norm(SE3, x, length_scale_m=2.0) == pytest.approx(math.sqrt(2.0))
    assert weighted_norm(SE3, x) == pytest.approx(math.sqrt(5.0))
    assert weighted_norm(SO3, np.array([3.0, 4.0, 0.0]), length_scale_m=10.0) == pytest.approx(5.0)
    # L scales only the linear part, so E_RIC of a pure translation-velocity spread halves with L = 2.
    xi = np.zeros((1, 2, 3))
    xi[0, 1] = (1.0, 0.0, 0.0)
    assert e_ric(SE2, xi, length_scale_m=2.0)[0] == pytest.approx(0.5)
    g = SE3.random(rng, (3,))
    xi = rng.standard_normal((3, 6))
    np.testing.assert_allclose(SE3.hat(xi_right(SE3, g, xi)), g @ SE3.hat(xi) @ np.linalg.inv(g), atol=1e-12)


@pytest.mark.parametrize("G", [SO3, SE2, SE3], ids=lambda G: G.name)
def test_reconstruct_xi_exact_for_piecewise_constant(G, rng):
    T, N = 40, 3
    dt = rng.uniform(0.01, 0.1, T - 1)
    xi = rng.standard_normal((T - 1, N, G.dim))
    g = [G.random(rng, (N,))]
    for i in range(T - 1):
        g.append(g[-1] @ G.exp(dt[i] * xi[i]))
    g = np.stack(g)
    rec = reconstruct_xi(G, g, dt)
    assert rec.shape == (T - 1, N, G.dim)
    np.testing.assert_allclose(rec, xi, atol=1e-9)
    h = 0.05
    np.testing.assert_allclose(reconstruct_xi(G, g[:2], h), xi[:1] * dt[0] / h, atol=1e-9)


# ---------------------------------------------------------------------------------------------------
# Pose-based window tests


def test_d_lic_d_ric_separate_lic_from_ric(rng):
    G, T, N, dt, W = SE3, 30, 4, 0.05, 10
    g0 = G.random(rng, (N,))
    eta = np.array([0.3, -0.2, 0.5, 0.4, 0.1, 0.9])
    times = dt * np.arange(T)[:, None]
    step = G.exp(times * eta)  # (T, 6) -> (T, 4, 4)
    lic = step[:, None] @ g0[None]  # common ξ^r: g_k(t) = exp(tη) g_k(0), λ_jk frozen
    ric = g0[None] @ step[:, None]  # common ξ^l: g_k(t) = g_k(0) exp(tη), ρ_jk frozen
    n_starts = T - W
    assert d_lic(G, lic, window_steps=W).shape == (n_starts,)
    assert np.max(d_lic(G, lic, window_steps=W)) < 1e-10
    assert np.max(d_ric(G, ric, window_steps=W)) < 1e-10
    assert np.min(d_ric(G, lic, window_steps=W)) > 1e-2
    assert np.min(d_lic(G, ric, window_steps=W)) > 1e-2
    full = d_lic(G, ric, window_steps=W)
    end = d_lic(G, ric, window_steps=W, endpoint_only=True)
    assert np.all(end <= full + 1e-15)
    np.testing.assert_allclose(d_lic(G, ric, window_steps=W, stride_steps=3), full[::3])
    # Only pair (0 -> 1) by hand at the endpoint.
    lam = G.relative(ric[:, 1], ric[:, 0])
    by_hand = np.linalg.norm(G.log(G.inverse(lam[:-W]) @ lam[W:]), axis=-1)
    np.testing.assert_allclose(d_lic(G, ric, window_steps=W, endpoint_only=True, pairs=[[1, 0]]), by_hand, rtol=1e-12)
    assert d_lic(G, ric[:W], window_steps=W).shape == (0,)


# ---------------------------------------------------------------------------------------------------
# Auxiliary disagreement, certificate, Lyapunov


def test_eta_disagreement(rng):
    G, T, N = SE3, 2, 5
    g = G.random(rng, (T, N))
    eta_r = rng.standard_normal(6)
    eta_l = G.Ad_inv_apply(g, np.broadcast_to(eta_r, (T, N, 6)))
    assert np.max(eta_disagreement_right(G, g, eta_l)) < 1e-12
    assert np.min(eta_disagreement_left(eta_l)) > 0.1
    eta_l[:, 3] += np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    # Only agent 3 differs, by Ad_{g_3}(0.3 e3) in the world frame.
    expect = np.linalg.norm(G.Ad_apply(g[:, 3], np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])), axis=-1)
    np.testing.assert_allclose(eta_disagreement_right(G, g, eta_l), expect, rtol=1e-12)
    same = np.broadcast_to(eta_r, (T, N, 6))
    assert np.all(eta_disagreement_left(same, G=G) == 0.0)


@pytest.mark.parametrize("G", [SE2, SE3], ids=lambda G: G.name)
def test_abg_disagreement_zero_iff_inertial_agree(G, rng):
    T, N = 2, 4
    g = G.random(rng, (T, N))
    R, r = G.rotation(g), G.translation(g)
    Rt = np.swapaxes(R, -1, -2)
    d = G.space_dim
    a_r = rng.standard_normal(1 if G is SE2 else 3)
    b_r, c_r = rng.standard_normal(d), rng.standard_normal(d)

    def body(x):
        return np.einsum("...ij,...j->...i", Rt, x)

    alpha = np.broadcast_to(a_r, (T, N, len(a_r))) if G is SE2 else body(np.broadcast_to(a_r, (T, N, 3)))
    beta = body(b_r - r)
    gamma = body(np.broadcast_to(c_r, (T, N, d)))
    aux = np.concatenate([alpha, beta, gamma], axis=-1)
    _, br, _ = abg_inertial(G, g, aux)
    np.testing.assert_allclose(br, np.broadcast_to(b_r, br.shape), atol=1e-12)
    dis = abg_disagreement(G, g, aux)
    assert set(dis) == {"alpha", "beta", "gamma"}
    assert all(np.max(v) < 1e-12 for v in dis.values())
    aux[:, 1, len(a_r)] += 0.25  # shift agent 1's β along its body x-axis: β^r moves by 0.25
    dis = abg_disagreement(G, g, aux)
    np.testing.assert_allclose(dis["beta"], 0.25, rtol=1e-12)
    assert np.max(dis["alpha"]) < 1e-12 and np.max(dis["gamma"]) < 1e-12


def _switch_adjacency(*, dt_s: float = 0.01, periods: int = 3, n: int = 6) -> np.ndarray:
    """`switch` (docs/math.md#uniform-connectivity): ring k→k+1 and chords k→k+3 (k even); class k mod 3 of the
    source on alone for 1 s."""
    edges = [(k, (k + 1) % n) for k in range(n)] + [(k, (k + 3) % n) for k in range(0, n, 2)]
    per_unit = round(1.0 / dt_s)
    a = np.zeros((3 * periods * per_unit, n, n), dtype=np.int8)
    for step in range(a.shape[0]):
        cls = (step // per_unit) % 3
        for src, dst in edges:
            if src % 3 == cls:
                a[step, dst, src] = 1  # a[t, k, j] = 1 iff j ⇝ k
    return a


def test_monotone_certificate_on_switching_consensus(rng):
    a = _switch_adjacency(periods=2).astype(float)
    x = rng.standard_normal((6, 3))
    h = 0.01
    traj = [x]
    for step in range(a.shape[0]):
        L = np.diag(a[step].sum(axis=1)) - a[step]
        x = x - h * (L @ x)
        traj.append(x)
    traj = np.stack(traj)
    assert monotone_certificate(traj) <= 1e-12
    assert np.ptp(traj[-1], axis=0).max() < np.ptp(traj[0], axis=0).max()
    spread = traj.copy()
    spread[5:, 0, 0] += 10.0  # one agent leaves the hull: max_k rises
    assert monotone_certificate(spread) == pytest.approx(10.0 + traj[5, 0, 0] - traj[4, :, 0].max(), abs=1e-9)


def test_lyapunov_vk_steering():
    a = np.array([1.0, 0, 0, 0, 0, 0])
    B = np.vstack([np.zeros((3, 3)), np.eye(3)])
    eta = np.array([[1.0, 0.0, 0.0, 0.3, -2.0, 4.0], [1.5, -0.5, 2.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(lyapunov_vk(eta, a, B), [0.0, 0.5 * (0.25 + 0.25 + 4.0)], atol=1e-15)


# ---------------------------------------------------------------------------------------------------
# Limit geometry


@pytest.mark.parametrize("omega", [0.5, -0.8])
def test_se2_common_circle(omega, rng):
    N = 7
    s = np.array([1.0, -2.0])
    rho = 1.0 / abs(omega)
    phi = rng.uniform(-np.pi, np.pi, N)
    r = s + rho * np.stack([np.cos(phi), np.sin(phi)], -1)
    theta = phi + np.sign(omega) * np.pi / 2  # unit speed tangent, turning towards the centre
    g = SE2.from_parts(
        np.stack([np.stack([np.cos(theta), -np.sin(theta)], -1), np.stack([np.sin(theta), np.cos(theta)], -1)], -2), r
    )
    xi_l = np.tile([1.0, 0.0, omega], (N, 1))
    # docs/math.md#sign-corrections, S2: the centre is a distance 1/ω along the left normal R e2 (behind it when
    # ω < 0).
    left = np.stack([-np.sin(theta), np.cos(theta)], -1)
    np.testing.assert_allclose(r + left / omega, np.broadcast_to(s, (N, 2)), atol=1e-12)
    # Integrate the motion and re-read the velocities from the poses.
    dt, T = 0.05, 30
    traj = np.stack([g @ SE2.exp(i * dt * xi_l) for i in range(T)])
    fit = se2_circle_centres(SE2, traj[:-1], reconstruct_xi(SE2, traj, dt))
    np.testing.assert_allclose(fit.centres_m, np.broadcast_to(s, (T - 1, N, 2)), atol=1e-9)
    np.testing.assert_allclose(fit.radius_m, rho, rtol=1e-9)
    np.testing.assert_allclose(fit.omega_rad_s, omega, rtol=1e-9)
    assert np.max(fit.e_centre_m) < 1e-9 and np.max(fit.omega_spread_rad_s) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(SE2.translation(traj) - s, axis=-1), rho, rtol=1e-9)
    xi_bad = xi_l.copy()
    xi_bad[2, 2] *= 1.5
    bad = se2_circle_centres(SE2, g, xi_bad)
    assert bad.e_centre_m > 0.1 and bad.omega_spread_rad_s == pytest.approx(0.5 * abs(omega))


def test_se3_helix_from_abg_and_from_velocity(rng):
    w, rho = 0.8, 0.75
    vz = math.sqrt(1.0 - (w * rho) ** 2)  # unit speed
    c0 = np.array([1.0, 2.0, 0.0])
    N = 5
    phi = rng.uniform(-np.pi, np.pi, N)
    z = rng.uniform(-3.0, 3.0, N)

    def rz(a):
        c, s = np.cos(a), np.sin(a)
        return np.stack(
            [np.stack([c, -s, 0 * a], -1), np.stack([s, c, 0 * a], -1), np.stack([0 * a, 0 * a, 1 + 0 * a], -1)], -2
        )

    tangent0 = np.array([0.0, rho * w, vz])  # velocity at phase 0
    e2 = np.array([1.0, 0.0, 0.0])  # a normal of tangent0 (its x component is 0)
    Q0 = np.stack([tangent0, e2, np.cross(tangent0, e2)], -1)
    Q = rz(phi) @ Q0
    r = c0 + rho * np.stack([np.cos(phi), np.sin(phi), 0 * phi], -1) + z[:, None] * np.array([0, 0, 1.0])
    g = SE3.from_parts(Q, r)
    omega_r = np.array([0.0, 0.0, w])
    xi_r = np.concatenate([-np.cross(omega_r, c0), omega_r])  # rotation about the axis through c0 ...
    xi_r[:3] += vz * np.array([0, 0, 1.0])  # ... plus the drift along it
    xi_l = SE3.Ad_inv_apply(g, np.broadcast_to(xi_r, (N, 6)))
    np.testing.assert_allclose(xi_l[:, :3], np.broadcast_to([1.0, 0, 0], (N, 3)), atol=1e-12)  # steering
    fit = se3_helix_from_velocity(SE3, g, xi_l)
    np.testing.assert_allclose(fit.axis_point_m, np.broadcast_to(c0, (N, 3)), atol=1e-12)
    np.testing.assert_allclose(fit.direction, np.broadcast_to([0, 0, 1.0], (N, 3)), atol=1e-12)
    np.testing.assert_allclose(fit.radius_m, rho, rtol=1e-12)
    np.testing.assert_allclose(fit.rate_rad_s, w, rtol=1e-12)
    np.testing.assert_allclose(fit.axial_speed_m_s, vz, rtol=1e-12)
    np.testing.assert_allclose(fit.pitch_m_per_rev, 2 * np.pi * vz / w, rtol=1e-12)
    # αβγ form: any point β^r, with γ^r = v^r − β^r × α^r so that η^r = (γ + β×α, α).
    beta_r = np.array([0.3, -0.2, 5.0])
    gamma_r = xi_r[:3] - np.cross(beta_r, omega_r)
    hx = se3_helix(omega_r, beta_r, gamma_r)
    np.testing.assert_allclose(hx.axis_point_m, [1.0, 2.0, 5.0], atol=1e-12)  # foot of β on the axis
    assert hx.radius_m == pytest.approx(rho, rel=1e-12)
    assert hx.pitch_m_per_rev == pytest.approx(2 * np.pi * vz / w, rel=1e-12)
    assert hx.axial_speed_m_s == pytest.approx(vz, rel=1e-12)
    # The same helix through body-frame aux columns.
    Qt = np.swapaxes(Q, -1, -2)
    aux = np.concatenate([Qt @ omega_r, np.einsum("kij,kj->ki", Qt, beta_r - r), Qt @ gamma_r], -1)
    hx2 = se3_helix(*abg_inertial(SE3, g, aux))
    np.testing.assert_allclose(hx2.radius_m, rho, rtol=1e-12)
    xi_bad = xi_l.copy()
    xi_bad[0, 1] += 0.5  # a sideways body velocity for agent 0 shifts its screw axis
    shift = np.linalg.norm(se3_helix_from_velocity(SE3, g, xi_bad).axis_point_m - c0, axis=-1)
    assert shift[0] > 0.1 and np.max(shift[1:]) < 1e-12


# ---------------------------------------------------------------------------------------------------
# Convergence figures


def test_t_eps_and_rate_on_exponential():
    lam = 0.8
    t = np.arange(0.0, 25.0, 0.01)
    e = 3.0 * np.exp(-lam * t)
    assert rate(t, e) == pytest.approx(lam, rel=1e-9)
    assert t_eps(t, e, 1e-3) == pytest.approx(math.log(3000.0) / lam, abs=1e-9)
    assert abs(t_eps(t, e, 1e-3, interpolate=False) - math.log(3000.0) / lam) <= 0.01
    assert t_eps(t, e, 1e-20) is None
    assert rate(t, e, lo=1e-20) is None
    bump = e.copy()
    bump[t > 15.0] = 2e-3  # re-enters above 1e-3: the tail starts later
    assert t_eps(t, bump, 1e-3) is None
    bump[t > 16.0] = 1e-4
    assert 16.0 <= t_eps(t, bump, 1e-3) <= 16.01
    assert t_eps(t, e, 10.0) == 0.0


def test_convergence_table_and_format():
    t = np.linspace(0.0, 20.0, 2001)
    rows = convergence_table({"E_RIC": (t, np.exp(-t)), "E_LIC": (t, 0.5 + 0 * t)})
    assert rows[0].name == "E_RIC" and rows[0].initial == 1.0
    assert rows[0].t_eps_s[1e-3] == pytest.approx(math.log(1000.0), abs=1e-9)
    assert rows[0].rate_per_s == pytest.approx(1.0, rel=1e-9)
    assert rows[1].t_eps_s[1e-2] is None and rows[1].rate_per_s is None
    text = format_table(rows)
    lines = text.splitlines()
    assert len(lines) == 4 and len({len(x) for x in lines}) == 1  # fixed width
    assert "E_LIC" in lines[3] and "—" in lines[3] and "6.91" in lines[2]


# ---------------------------------------------------------------------------------------------------
# Uniform connectivity (docs/math.md#uniform-connectivity)


def test_switching_digraph_uniform_connectivity():
    dt = 0.01
    a = _switch_adjacency(dt_s=dt, periods=4)
    rep = uniform_connectivity(a, dt_s=dt, window_s=3.0, delta_s=1.0)
    assert rep.connected and rep.weak_ok and rep.common_roots == [0, 1, 2, 3, 4, 5]
    assert rep.n_windows == a.shape[0] - 300 + 1 and rep.first_failing_start_s is None
    rep2 = uniform_connectivity(a, dt_s=dt, window_s=2.0, delta_s=1.0)
    assert not rep2.connected and rep2.common_roots == [] and rep2.first_failing_start_s is not None
    snap = uniform_connectivity(a, dt_s=dt, window_s=dt, delta_s=dt)
    assert not snap.weak_ok and snap.first_rootless_start_s == 0.0 and not snap.connected
    # Any two consecutive classes do have a root, a different one each time: only ∩ R_t fails for aligned T = 2.
    aligned = uniform_connectivity(a[:200], dt_s=dt, window_s=2.0, delta_s=1.0)
    assert aligned.connected and aligned.common_roots == [0]
    assert tightest_window(a, dt_s=dt, delta_s=1.0) == pytest.approx(3.0)
    assert tightest_window(a, dt_s=dt, delta_s=1.0, candidates_s=[4.0, 1.0, 2.0, 2.5, 3.0]) == 3.0
    # One unbroken stretch of δ: a 3 s window starting mid-class sees that class in two halves.
    # From 0.01 s class 0 is split (only root 4 is left), from 1.01 s class 1 (only root 2): ∩ R_t = ∅.
    cont = uniform_connectivity(a, dt_s=dt, window_s=3.0, delta_s=1.0, contiguous=True)
    assert not cont.connected and cont.weak_ok and cont.first_failing_start_s == pytest.approx(1.01)
    # A whole 1 s block of each class needs 1 + 3 s minus one sample on the grid.
    assert tightest_window(a, dt_s=dt, delta_s=1.0, contiguous=True) == pytest.approx(4.0 - dt)


def test_permanent_partition_fails():
    a = np.zeros((500, 6, 6), dtype=bool)
    for grp in ([0, 1, 2], [3, 4, 5]):
        for i, k in enumerate(grp):
            a[:, grp[(i + 1) % 3], k] = True  # two disjoint directed rings
    rep = uniform_connectivity(a, dt_s=0.01, window_s=3.0, delta_s=1.0)
    assert not rep.connected and not rep.weak_ok and rep.common_roots == [] and rep.first_rootless_start_s == 0.0
    assert tightest_window(a, dt_s=0.01, delta_s=1.0) is None
    a[:, 3, 0] = True  # one bridge 0 ⇝ 3 makes 0, 1, 2 roots
    assert uniform_connectivity(a, dt_s=0.01, window_s=3.0, delta_s=1.0).common_roots == [0, 1, 2]


def test_contiguous_versus_cumulative():
    dt = 0.1
    a = np.zeros((40, 2, 2), dtype=bool)
    a[5:8, 1, 0] = True  # 0 ⇝ 1 on for 0.3 s, twice, 1 s apart
    a[18:21, 1, 0] = True
    cum = uniform_connectivity(a[:30], dt_s=dt, window_s=2.5, delta_s=0.5)
    cont = uniform_connectivity(a[:30], dt_s=dt, window_s=2.5, delta_s=0.5, contiguous=True)
    assert cum.connected and cum.common_roots == [0] and cum.n_windows == 6
    assert not cont.connected and not cont.weak_ok
    assert uniform_connectivity(a[:30], dt_s=dt, window_s=2.5, delta_s=0.3, contiguous=True).connected
    short = uniform_connectivity(a[:10], dt_s=dt, window_s=2.5, delta_s=0.5)
    assert not short.connected and short.n_windows == 0 and "not enough data" in short.reason


def test_connectivity_over_a_long_sparse_record_judges_every_window(rng):
    # its speed is measured by `python -m bench core` (docs/benchmarks.md#core), not here
    a = rng.random((6000, 10, 10)) < 0.05
    rep = uniform_connectivity(a, dt_s=0.01, window_s=3.0, delta_s=0.1)
    assert rep.n_windows == 6000 - 300 + 1


def test_uniform_connectivity_by_graph_search_equals_the_dense_check(monkeypatch):
    """Above a few dozen agents the check works on link lists and graph search instead of N×N matrix powers
    (a thousand agents would need gigabytes): both must give the same verdict, roots and failing window."""
    from topology import _connectivity as M

    rng = np.random.default_rng(20261213)
    print("seed 20261213")
    for trial in range(60):
        n = int(rng.integers(2, 10))
        T = int(rng.integers(3, 30))
        a = (rng.random((T, n, n)) < rng.uniform(0.05, 0.6)).astype(np.uint8)
        kw = dict(dt_s=0.1, window_s=0.1 * int(rng.integers(1, T + 1)), delta_s=0.1 * int(rng.integers(1, 3)),
                  contiguous=bool(trial % 2))
        dense = uniform_connectivity(a, **kw)
        monkeypatch.setattr(M, "_DENSE_ROOTS_MAX_N", 1)
        sparse = uniform_connectivity(a, **kw)
        monkeypatch.setattr(M, "_DENSE_ROOTS_MAX_N", 64)
        assert sparse == dense, (trial, a, kw)
    # a ring of a thousand: every agent a root, found without an N×N reachability matrix
    n = 1000
    ring = np.zeros((5, n, n), dtype=np.uint8)
    ring[:, (np.arange(n) + 1) % n, np.arange(n)] = 1
    rep = uniform_connectivity(ring, dt_s=0.1, window_s=0.2, delta_s=0.1)
    assert rep.connected and rep.common_roots == list(range(n))
    ring[:, 0, n - 1] = 0  # a path now: only agent 0 reaches everyone
    assert uniform_connectivity(ring, dt_s=0.1, window_s=0.2, delta_s=0.1).common_roots == [0]
