"""Property tests of swarm.lie against the matrix definitions and the closed forms of docs/math.md#closed-forms.

Every identity is checked numerically: against `scipy.linalg.expm`, matrix commutators and conjugation,
`scipy.spatial.transform.Rotation`, Taylor series and central finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.stats import kstest

from swarm.lie import SE2, SE3, SO3, LieGroup, Rn, get_group

R3 = get_group("R3")
ALL_GROUPS = [SO3, SE2, SE3, R3]
ROT_GROUPS = [SO3, SE2, SE3]

over_groups = pytest.mark.parametrize("G", ALL_GROUPS, ids=lambda G: G.name)
over_rot_groups = pytest.mark.parametrize("G", ROT_GROUPS, ids=lambda G: G.name)

N = 40  # default number of hypothesis examples per (test, group)
seeds = st.integers(0, 2**32 - 1)
# Six bounded finite floats: the first G.dim of them make an algebra element of any of the groups.
raw6 = arrays(np.float64, 6, elements=st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False))
_J = np.array([[0.0, -1.0], [1.0, 0.0]])
# An algebra element with v not parallel to ω (so every term of V(ω) and V(ω)⁻¹ matters).
GENERIC = np.array([1.0, -2.0, 0.5, 0.3, 2.0, -1.0])


# ---- helpers ---------------------------------------------------------------------------------------------


def rot_slice(G: type[LieGroup]) -> slice | None:
    """Where the rotation part ω sits in an algebra vector of G (None on R^n)."""
    return {"SO3": slice(0, 3), "SE2": slice(2, 3), "SE3": slice(3, 6)}.get(G.name)


def alg(G: type[LieGroup], raw: np.ndarray) -> np.ndarray:
    return np.array(raw[: G.dim], dtype=float)


def with_angle(G: type[LieGroup], raw: np.ndarray, angle: float) -> np.ndarray:
    """An algebra element of G whose rotation part has norm `angle` (direction and v taken from raw)."""
    x = alg(G, raw)
    sl = rot_slice(G)
    if sl is None:
        return x
    w = x[sl]
    n = np.linalg.norm(w)
    if G is SE2:
        w = np.array([1.0 if w[0] >= 0.0 else -1.0])
    elif n < 1e-6:
        w = np.array([0.0, 0.0, 1.0])
    else:
        w = w / n
    x[sl] = angle * w
    return x


def rot_angle(G: type[LieGroup], x: np.ndarray) -> float:
    sl = rot_slice(G)
    return 0.0 if sl is None else float(np.linalg.norm(x[..., sl]))


def rel(a: np.ndarray, b: np.ndarray, floor: float = 1e-300) -> float:
    """Relative Frobenius error of a against the reference b."""
    return float(np.linalg.norm(np.asarray(a) - b) / max(np.linalg.norm(b), floor))


def taylor_exp(X: np.ndarray, terms: int = 20) -> np.ndarray:
    """exp(X) by its Taylor series, summed in extended precision (X small)."""
    Xl = np.asarray(X, dtype=np.longdouble)
    term = np.eye(X.shape[-1], dtype=np.longdouble)
    out = term.copy()
    for k in range(1, terms):
        term = term @ Xl / k
        out = out + term
    return out


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def close(a, b, tol: float, what: str = "") -> None:
    err = float(np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)), initial=0.0))
    assert err <= tol, f"{what}: max abs error {err:.3g} > {tol:g}"


# ---- group axioms ----------------------------------------------------------------------------------------


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds)
def test_group_axioms(G, seed):
    rng = np.random.default_rng(seed)
    g, h, k = G.random(rng), G.random(rng), G.random(rng)
    e = G.identity()
    close(G.compose(G.compose(g, h), k), G.compose(g, G.compose(h, k)), 1e-12, "associativity")
    close(G.compose(g, e), g, 0.0, "right identity")
    close(G.compose(e, g), g, 0.0, "left identity")
    close(G.compose(g, G.inverse(g)), e, 1e-13, "g g⁻¹")
    close(G.compose(G.inverse(g), g), e, 1e-13, "g⁻¹ g")
    close(G.inverse(G.inverse(g)), g, 1e-13, "(g⁻¹)⁻¹")
    close(G.inverse(G.compose(g, h)), G.compose(G.inverse(h), G.inverse(g)), 1e-12, "(gh)⁻¹")
    close(G.compose(g, h), g @ h, 0.0, "compose is matmul")
    close(G.inverse(g), np.linalg.inv(g), 1e-12, "inverse is the matrix inverse")
    close(G.relative(g, h), np.linalg.inv(g) @ h, 1e-12, "relative = g_k⁻¹ g_j")
    for m in (g, G.compose(g, h), G.inverse(g), G.relative(g, h), G.compose(G.compose(g, h), k)):
        G.validate(m)
    assert G.identity((2, 3)).shape == (2, 3, G.matrix_dim, G.matrix_dim)


def test_get_group():
    assert get_group("SO3") is SO3 and get_group("SE2") is SE2 and get_group("SE3") is SE3
    r5 = get_group("R5")
    assert issubclass(r5, Rn) and r5.dim == 5 and r5.matrix_dim == 6
    assert get_group("R5") is r5
    with pytest.raises(ValueError, match="unknown group"):
        get_group("SO4")
    with pytest.raises(ValueError):
        Rn.of(0)


# ---- exp and log -----------------------------------------------------------------------------------------


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds)
def test_exp_log_is_identity_on_poses(G, seed):
    g = G.random(np.random.default_rng(seed))
    x = G.log(g)
    assert rot_angle(G, x) <= math.pi + 1e-12
    close(G.exp(x), g, 1e-12, "exp(log g)")


@over_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, angle=st.floats(0.0, math.pi - 1e-6))
@example(raw=np.zeros(6), angle=0.0)
@example(raw=np.ones(6), angle=math.pi - 1e-6)
def test_log_exp_is_identity_on_algebra(G, raw, angle):
    x = with_angle(G, raw, angle)
    g = G.exp(x)
    G.validate(g)
    y = G.log(g)
    assert np.all(np.isfinite(y))
    close(y, x, 1e-9 * max(1.0, float(np.linalg.norm(x))), "log(exp x)")


@over_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6)
def test_exp_matches_expm(G, raw):
    x = alg(G, raw)
    ref = expm(G.hat(x))
    assert rel(G.exp(x), ref) <= 1e-12


@over_rot_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, log_angle=st.floats(-12.0, -3.0))
@example(raw=GENERIC, log_angle=-3.0)
@example(raw=GENERIC, log_angle=-4.0)
@example(raw=GENERIC, log_angle=math.log10(1.0001e-4))
@example(raw=GENERIC, log_angle=math.log10(1.0001e-3))
def test_exp_log_near_zero(G, raw, log_angle):
    angle = 10.0**log_angle
    x = with_angle(G, raw, angle)
    sl = rot_slice(G)
    X = G.hat(x)
    g = G.exp(x)
    ref = taylor_exp(X)
    assert rel(g, expm(X)) <= 1e-12
    assert rel(g, ref) <= 1e-12
    # The information of a small rotation lives in the skew part, of size θ: it must be accurate relative to θ.
    k = G.space_dim
    R, Rref = G.rotation(g), ref[:k, :k]
    skew = 0.5 * (R - R.T)
    assert rel(skew, 0.5 * (Rref - Rref.T)) <= 1e-12
    if G is not SO3:
        assert rel(G.translation(g), ref[:k, -1]) <= 1e-12
    y = G.log(g)
    assert rel(y[sl], x[sl]) <= 1e-12, "rotation part of log(exp x), relative to θ"
    assert rel(y, x) <= 1e-12
    # log of the Taylor reference itself (not of our own exp) recovers x as well.
    assert rel(G.log(np.asarray(ref, dtype=float))[sl], x[sl]) <= 1e-12


@over_groups
def test_exp_log_at_zero(G):
    x = np.zeros(G.dim)
    close(G.exp(x), G.identity(), 0.0, "exp 0")
    y = G.log(G.identity())
    assert np.all(np.isfinite(y))
    close(y, x, 0.0, "log I")


@over_rot_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, delta=st.floats(0.0, 1e-10))
@example(raw=np.ones(6), delta=0.0)
@example(raw=np.array([1.0, -2.0, 0.5, 0.0, 0.0, 1.0]), delta=0.0)
def test_exp_log_near_pi(G, raw, delta):
    x = with_angle(G, raw, math.pi - delta)
    g = G.exp(x)
    y = G.log(g)
    assert np.all(np.isfinite(y))
    assert rot_angle(G, y) <= math.pi + 1e-12
    assert abs(rot_angle(G, y) - (math.pi - delta)) <= 1e-9
    close(G.exp(y), g, 1e-9, "exp(log g) near π")


@over_rot_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, log_delta=st.floats(-10.0, -2.0))
@example(raw=GENERIC, log_delta=-4.0)
@example(raw=GENERIC, log_delta=math.log10(0.99e-4))
@example(raw=GENERIC, log_delta=math.log10(1.01e-4))
def test_log_near_pi_recovers_the_axis(G, raw, log_delta):
    """Between π − 1e-2 and π − 1e-10 (the near-π branch and its boundary) log(exp x) = x, sign included."""
    x = with_angle(G, raw, math.pi - 10.0**log_delta)
    y = G.log(G.exp(x))
    close(y, x, 1e-8 * max(1.0, float(np.linalg.norm(x))), "log(exp x) near π")


@over_rot_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, seed=seeds)
def test_log_of_exact_half_turn(G, raw, seed):
    """R = 2uuᵀ − I exactly: the antisymmetric part is zero, the axis must come from the symmetric part."""
    rng = np.random.default_rng(seed)
    k = G.space_dim
    if k == 3:
        u = rng.standard_normal(3)
        u /= np.linalg.norm(u)
        R = 2.0 * np.outer(u, u) - np.eye(3)
    else:
        R = -np.eye(2)
    g = G.from_parts(R, raw[:k]) if G is not SO3 else R
    y = G.log(g)
    assert abs(rot_angle(G, y) - math.pi) <= 1e-12
    close(G.exp(y), g, 1e-9, "exp(log g) at θ = π")


@settings(max_examples=2 * N, deadline=None)
@given(raw=raw6, w=st.floats(-20.0, 20.0))
@example(raw=np.ones(6), w=-math.pi)
@example(raw=np.ones(6), w=math.pi)
@example(raw=np.ones(6), w=3 * math.pi)
@example(raw=np.ones(6), w=-3 * math.pi)
def test_se2_log_wraps_angle(raw, w):
    x = np.array([raw[0], raw[1], w])
    g = SE2.exp(x)
    y = SE2.log(g)
    theta = y[2]
    assert -math.pi < theta <= math.pi, f"θ = {theta!r} outside (−π, π]"
    d = (theta - w) / (2 * math.pi)
    assert abs(d - round(d)) <= 1e-12
    close(SE2.exp(y), g, 1e-10, "exp(log g)")


def test_se2_log_wraps_negative_zero():
    # A half-turn whose sine entry is −0.0: atan2 would give −π, the convention is (−π, π].
    g = SE2.from_parts(np.array([[-1.0, 0.0], [-0.0, -1.0]]), np.array([1.0, 2.0]))
    y = SE2.log(g)
    assert y[2] == math.pi
    close(SE2.exp(y), g, 1e-12, "exp(log g)")


# ---- hat, vee, Ad, ad, bracket, <,> ----------------------------------------------------------------------


@over_groups
@settings(max_examples=N, deadline=None)
@given(raw=raw6, raw2=raw6, c=st.floats(-3.0, 3.0))
def test_hat_vee(G, raw, raw2, c):
    x, y = alg(G, raw), alg(G, raw2)
    X = G.hat(x)
    assert X.shape == (G.matrix_dim, G.matrix_dim)
    close(G.vee(X), x, 0.0, "vee(hat x)")
    close(G.hat(G.vee(X)), X, 0.0, "hat(vee X)")
    close(G.hat(x + c * y), X + c * G.hat(y), 1e-14, "hat is linear")
    if G is not SO3:
        close(X[-1], 0.0, 0.0, "last row of hat x (homogeneous)")


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds, raw=raw6)
def test_Ad(G, seed, raw):
    rng = np.random.default_rng(seed)
    g, h = G.random(rng), G.random(rng)
    x = alg(G, raw)
    Ag = G.Ad(g)
    assert Ag.shape == (G.dim, G.dim)
    close(G.Ad(g @ h), Ag @ G.Ad(h), 1e-12, "Ad_gh = Ad_g Ad_h")
    close(G.Ad(G.inverse(g)), np.linalg.inv(Ag), 1e-12, "Ad_g⁻¹ = (Ad_g)⁻¹")
    close(G.Ad(G.identity()), np.eye(G.dim), 0.0, "Ad_e")
    ginv = np.linalg.inv(g)
    close(G.hat(Ag @ x), g @ G.hat(x) @ ginv, 1e-12, "hat(Ad_g x) = g hat(x) g⁻¹")
    close(G.Ad_apply(g, x), Ag @ x, 1e-12, "Ad_apply")
    close(G.Ad_inv_apply(g, x), np.linalg.solve(Ag, x), 1e-12, "Ad_inv_apply")
    close(G.Ad_inv_apply(g, G.Ad_apply(g, x)), x, 1e-12, "Ad_inv_apply ∘ Ad_apply")
    close(
        G.exp(G.Ad_apply(g, x)),
        g @ G.exp(x) @ ginv,
        1e-10 * max(1.0, np.abs(g).max() ** 2),
        "exp(Ad_g x) = g exp(x) g⁻¹",
    )


@over_groups
@settings(max_examples=N, deadline=None)
@given(r1=raw6, r2=raw6, r3=raw6)
def test_ad_bracket_coad(G, r1, r2, r3):
    x, y, z = alg(G, r1), alg(G, r2), alg(G, r3)
    X, Y = G.hat(x), G.hat(y)
    comm = G.vee(X @ Y - Y @ X)
    close(X @ Y - Y @ X, G.hat(comm), 1e-12, "the commutator lies in the algebra")
    adx = G.ad(x)
    assert adx.shape == (G.dim, G.dim)
    close(adx @ y, comm, 1e-12, "ad_x y = vee[hat x, hat y]")
    close(G.bracket(x, y), comm, 1e-12, "bracket")
    close(G.bracket(x, y), -G.bracket(y, x), 1e-12, "antisymmetry")
    jacobi = G.bracket(x, G.bracket(y, z)) + G.bracket(y, G.bracket(z, x)) + G.bracket(z, G.bracket(x, y))
    close(jacobi, 0.0, 1e-11, "Jacobi")
    close(G.coad(x, y), adx.T @ y, 1e-12, "<x, y> = ad_xᵀ y")
    # The paper's defining identity x1·<x2, x3> + [x1, x2]·x3 = 0, with the + sign (docs/math.md#sign-corrections, S1).
    close(dot(x, G.coad(y, z)) + dot(G.bracket(x, y), z), 0.0, 1e-11, "x1·<x2,x3> + [x1,x2]·x3")
    # Its corollary (docs/math.md#conventions): s·[η, q] = q·<η, s>.
    close(dot(z, G.bracket(x, y)), dot(y, G.coad(x, z)), 1e-11, "s·[η, q] = q·<η, s>")
    # ad is the derivative of Ad at the identity.
    h = 1e-6
    fd = (G.Ad(G.exp(h * x)) - G.Ad(G.exp(-h * x))) / (2 * h)
    close(fd, adx, 1e-7, "ad = d/dt Ad_exp(tx)")


# ---- finite differences of g(t) = g0 exp(tξ) -------------------------------------------------------------

H = 1e-5


def _curve(G, g0, xi, t):
    return g0 @ G.exp(t * xi)


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds, raw=raw6, t0=st.floats(-2.0, 2.0))
def test_left_and_right_velocities(G, seed, raw, t0):
    g0 = G.random(np.random.default_rng(seed), position_scale=2.0)
    xi = alg(G, raw) / 2.0
    g = _curve(G, g0, xi, t0)
    gdot = (_curve(G, g0, xi, t0 + H) - _curve(G, g0, xi, t0 - H)) / (2 * H)
    ginv = G.inverse(g)
    left = ginv @ gdot
    right = gdot @ ginv
    close(left, G.hat(xi), 1e-7, "g⁻¹ġ = hat ξ^l")
    close(G.vee(left), xi, 1e-7, "vee(g⁻¹ġ) = ξ^l")
    close(right, G.hat(G.Ad_apply(g, xi)), 1e-7, "ġg⁻¹ = hat(Ad_g ξ)")
    close(G.vee(right), G.Ad_apply(g, xi), 1e-7, "ξ^r = Ad_g ξ^l")


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds, raw=raw6, raw_eta=raw6, t0=st.floats(-2.0, 2.0))
def test_derivative_of_Ad_inverse(G, seed, raw, raw_eta, t0):
    g0 = G.random(np.random.default_rng(seed), position_scale=2.0)
    xi, eta = alg(G, raw) / 2.0, alg(G, raw_eta)
    g = _curve(G, g0, xi, t0)
    fd = (G.Ad_inv_apply(_curve(G, g0, xi, t0 + H), eta) - G.Ad_inv_apply(_curve(G, g0, xi, t0 - H), eta)) / (2 * H)
    close(fd, -G.bracket(xi, G.Ad_inv_apply(g, eta)), 1e-7, "d/dt Ad_g⁻¹η = −[ξ, Ad_g⁻¹η]")
    fd2 = (G.Ad_apply(_curve(G, g0, xi, t0 + H), eta) - G.Ad_apply(_curve(G, g0, xi, t0 - H), eta)) / (2 * H)
    close(fd2, G.Ad_apply(g, G.bracket(xi, eta)), 1e-7, "d/dt Ad_g η = Ad_g[ξ, η]")
    fd3 = (G.Ad(_curve(G, g0, xi, t0 + H)) - G.Ad(_curve(G, g0, xi, t0 - H))) / (2 * H)
    close(fd3, G.Ad(g) @ G.ad(xi), 1e-7, "d/dt Ad_g = Ad_g ad_ξ")


# ---- SO(3) against scipy ---------------------------------------------------------------------------------


@settings(max_examples=2 * N, deadline=None)
@given(raw=raw6, angle=st.floats(0.0, 3 * math.pi))
def test_so3_exp_against_scipy(raw, angle):
    w = with_angle(SO3, raw, angle)
    close(SO3.exp(w), Rotation.from_rotvec(w).as_matrix(), 1e-12, "exp vs Rotation.from_rotvec")


@settings(max_examples=2 * N, deadline=None)
@given(seed=seeds)
def test_so3_log_against_scipy(seed):
    rot = Rotation.random(random_state=np.random.default_rng(seed))
    Q = rot.as_matrix()
    ref = rot.as_rotvec()
    if np.linalg.norm(ref) < math.pi - 1e-6:
        close(SO3.log(Q), ref, 1e-10, "log vs Rotation.as_rotvec")
    close(SO3.exp(SO3.log(Q)), Q, 1e-12, "exp(log Q)")


@settings(max_examples=2 * N, deadline=None)
@given(raw=raw6, angle=st.floats(0.0, math.pi - 1e-6))
def test_so3_log_against_scipy_rotvec(raw, angle):
    w = with_angle(SO3, raw, angle)
    Q = Rotation.from_rotvec(w).as_matrix()
    close(SO3.log(Q), Rotation.from_matrix(Q).as_rotvec(), 1e-9, "log vs as_rotvec")
    close(SO3.log(Q), w, 1e-9, "log(from_rotvec(w))")


# ---- closed forms of docs/math.md#closed-forms -------------------------------------------------------------


@settings(max_examples=N, deadline=None)
@given(seed=seeds, r1=raw6, r2=raw6)
def test_so3_closed_forms(seed, r1, r2):
    Q = SO3.random(np.random.default_rng(seed))
    x, y = r1[:3], r2[:3]
    close(SO3.coad(x, y), -np.cross(x, y), 1e-14, "<x, y> = −x × y")
    close(SO3.coad(x, y), SO3.ad(x).T @ y, 1e-14, "<x, y> = ad_xᵀ y")
    close(SO3.bracket(x, y), np.cross(x, y), 1e-14, "[x, y] = x × y")
    close(SO3.Ad(Q), Q, 0.0, "Ad_Q = Q")
    close(SO3.ad(x), SO3.hat(x), 0.0, "ad_ω = [ω]×")
    close(SO3.inverse(Q), Q.T, 0.0, "Q⁻¹ = Qᵀ")


@settings(max_examples=N, deadline=None)
@given(seed=seeds, r1=raw6, r2=raw6)
def test_se2_closed_forms(seed, r1, r2):
    g = SE2.random(np.random.default_rng(seed))
    R, r = SE2.rotation(g), SE2.translation(g)
    v, w = r1[:2], r1[2]
    v2, w2 = r2[:2], r2[2]
    x, y = r1[:3], r2[:3]
    close(SE2.Ad_apply(g, x), np.r_[R @ v - w * (_J @ r), w], 1e-12, "Ad_g(v,ω) = (R v − ω J r, ω)")
    c, s = R[0, 0], R[1, 0]
    close(SE2.Ad(g), [[c, -s, r[1]], [s, c, -r[0]], [0, 0, 1]], 1e-15, "Ad_g matrix")
    close(SE2.ad(x), [[0, -w, v[1]], [w, 0, -v[0]], [0, 0, 0]], 0.0, "ad_ξ matrix")
    close(SE2.bracket(x, y), np.r_[w * (_J @ v2) - w2 * (_J @ v), 0.0], 1e-12, "bracket")
    cross2 = v[0] * v2[1] - v[1] * v2[0]
    close(SE2.coad(x, y), [w * v2[1], -w * v2[0], -cross2], 1e-12, "<ξ, ξ'>")
    ginv = SE2.inverse(g)
    close(SE2.rotation(ginv), R.T, 0.0, "inverse rotation")
    close(SE2.translation(ginv), -R.T @ r, 1e-14, "inverse translation")
    # numpy's arctan2 (a vectorised kernel) and libm's atan2 can differ in the last bit (seen: 5.6e-17)
    close(SE2.heading(g), math.atan2(s, c), 1e-15, "heading")


@settings(max_examples=N, deadline=None)
@given(seed=seeds, r1=raw6, r2=raw6)
def test_se3_closed_forms(seed, r1, r2):
    g = SE3.random(np.random.default_rng(seed))
    Q, r = SE3.rotation(g), SE3.translation(g)
    v, w, v2, w2 = r1[:3], r1[3:], r2[:3], r2[3:]
    x, y = r1, r2
    Qw = Q @ w
    Adx = np.r_[Q @ v + np.cross(r, Qw), Qw]
    close(SE3.Ad_apply(g, x), Adx, 1e-12, "Ad_g(v,ω) = (Qv + r×Qω, Qω)")
    close(SE3.Ad(g) @ x, Adx, 1e-12, "Ad_g matrix")
    Qt = Q.T
    close(SE3.Ad_inv_apply(g, x), np.r_[Qt @ v - np.cross(Qt @ r, Qt @ w), Qt @ w], 1e-12, "Ad_g⁻¹")
    close(SE3.bracket(x, y), np.r_[np.cross(w, v2) - np.cross(w2, v), np.cross(w, w2)], 1e-12, "bracket")
    close(SE3.coad(x, y), np.r_[-np.cross(w, v2), -np.cross(v, v2) - np.cross(w, w2)], 1e-12, "<ξ, ξ'>")
    close(SE3.coad(x, y), SE3.ad(x).T @ y, 1e-12, "<x, y> = ad_xᵀ y")
    close(SE3.bracket(x, y), SE3.ad(x) @ y, 1e-12, "bracket = ad")
    # Ad-invariants: the pitch ω·v and |ω|.
    assert abs(dot(Adx[3:], Adx[:3]) - dot(w, v)) <= 1e-11
    assert abs(np.linalg.norm(Adx[3:]) - np.linalg.norm(w)) <= 1e-12


# ---- random() --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_so3_random_is_haar(seed):
    Q = SO3.random(np.random.default_rng(seed), (20000,))
    assert Q.shape == (20000, 3, 3)
    SO3.validate(Q)
    assert np.abs(Q.mean(axis=0)).max() < 0.02, "E[Q] = 0 under the Haar measure"
    e1 = Q[:, :, 0]  # Q e1 must be uniform on the sphere
    assert np.linalg.norm(e1.mean(axis=0)) < 0.02
    assert np.abs(np.einsum("ni,nj->ij", e1, e1) / len(e1) - np.eye(3) / 3).max() < 0.02
    # Archimedes: each coordinate of a uniform point on S² is uniform on [−1, 1].
    assert kstest(e1[:, 2], "uniform", args=(-1, 2)).pvalue > 1e-4
    # Rotation angle density (1 − cos θ)/π on [0, π]: E[cos θ] = −1/2, i.e. E[tr Q] = 0.
    angles = np.linalg.norm(SO3.log(Q), axis=-1)
    assert abs(np.cos(angles).mean() + 0.5) < 0.02
    cdf = lambda t: (t - np.sin(t)) / np.pi  # noqa: E731
    assert kstest(angles, cdf).pvalue > 1e-4


@over_groups
@pytest.mark.parametrize("scale", [0.5, 3.0])
def test_random_shapes_validity_and_positions(G, scale):
    rng = np.random.default_rng(7)
    g = G.random(rng, (4, 5), position_scale=scale)
    assert g.shape == (4, 5, G.matrix_dim, G.matrix_dim)
    G.validate(g)
    p = G.translation(g)
    assert np.all(np.abs(p) <= scale)
    if G is not SO3:
        big = G.translation(G.random(rng, (4000,), position_scale=scale))
        assert np.abs(big).max() > 0.9 * scale, "positions should fill the box"
    assert G.random(rng).shape == (G.matrix_dim, G.matrix_dim)
    a = G.random(np.random.default_rng(3), (3,), position_scale=scale)
    b = G.random(np.random.default_rng(3), (3,), position_scale=scale)
    close(a, b, 0.0, "same seed, same sample")


def test_se2_random_heading_is_uniform():
    th = SE2.heading(SE2.random(np.random.default_rng(5), (20000,)))
    assert abs(np.cos(th).mean()) < 0.02 and abs(np.sin(th).mean()) < 0.02
    assert kstest(th, "uniform", args=(-math.pi, 2 * math.pi)).pvalue > 1e-4


# ---- project ---------------------------------------------------------------------------------------------


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds)
def test_project(G, seed):
    rng = np.random.default_rng(seed)
    g = G.random(rng)
    close(G.project(g), g, 1e-14, "project fixes valid poses")
    noisy = g + 1e-3 * rng.uniform(-1.0, 1.0, g.shape)
    p = G.project(noisy)
    G.validate(p, atol=1e-12)
    close(G.project(p), p, 1e-14, "project is idempotent")
    close(p, g, 3e-3, "a pose perturbed by 1e-3 projects back near itself")
    # Large garbage still projects to a valid element.
    junk = G.project(rng.standard_normal(g.shape))
    G.validate(junk, atol=1e-12)
    close(G.project(junk), junk, 1e-12, "idempotent on junk")


def test_project_rotation_is_the_nearest():
    """On SO(3) the SVD projection is the Frobenius-nearest rotation: no sampled rotation is closer."""
    rng = np.random.default_rng(11)
    M = rng.standard_normal((3, 3))
    P = SO3.project(M)
    d = np.linalg.norm(P - M)
    others = SO3.random(rng, (5000,))
    assert np.all(np.linalg.norm(others - M, axis=(-2, -1)) >= d - 1e-12)
    # A reflection is projected to a proper rotation.
    P2 = SO3.project(np.diag([1.0, 1.0, -1.0]))
    assert abs(np.linalg.det(P2) - 1.0) <= 1e-12


# ---- validate --------------------------------------------------------------------------------------------


def _bad_poses(G):
    g = G.random(np.random.default_rng(0))
    d = G.matrix_dim
    out = []
    for val, name in ((np.nan, "nan"), (np.inf, "inf"), (-np.inf, "-inf")):
        b = g.copy()
        b[0, -1] = val
        out.append((name, b, "non-finite"))
    if G.space_dim > 0:
        b = g.copy()
        b[0, 0] += 1e-3
        out.append(("non-orthogonal", b, "not orthogonal"))
        b = g.copy()
        b[: G.space_dim, 0] *= -1.0  # orthogonal, det −1
        out.append(("reflection", b, "reflection"))
        b = g.copy()
        b[..., : G.space_dim, : G.space_dim] *= 2.0
        out.append(("scaled", b, "not orthogonal"))
    else:
        b = g.copy()
        b[0, 1] = 0.5
        out.append(("not-identity-block", b, "not of the form"))
    if d > G.space_dim and G is not SO3:
        b = g.copy()
        b[-1, 0] = 0.1
        out.append(("last-row", b, "last row|not of the form"))
        b = g.copy()
        b[-1, -1] = 2.0
        out.append(("last-entry", b, "last row|not of the form"))
    out.append(("shape-small", np.eye(d - 1), "expected"))
    out.append(("shape-big", np.eye(d + 1), "expected"))
    out.append(("shape-rect", np.zeros((d, d + 1)), "expected"))
    out.append(("shape-vector", np.zeros(d), "expected"))
    return out


@over_groups
def test_validate_rejects(G):
    cases = _bad_poses(G)
    assert len(cases) >= 7
    for _name, b, msg in cases:
        with pytest.raises(ValueError, match=msg):
            G.validate(b)
        # One bad element anywhere in a batch is enough.
        if b.shape == (G.matrix_dim, G.matrix_dim):
            batch = G.random(np.random.default_rng(1), (3, 2))
            batch[2, 1] = b
            with pytest.raises(ValueError, match=msg):
                G.validate(batch)


@over_groups
@settings(max_examples=N, deadline=None)
@given(seed=seeds)
def test_validate_accepts(G, seed):
    rng = np.random.default_rng(seed)
    g = G.random(rng, (3,))
    out = G.validate(g)
    assert out.dtype == np.float64
    close(out, g, 0.0, "validate returns the pose")
    G.validate(G.identity())
    G.validate(G.exp(alg(G, rng.uniform(-3, 3, 6))))
    G.validate(g.tolist())
    G.validate(g + 1e-9, atol=1e-6)  # within tolerance (last row included)
    G.validate(np.zeros((0, G.matrix_dim, G.matrix_dim)))  # an empty batch is fine


@over_groups
def test_validate_algebra(G):
    x = np.arange(G.dim, dtype=float)
    close(G.validate_algebra(x), x, 0.0, "valid algebra vector")
    G.validate_algebra(np.zeros((4, 5, G.dim)))
    for val in (np.nan, np.inf):
        b = x.copy()
        b[-1] = val
        with pytest.raises(ValueError, match="non-finite"):
            G.validate_algebra(b)
    for shape in ((G.dim + 1,), (G.dim - 1,), (G.dim, 1), ()):
        with pytest.raises(ValueError, match="expected"):
            G.validate_algebra(np.zeros(shape))


@over_groups
def test_a_non_finite_element_gives_the_same_ieee_result_on_the_small_and_the_large_path(G):
    """A step whose state overflowed feeds ±inf or NaN to exp and log: the per-element path (Python's `math`, which
    raises on them) must give what the batch path gives, so the caller's finiteness check can name the agent."""
    rng = np.random.default_rng(0)
    for val in (np.nan, np.inf, -np.inf, 1e308):
        x = rng.uniform(-1, 1, (2, G.dim))
        x[1, -1] = val
        big = np.concatenate([x, rng.uniform(-1, 1, (40, G.dim))])
        with np.errstate(all="ignore"):
            small_exp, large_exp = G.exp(x), G.exp(big)[:2]
            np.testing.assert_array_equal(np.isfinite(small_exp), np.isfinite(large_exp))
            np.testing.assert_allclose(small_exp[0], large_exp[0], atol=1e-12)
            g = G.exp(x)
            large_log = G.log(np.concatenate([g, G.exp(big)]))[:2]
            np.testing.assert_array_equal(np.isfinite(G.log(g)), np.isfinite(large_log))


# ---- batching --------------------------------------------------------------------------------------------


def _edge_algebra(G, rng):
    """Algebra elements straddling every branch of exp/log: 0, tiny, the Taylor threshold, near π, π."""
    out = []
    for angle in (0.0, 1e-12, 1e-8, 9.9e-5, 1.01e-4, 9.9e-4, 1.01e-3, 1.0, math.pi - 1e-3, math.pi - 1e-10):
        out.append(with_angle(G, rng.uniform(-3, 3, 6), angle))
    return out


@over_groups
@settings(max_examples=10, deadline=None)
@given(seed=seeds)
def test_batching(G, seed):
    rng = np.random.default_rng(seed)
    d, n = G.matrix_dim, G.dim
    g = G.random(rng, (4, 5))
    h = G.random(rng, (4, 5))
    x = rng.uniform(-3, 3, (4, 5, n))
    y = rng.uniform(-3, 3, (4, 5, n))
    # Put elements at the branch points of exp/log into the batch (mixed masks).
    edge = _edge_algebra(G, rng)
    for i, e in enumerate(edge):
        x[i % 4, i // 4] = e
        g[(i + 1) % 4, (i + 2) % 5] = G.exp(e)
    noisy = g + 1e-4 * rng.standard_normal(g.shape)
    batched = {
        "exp": (G.exp(x), lambda i, j: G.exp(x[i, j])),
        "log": (G.log(g), lambda i, j: G.log(g[i, j])),
        "hat": (G.hat(x), lambda i, j: G.hat(x[i, j])),
        "vee": (G.vee(G.hat(x)), lambda i, j: G.vee(G.hat(x[i, j]))),
        "compose": (G.compose(g, h), lambda i, j: G.compose(g[i, j], h[i, j])),
        "inverse": (G.inverse(g), lambda i, j: G.inverse(g[i, j])),
        "relative": (G.relative(g, h), lambda i, j: G.relative(g[i, j], h[i, j])),
        "Ad": (G.Ad(g), lambda i, j: G.Ad(g[i, j])),
        "ad": (G.ad(x), lambda i, j: G.ad(x[i, j])),
        "bracket": (G.bracket(x, y), lambda i, j: G.bracket(x[i, j], y[i, j])),
        "coad": (G.coad(x, y), lambda i, j: G.coad(x[i, j], y[i, j])),
        "Ad_apply": (G.Ad_apply(g, x), lambda i, j: G.Ad_apply(g[i, j], x[i, j])),
        "Ad_inv_apply": (G.Ad_inv_apply(g, x), lambda i, j: G.Ad_inv_apply(g[i, j], x[i, j])),
        "project": (G.project(noisy), lambda i, j: G.project(noisy[i, j])),
        "rotation": (G.rotation(g), lambda i, j: G.rotation(g[i, j])),
        "translation": (G.translation(g), lambda i, j: G.translation(g[i, j])),
    }
    for name, (full, single) in batched.items():
        assert full.shape[:2] == (4, 5), name
        for i in range(4):
            for j in range(5):
                close(full[i, j], single(i, j), 1e-13, f"{name}[{i},{j}]")
    assert G.exp(x).shape == (4, 5, d, d) and G.log(g).shape == (4, 5, n)
    assert G.Ad(g).shape == (4, 5, n, n) and G.ad(x).shape == (4, 5, n, n)
    G.validate(G.exp(x))
    # Broadcasting one pose against a batch of algebra elements.
    g0 = G.random(rng)
    close(G.Ad_apply(g0, x), np.einsum("ij,abj->abi", G.Ad(g0), x), 1e-12, "Ad_apply broadcast")
    close(G.compose(g0, g), g0 @ g, 0.0, "compose broadcast")
