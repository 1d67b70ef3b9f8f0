"""Coordination metrics of a recorded run (docs/math.md#metrics), pure numpy: the diameters, the velocities,
the coordination errors (E_RIC, E_LIC, E_TC, D_LIC, D_RIC) and the prescribed-pattern errors; the metrics of the
auxiliary variables are in `swarm._aux_metrics`, the limit motion in `swarm._limit_motion` and the convergence
figures in `swarm._convergence`.

Shapes: poses ``g`` are ``(..., N, d, d)`` and algebra vectors ``(..., N, n)`` (left-invariant ξ^l unless
the name says otherwise); the leading axes (usually one time axis T) are kept and every reduction is over
the agent axis. The group is passed as a class from `swarm.lie` (``SO3``, ``SE2``, ``SE3``, ``Rn.of(n)``).

Norms on SE(n) are weighted, ``‖(v, ω)‖²_W = ‖v‖²/L² + ‖ω‖²`` with ``L = length_scale_m``
(docs/math.md#metrics); on SO(3) and R^n the norm is the plain Euclidean one.

Pairwise maxima (the diameters, E_LIC) are exact. Up to `ALL_PAIRS_MAX_N` agents every pair is evaluated, in
chunks of the leading axis so that the largest temporary stays near ``chunk_mb`` megabytes; above it, per sample,
on the values centred on their mean, pairs are ruled out by the triangle inequality through the mean and only
those that could still beat the largest value found are evaluated (`_pruned_max`: O(N) when the extremes are few,
every pair at worst; docs/math.md#metrics). ``pairs`` (a ``(P, 2)`` integer array of ``(k, j)``, e.g. the graph's
edges) evaluates only those.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from swarm._lie import LieGroup, Rn
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3

__all__ = [
    "d_lic",
    "d_ric",
    "e_lic",
    "e_ric",
    "e_tc",
    "formation_error",
    "phase_order",
    "phase_pattern_error",
    "reconstruct_xi",
    "steering_centres",
    "weighted_norm",
    "xi_right",
]

_DEFAULT_CHUNK_MB = 64.0
# Above this many agents a diameter is found by pruning (`_pruned_max`) instead of over all N² pairs.
ALL_PAIRS_MAX_N = 64
_PRUNE_BLOCK = 64  # agents k evaluated against their candidate partners at once
_PRUNE_SLACK = 1e-9  # relative: a pair is ruled out only when its bound is below the best value by more than this


# ---------------------------------------------------------------------------------------------------
# Helpers


def _is_se(G: type[LieGroup] | None) -> bool:
    return G is not None and issubclass(G, (SE2, SE3))


def _weights(G: type[LieGroup] | None, length_scale_m: float) -> np.ndarray | None:
    """Per-component factors w with ‖x‖_W = ‖w ⊙ x‖, or None for the plain norm."""
    if not _is_se(G) or length_scale_m == 1.0:
        return None
    if not length_scale_m > 0.0:
        raise ValueError(f"length_scale_m must be > 0, got {length_scale_m}")
    w = np.ones(G.dim)
    w[: G.space_dim] = 1.0 / length_scale_m
    return w


def weighted_norm(G: type[LieGroup] | None, x: np.ndarray, *, length_scale_m: float = 1.0) -> np.ndarray:
    """‖x‖_W over the last axis: ‖v‖²/L² + ‖ω‖² on SE(n), Euclidean on SO(3), R^n (or G = None)."""
    x = np.asarray(x, dtype=float)
    w = _weights(G, length_scale_m)
    return np.linalg.norm(x if w is None else x * w, axis=-1)


def _chunk_rows(row_elems: int, chunk_mb: float) -> int:
    return max(1, int(chunk_mb * 1e6 / 8.0 / max(1, row_elems)))


def _as_pairs(pairs, n_agents: int) -> np.ndarray | None:
    if pairs is None:
        return None
    p = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    if p.size and (p.min() < 0 or p.max() >= n_agents):
        raise ValueError(f"pairs: agent index out of range [0, {n_agents})")
    return p


def _all_ordered_pairs(n_agents: int) -> np.ndarray:
    k, j = np.nonzero(~np.eye(n_agents, dtype=bool))
    return np.stack([k, j], axis=-1)


def _reduce_rows(x: np.ndarray, row_fn: Callable[[slice], np.ndarray], row_elems: int, chunk_mb: float) -> np.ndarray:
    """Apply row_fn to chunks of the flattened leading axis of x and concatenate."""
    m = x.shape[0]
    step = _chunk_rows(row_elems, chunk_mb)
    out = np.empty(m)
    for s in range(0, m, step):
        sl = slice(s, min(m, s + step))
        out[sl] = row_fn(sl)
    return out


def _pruned_max(spread: np.ndarray, value: Callable[[np.ndarray, np.ndarray], np.ndarray], *,
                rows: np.ndarray | None = None, gain: np.ndarray | None = None, best: float = 0.0) -> float:
    """max(best, max over pairs (k, j), k in `rows` (default: every agent), of value(k, j)), exactly, where
    value(k, j) ≤ gain_k·(spread[k] + spread[j]): the triangle inequality through a centre, spread being each
    agent's distance from it and gain[i] (default 1) that of k = rows[i].

    The k are taken in decreasing order of their bound gain_k·(spread[k] + max spread), a block at a time, each
    block against the partners j whose spread could still give a value above the best one so far; it stops when
    no bound is above it. ``value(i, js)`` returns the (len(i), len(js)) values of the pairs (rows[i], js)."""
    n = len(spread)
    rows = np.arange(n) if rows is None else np.asarray(rows)
    gain = np.ones(len(rows)) if gain is None else np.asarray(gain, dtype=float)
    by_spread = np.argsort(-spread, kind="stable")
    s_sorted = spread[by_spread]
    bound = gain * (spread[rows] + s_sorted[0])
    order = np.argsort(-bound, kind="stable")
    for start in range(0, len(rows), _PRUNE_BLOCK):
        idx = order[start:start + _PRUNE_BLOCK]
        if bound[idx[0]] * (1.0 + _PRUNE_SLACK) <= best:
            break
        idx = idx[bound[idx] * (1.0 + _PRUNE_SLACK) > best]
        # partners j with gain_k·(spread[k] + spread[j]) above best, for the k of the block that allows most
        need = float(np.min(best / np.where(gain[idx] > 0, gain[idx], np.inf) - spread[rows[idx]]))
        q = int(np.count_nonzero(s_sorted > need * (1.0 - _PRUNE_SLACK))) if best > 0 else n
        if q == 0:
            continue
        v = value(idx, by_spread[:q])
        if v.size:
            best = max(best, float(np.max(v)))
            if math.isnan(best):
                return math.nan
    return best


def _cells(p: np.ndarray, *, max_cells: int, min_size: int) -> list[np.ndarray]:
    """Agents split by position into compact cells (a k-d split at the median of the widest axis)."""
    cells = [np.arange(len(p))]
    while len(cells) < max_cells:
        widths = [np.ptp(p[c], axis=0).max() if len(c) >= 2 * min_size else -1.0 for c in cells]
        i = int(np.argmax(widths))
        if widths[i] <= 0.0:
            break
        c = cells.pop(i)
        axis = int(np.argmax(np.ptp(p[c], axis=0)))
        order = c[np.argsort(p[c, axis], kind="stable")]
        cells += [order[: len(c) // 2], order[len(c) // 2:]]
    return cells


def _row_diameter(x: np.ndarray) -> float:
    """max_{k,j} ‖x_k − x_j‖ of one sample (N, n), exact, by `_pruned_max` on x centred on its mean."""
    if np.isnan(x).any():
        return math.nan
    if not np.isfinite(x).all():  # ±inf: every pair, as the all-pairs rule has it (inf − inf is NaN)
        d = x[:, None, :] - x[None, :, :]
        return float(np.sqrt(np.max(np.sum(d * d, axis=-1))))
    z = x - x.mean(axis=0)
    spread = np.sqrt(np.sum(z * z, axis=-1))

    def value(ks, js):
        acc = np.zeros((len(ks), len(js)))
        for c in range(z.shape[1]):
            d = z[ks, None, c] - z[None, js, c]
            d *= d
            acc += d
        return np.sqrt(acc)

    return _pruned_max(spread, value)


def _diam(
    x: np.ndarray,
    G: type[LieGroup] | None,
    *,
    length_scale_m: float,
    rms: bool,
    pairs,
    chunk_mb: float,
) -> np.ndarray:
    """max_{k,j} ‖x_k − x_j‖_W over the agent axis −2 (or RMS around the agent mean)."""
    x = np.asarray(x, dtype=float)
    lead, (n_agents, n) = x.shape[:-2], x.shape[-2:]
    w = _weights(G, length_scale_m)
    xs = x if w is None else x * w
    if rms:
        dev = xs - xs.mean(axis=-2, keepdims=True)
        return np.sqrt(np.mean(np.sum(dev * dev, axis=-1), axis=-1))
    if n_agents < 2:
        return np.zeros(lead)
    flat = xs.reshape(-1, n_agents, n)
    p = _as_pairs(pairs, n_agents)
    if p is None and n_agents > ALL_PAIRS_MAX_N:
        return np.array([_row_diameter(row) for row in flat]).reshape(lead)
    if p is None:

        def row_fn(sl):
            # One component at a time keeps the temporaries at (rows, N, N) instead of (rows, N, N, n).
            x = flat[sl]
            acc = np.zeros((x.shape[0], n_agents, n_agents))
            for c in range(n):
                d = x[:, :, None, c] - x[:, None, :, c]
                d *= d
                acc += d
            return np.sqrt(np.max(acc, axis=(-2, -1)))

        row_elems = 2 * n_agents * n_agents
    else:
        if len(p) == 0:
            return np.zeros(lead)

        def row_fn(sl):
            d = flat[sl][:, p[:, 0]] - flat[sl][:, p[:, 1]]
            return np.sqrt(np.max(np.sum(d * d, axis=-1), axis=-1))

        row_elems = len(p) * n
    return _reduce_rows(flat, row_fn, row_elems, chunk_mb).reshape(lead)


# ---------------------------------------------------------------------------------------------------
# Velocities


def xi_right(G: type[LieGroup], g: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """ξ^r = Ad_g ξ^l."""
    return G.Ad_apply(np.asarray(g, dtype=float), np.asarray(xi, dtype=float))


def reconstruct_xi(G: type[LieGroup], g: np.ndarray, dt_s) -> np.ndarray:
    """ξ^l(t_i) ≈ log(g(t_i)⁻¹ g(t_{i+1})) / Δt_i along axis 0: shape (T−1, N, n).

    Exact for a velocity held constant over each step. ``dt_s`` is a scalar or a (T−1,) array of steps.
    """
    g = np.asarray(g, dtype=float)
    if g.shape[0] < 2:
        raise ValueError("reconstruct_xi: need at least two samples")
    dt = np.asarray(dt_s, dtype=float)
    if dt.ndim:
        dt = dt.reshape((-1,) + (1,) * (g.ndim - 2))
    return G.log(G.inverse(g[:-1]) @ g[1:]) / dt


# ---------------------------------------------------------------------------------------------------
# Core errors (docs/math.md#metrics)


def e_ric(
    G: type[LieGroup] | None,
    xi: np.ndarray,
    *,
    length_scale_m: float = 1.0,
    rms: bool = False,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_RIC = diam{ξ^l_k} = max_{k,j} ‖ξ^l_k − ξ^l_j‖_W; ``rms=True``: RMS of ξ^l_k around their mean."""
    return _diam(xi, G, length_scale_m=length_scale_m, rms=rms, pairs=pairs, chunk_mb=chunk_mb)


def e_lic(
    G: type[LieGroup],
    g: np.ndarray,
    xi: np.ndarray,
    *,
    length_scale_m: float = 1.0,
    rms: bool = False,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_LIC = max_{k,j} ‖Ad_{g_k}⁻¹(ξ^r_k − ξ^r_j)‖_W = max ‖ξ^l_k − Ad_{λ_jk} ξ^l_j‖_W.

    ``rms=True``: sqrt(mean_k ‖Ad_{g_k}⁻¹(ξ^r_k − mean ξ^r)‖²_W), which is frame independent as well.
    """
    g = np.asarray(g, dtype=float)
    xi = np.asarray(xi, dtype=float)
    lead, (n_agents, n) = xi.shape[:-2], xi.shape[-2:]
    if g.shape[:-2] != xi.shape[:-1]:
        raise ValueError(f"e_lic: poses {g.shape} and velocities {xi.shape} disagree")
    xr = xi_right(G, g, xi)
    w = _weights(G, length_scale_m)
    if rms:
        dev = G.Ad_inv_apply(g, xr - xr.mean(axis=-2, keepdims=True))
        if w is not None:
            dev = dev * w
        return np.sqrt(np.mean(np.sum(dev * dev, axis=-1), axis=-1))
    if n_agents < 2:
        return np.zeros(lead)
    gflat = g.reshape(-1, n_agents, *g.shape[-2:])
    xr = xr.reshape(-1, n_agents, n)

    def ad_inv(sl, agents=slice(None)):
        # Built per chunk: the full (T, N, n, n) stack alone would be 170 MB for SE(3), T = 6000, N = 100.
        A = G.Ad(G.inverse(gflat[sl][:, agents]))
        return A if w is None else A * w[:, None]

    p = _as_pairs(pairs, n_agents)
    if p is None and n_agents > ALL_PAIRS_MAX_N:
        return np.array([_row_lic(G, gflat[i], xr[i], w) for i in range(len(xr))]).reshape(lead)
    if p is None:
        diag = np.arange(n_agents)

        def row_fn(sl):
            # P[m, k, :, j] = Ad_{g_k}⁻¹ ξ^r_j; the difference with its diagonal is the (k, j) residual, and
            # it is exactly zero when ξ^r_k and ξ^r_j are bitwise equal.
            P = ad_inv(sl) @ np.swapaxes(xr[sl], -1, -2)[:, None]
            own = P[:, diag, :, diag].transpose(1, 0, 2)[..., None]
            np.subtract(own, P, out=P)
            np.square(P, out=P)
            return np.sqrt(np.max(np.sum(P, axis=-2), axis=(-2, -1)))

        row_elems = 2 * n_agents * n_agents * n
    else:
        if len(p) == 0:
            return np.zeros(lead)

        def row_fn(sl):
            dx = xr[sl][:, p[:, 0]] - xr[sl][:, p[:, 1]]
            d = np.einsum("mpab,mpb->mpa", ad_inv(sl, p[:, 0]), dx)
            return np.sqrt(np.max(np.sum(d * d, axis=-1), axis=-1))

        row_elems = len(p) * (n * n + 2 * n)
    return _reduce_rows(xr, row_fn, row_elems, chunk_mb).reshape(lead)


def _row_lic(G: type[LieGroup], g: np.ndarray, xr: np.ndarray, w: np.ndarray | None) -> float:
    """max_{k,j} ‖W Ad_{g_k}⁻¹ (ξ^r_k − ξ^r_j)‖ of one sample, exact, by `_pruned_max`.

    With a reference pose g_0 (a translation): Ad_{g_k}⁻¹ = Ad_{g_k⁻¹ g_0} Ad_{g_0}⁻¹, so the value is
    ‖B_k (z_k − z_j)‖ with z = Ad_{g_0}⁻¹ ξ^r centred on its mean and B_k = W Ad_{g_k⁻¹ g_0}, at most
    ‖B_k‖₂ (‖z_k‖ + ‖z_j‖)."""
    if np.isnan(g).any() or np.isnan(xr).any():
        return math.nan
    if not issubclass(G, (SE2, SE3)) and np.isfinite(g).all():
        # Ad_g is a rotation on SO(3) (the identity on Rⁿ): ‖Ad_{g_k}⁻¹(ξ^r_k − ξ^r_j)‖ = ‖ξ^r_k − ξ^r_j‖
        return _row_diameter(xr)
    if not (np.isfinite(g).all() and np.isfinite(xr).all()):
        A = G.Ad(G.inverse(g)) if w is None else G.Ad(G.inverse(g)) * w[:, None]
        P = A @ xr.T[None]  # P[k, :, j] = W Ad_{g_k}⁻¹ ξ^r_j
        own = np.einsum("kak->ka", P)[..., None]
        return float(np.sqrt(np.max(np.sum((own - P) ** 2, axis=-2))))
    # Agents far from g_0 have a large gain ‖B_k‖₂ (≈ 1 + their distance / L): one g_0 per compact cell of
    # agents, each cell's k against every j, keeps the gains near 1 and the bounds tight.
    P = G.translation(g)
    best = 0.0
    for cell in _cells(P, max_cells=16, min_size=4 * _PRUNE_BLOCK):
        g0 = np.eye(g.shape[-1])
        g0[: G.space_dim, -1] = P[cell].mean(axis=0)
        y = G.Ad_inv_apply(g0, xr)
        z = y - y.mean(axis=0)
        B = G.Ad(G.inverse(g[cell]) @ g0)
        if w is not None:
            B = B * w[:, None]
        By = B @ z[cell][..., None]  # (K, n, 1): B_k z_k

        def value(i, js, B=B, By=By, z=z):
            v = By[i] - B[i] @ z[js].T[None]  # (K, n, J): B_k (z_k − z_j), through BLAS
            return np.sqrt(np.sum(v * v, axis=-2))

        best = _pruned_max(np.sqrt(np.sum(z * z, axis=-1)), value, rows=cell,
                           gain=np.linalg.norm(B, ord=2, axis=(-2, -1)), best=best)
        if math.isnan(best):
            return best
    return best


def e_tc(
    G: type[LieGroup],
    g: np.ndarray,
    xi: np.ndarray,
    *,
    length_scale_m: float = 1.0,
    rms: bool = False,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_TC = max(E_RIC, E_LIC)."""
    opts = {"length_scale_m": length_scale_m, "rms": rms, "pairs": pairs, "chunk_mb": chunk_mb}
    return np.maximum(e_ric(G, xi, **opts), e_lic(G, g, xi, **opts))


def _d_window(
    G: type[LieGroup],
    g: np.ndarray,
    *,
    window_steps: int,
    endpoint_only: bool,
    stride_steps: int,
    length_scale_m: float,
    pairs,
    chunk_mb: float,
    left: bool,
) -> np.ndarray:
    g = np.asarray(g, dtype=float)
    if g.ndim != 4:
        raise ValueError(f"expected poses (T, N, d, d), got shape {g.shape}")
    W = int(window_steps)
    stride = int(stride_steps)
    if W < 1 or stride < 1:
        raise ValueError("window_steps and stride_steps must be ≥ 1")
    T, n_agents, d = g.shape[0], g.shape[1], g.shape[-1]
    starts = np.arange(0, max(0, T - W), stride)
    out = np.zeros(len(starts))
    p = _as_pairs(pairs, n_agents)
    if p is None:
        p = _all_ordered_pairs(n_agents)
    p = p[p[:, 0] != p[:, 1]]
    if len(starts) == 0 or len(p) == 0:
        return out
    w = _weights(G, length_scale_m)
    ginv = G.inverse(g)
    offsets = [W] if endpoint_only else range(1, W + 1)
    step = max(1, int(chunk_mb * 1e6 / 8.0 / (3 * T * d * d)))
    for s in range(0, len(p), step):
        k, j = p[s : s + step, 0], p[s : s + step, 1]
        # λ_jk = g_k⁻¹ g_j (left-invariant, for D_LIC) or ρ_jk = g_j g_k⁻¹ (right-invariant, for D_RIC).
        rel = ginv[:, k] @ g[:, j] if left else g[:, j] @ ginv[:, k]
        base_inv = G.inverse(rel[starts])
        for o in offsets:
            x = G.log(base_inv @ rel[starts + o])
            if w is not None:
                x = x * w
            np.maximum(out, np.sqrt(np.max(np.sum(x * x, axis=-1), axis=-1)), out=out)
    return out


def d_lic(
    G: type[LieGroup],
    g: np.ndarray,
    *,
    window_steps: int,
    endpoint_only: bool = False,
    stride_steps: int = 1,
    length_scale_m: float = 1.0,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """D_LIC(t; W) = max_{k≠j} max_{s∈[t,t+W]} ‖log(λ_jk(t)⁻¹ λ_jk(s))‖_W, λ_jk = g_k⁻¹ g_j.

    ``g`` is (T, N, d, d). Entry i is the window starting at sample i·stride_steps (there are ⌈(T−W)/stride⌉).
    ``endpoint_only=True`` evaluates s = t+W only, adequate once the motion is periodic or steady.
    """
    return _d_window(
        G,
        g,
        window_steps=window_steps,
        endpoint_only=endpoint_only,
        stride_steps=stride_steps,
        length_scale_m=length_scale_m,
        pairs=pairs,
        chunk_mb=chunk_mb,
        left=True,
    )


def d_ric(
    G: type[LieGroup],
    g: np.ndarray,
    *,
    window_steps: int,
    endpoint_only: bool = False,
    stride_steps: int = 1,
    length_scale_m: float = 1.0,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """D_RIC: as `d_lic` with the right-invariant relative pose ρ_jk = g_j g_k⁻¹."""
    return _d_window(
        G,
        g,
        window_steps=window_steps,
        endpoint_only=endpoint_only,
        stride_steps=stride_steps,
        length_scale_m=length_scale_m,
        pairs=pairs,
        chunk_mb=chunk_mb,
        left=False,
    )


# ---------------------------------------------------------------------------------------------------
# Prescribed patterns (docs/math.md#formations, #splay-circles)


def formation_error(
    G: type[LieGroup],
    g: np.ndarray,
    offsets: np.ndarray,
    *,
    length_scale_m: float = 1.0,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_formation = max_{k≠j} ‖log((h_k⁻¹ h_j)⁻¹ g_k⁻¹ g_j)‖_W: how far every relative pose is from the
    formation's, h_k⁻¹ h_j. ``g`` is (..., N, d, d), ``offsets`` (N, d, d); zero exactly at the formation."""
    g = np.asarray(g, dtype=float)
    h = np.asarray(offsets, dtype=float)
    lead, n_agents, d = g.shape[:-3], g.shape[-3], g.shape[-1]
    if h.shape != (n_agents, d, d):
        raise ValueError(f"formation_error: {n_agents} poses of {d}×{d} need offsets of that shape, got {h.shape}")
    p = _as_pairs(pairs, n_agents)
    flat = g.reshape(-1, n_agents, d, d)
    if p is None and n_agents > ALL_PAIRS_MAX_N and not _is_se(G) and len(flat):
        # (h_k⁻¹ h_j)⁻¹ g_k⁻¹ g_j = h_j⁻¹ (x_k⁻¹ x_j) h_j with the virtual poses x = g h⁻¹, and on SO(3) and Rⁿ the
        # norm of a log is invariant under that conjugation: E_formation is the diameter of the x.
        x = flat @ G.inverse(h)
        return np.array([_row_group_diameter(G, row) for row in x]).reshape(lead)
    if p is None:
        p = _all_ordered_pairs(n_agents)
    p = p[p[:, 0] != p[:, 1]]
    out = np.zeros(len(flat))
    if len(p) == 0 or len(flat) == 0:
        return out.reshape(lead)
    w = _weights(G, length_scale_m)
    ginv, hinv = G.inverse(flat), G.inverse(h)
    # (h_k⁻¹ h_j)⁻¹ = h_j⁻¹ h_k, one per pair
    target_inv = hinv[p[:, 1]] @ h[p[:, 0]]
    step = max(1, int(chunk_mb * 1e6 / 8.0 / (3 * len(flat) * d * d)))
    for s in range(0, len(p), step):
        k, j = p[s : s + step, 0], p[s : s + step, 1]
        x = G.log(target_inv[s : s + step] @ (ginv[:, k] @ flat[:, j]))
        if w is not None:
            x = x * w
        np.maximum(out, np.sqrt(np.max(np.sum(x * x, axis=-1), axis=-1)), out=out)
    return out.reshape(lead)


def _row_group_diameter(G: type[LieGroup], x: np.ndarray) -> float:
    """max_{k,j} ‖log(x_k⁻¹ x_j)‖ of one sample (N, d, d) on SO(3) or Rⁿ, exact, by `_pruned_max`: the norm of the
    log is a distance there (the rotation angle, the Euclidean one), so the triangle inequality through a centre c
    (the rotation nearest the chordal mean) bounds every pair by ‖log(c⁻¹ x_k)‖ + ‖log(c⁻¹ x_j)‖."""
    if not np.isfinite(x).all():
        return math.nan
    if issubclass(G, Rn):
        return _row_diameter(G.log(x))
    u, _, vt = np.linalg.svd(x.mean(axis=0))
    c = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    spread = np.linalg.norm(G.log(c.T @ x), axis=-1)

    def value(ks, js):
        return np.linalg.norm(G.log(np.swapaxes(x[ks], -1, -2)[:, None] @ x[js][None]), axis=-1)

    return _pruned_max(spread, value)


def _headings(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=float)
    return np.arctan2(g[..., 1, 0], g[..., 0, 0])


def phase_order(G: type[LieGroup], g: np.ndarray, *, harmonics: int) -> np.ndarray:
    """|p_m| = |(1/N) Σ_k e^{i m θ_k}| for m = 1..harmonics, shape (..., harmonics), from SE(2) headings.

    All zero for m = 1..⌊N/2⌋ exactly at the splay state (phases evenly spaced)."""
    if not issubclass(G, SE2):
        raise ValueError(f"phase_order needs SE2 headings, got {G.name}")
    theta = _headings(g)
    m = np.arange(1, harmonics + 1, dtype=float)
    z = np.exp(1j * theta[..., None] * m).mean(axis=-2)
    return np.abs(z)


def steering_centres(G: type[LieGroup], g: np.ndarray, *, omega0: float) -> np.ndarray:
    """c_k = r_k + R_k e2 / ω0 (m), the centre of the circle agent k drives at the turning rate ω0."""
    if not issubclass(G, SE2):
        raise ValueError(f"steering_centres needs SE2, got {G.name}")
    g = np.asarray(g, dtype=float)
    return g[..., :2, 2] + g[..., :2, 1] / omega0


def phase_pattern_error(G: type[LieGroup], g: np.ndarray, phases_rad: np.ndarray) -> np.ndarray:
    """max_{k,j} |wrap((θ_j − θ_k) − (ψ_j − ψ_k))| (rad): how far the headings are from the pattern ψ."""
    if not issubclass(G, SE2):
        raise ValueError(f"phase_pattern_error needs SE2 headings, got {G.name}")
    v = _headings(g) - np.asarray(phases_rad, dtype=float)  # virtual phases
    n_agents = v.shape[-1]
    if n_agents <= ALL_PAIRS_MAX_N:
        d = v[..., None, :] - v[..., :, None]
        return np.max(np.abs((d + np.pi) % (2.0 * np.pi) - np.pi), axis=(-2, -1))
    # On the circle the farthest phase from v_k is one of the two nearest to v_k + π: sort once, look those up.
    flat = v.reshape(-1, n_agents)
    out = np.empty(len(flat))
    for i, row in enumerate(flat):
        u = np.mod(row, 2.0 * np.pi)
        order = np.argsort(u)
        at = np.searchsorted(u[order], np.mod(u + np.pi, 2.0 * np.pi))
        partners = order[np.stack([(at - 1) % n_agents, at % n_agents], axis=-1)]  # (N, 2)
        d = row[partners] - row[:, None]
        out[i] = np.max(np.abs((d + np.pi) % (2.0 * np.pi) - np.pi)) if np.isfinite(row).all() else math.nan
    return out.reshape(v.shape[:-1])
