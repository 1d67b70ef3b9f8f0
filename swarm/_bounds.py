"""Pairwise-maximum errors as `BoundedSeries`: cheap bounds at every sample, the exact value where asked (pure numpy).

Each builder mirrors one exact metric of `swarm._metrics` and computes its exact values with the very same function
(`_row_diameter`, `_row_lic`, `_row_group_diameter` on the same arrays), so a figure read from the series is the float
the metric returns. Up to `ALL_PAIRS_MAX_N` agents (or with fewer than two) the series is the metric's array itself.

The bounds per sample, O(N) (docs/math.md#metrics): above, the triangle inequality through the centre(s) that
`_pruned_max` prunes with, gain_k·(spread_k + max spread), the largest over the agents; below, real pairs, every k
against the agent farthest from the centre (both ways where the value is not symmetric). Both are widened by a
relative 1e-7 (the pruned maximum's own slack is 1e-9) and by 1e-12 of the sample's scale (what rounding can move
a float by is some 1e-16 of it), so that they hold for the floats the exact functions return. A sample with any
non-finite datum has no bounds (−inf, +inf): it is evaluated.
"""

from __future__ import annotations

import numpy as np

from swarm import _metrics as M
from swarm._convergence import BoundedSeries
from swarm._lie import LieGroup, Rn

__all__ = ["diameter_bounded", "e_lic_bounded", "e_ric_bounded", "formation_error_bounded"]

_REL = 1e-7
_ABS = 1e-12
_CHUNK_ELEMS = 4_000_000  # samples × agents × components per chunk of the bounds (~32 MB a temporary)


def _widened(lo: np.ndarray, hi: np.ndarray, scale: np.ndarray, finite: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.where(finite, lo * (1.0 - _REL) - _ABS * scale, -np.inf)
    hi = np.where(finite, hi * (1.0 + _REL) + _ABS * scale, np.inf)
    return lo, hi


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", x, x))  # a reduction over a short last axis: einsum is the fast one


def _diameter_bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of max_{k,j} ‖x_k − x_j‖ per sample of x (T, N, n), centred on the agents' mean as `_row_diameter`."""
    T, n_agents, n = x.shape
    lo, hi, scale, finite = np.empty(T), np.empty(T), np.empty(T), np.empty(T, dtype=bool)
    step = max(1, _CHUNK_ELEMS // max(1, n_agents * n))
    with np.errstate(invalid="ignore", over="ignore"):
        for s in range(0, T, step):
            sl = slice(s, min(T, s + step))
            xs = x[sl]
            finite[sl] = np.isfinite(xs).all(axis=(-2, -1))
            spread = _norm(xs - xs.mean(axis=-2, keepdims=True))
            far = np.argmax(np.where(np.isfinite(spread), spread, -1.0), axis=-1)
            hi[sl] = 2.0 * spread.max(axis=-1)
            lo[sl] = _norm(xs - xs[np.arange(len(xs)), far][:, None]).max(axis=-1)
            scale[sl] = _norm(xs).max(axis=-1)
    return _widened(lo, hi, scale, finite)


def diameter_bounded(x: np.ndarray, G: type[LieGroup] | None = None, *, length_scale_m: float = 1.0) -> BoundedSeries:
    """diam{x_k} (weighted on SE(n) when G is given) over the agent axis of x (T, N, n), as `_metrics._diam`."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 3:
        raise ValueError(f"diameter_bounded: expected (T, N, n), got {x.shape}")
    n_agents = x.shape[1]
    if n_agents <= M.ALL_PAIRS_MAX_N:
        return BoundedSeries.of(M._diam(x, G, length_scale_m=length_scale_m, rms=False, pairs=None,
                                        chunk_mb=M._DEFAULT_CHUNK_MB))
    w = M._weights(G, length_scale_m)
    xs = x if w is None else x * w
    lo, hi = _diameter_bounds(xs)
    return BoundedSeries(lo, hi, lambda i: M._row_diameter(xs[i]))


def e_ric_bounded(G: type[LieGroup], xi: np.ndarray, *, length_scale_m: float = 1.0) -> BoundedSeries:
    """E_RIC (`_metrics.e_ric`) of velocities (T, N, n) as a `BoundedSeries`."""
    return diameter_bounded(xi, G, length_scale_m=length_scale_m)


def _gain_bound(dist_m: np.ndarray, length_scale_m: float) -> np.ndarray:
    """An upper bound of ‖W Ad_h‖₂ on SE(n) for a pose h whose translation has norm dist_m: Ad_h sends (v, ω) to
    (R v + [p] R ω, R ω) with |[p] R ω| ≤ |p| |ω|, so ‖W Ad_h (v, ω)‖ ≤ ‖[[1/L, |p|/L], [0, 1]] (|v|, |ω|)‖, whose
    largest singular value is closed form."""
    a, b = 1.0 / length_scale_m, dist_m / length_scale_m
    s = a * a + b * b + 1.0
    return np.sqrt(0.5 * (s + np.sqrt(np.maximum(0.0, s * s - 4.0 * a * a))))


def _lic_bounds(G: type[LieGroup], g: np.ndarray, xr: np.ndarray,
                length_scale_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of E_LIC per sample on SE(n) from poses (T, N, d, d) and right velocities (T, N, n), through the
    centres `_row_lic` uses: per cell of agents a translation g_0 to the cell's mean position, z = Ad_{g_0}⁻¹ ξ^r
    centred, gain_k ≥ ‖W Ad_{g_k⁻¹ g_0}‖₂. The cells are those of the last sample with finite poses (any split
    gives valid bounds; a recent one gives tight ones near the end of the run, where thresholds are decided)."""
    T = g.shape[0]
    w = M._weights(G, length_scale_m)
    P = G.translation(g)
    finite = np.isfinite(g).all(axis=(-3, -2, -1)) & np.isfinite(xr).all(axis=(-2, -1))
    lo, hi, scale = np.zeros(T), np.zeros(T), np.zeros(T)
    if not finite.any():
        return _widened(lo, hi, scale, finite)
    cells = M._cells(P[np.flatnonzero(finite)[-1]], max_cells=16, min_size=4 * M._PRUNE_BLOCK)
    cell_of = np.empty(g.shape[1], dtype=np.intp)
    for c, members in enumerate(cells):
        cell_of[members] = c
    g0 = np.broadcast_to(np.eye(g.shape[-1]), (len(cells), *g.shape[-2:])).copy()
    agents = np.arange(g.shape[1])
    for i in np.flatnonzero(finite):
        p, x = P[i], xr[i]
        g0[:, : G.space_dim, -1] = [p[members].mean(axis=0) for members in cells]
        zr = x - x.mean(axis=0)
        # z = Ad_{g_0}⁻¹ ξ^r centred, per cell (C, N, n): linear, so the centring commutes with Ad
        spread = _norm(zr[None] @ np.swapaxes(G.Ad(G.inverse(g0)), -1, -2))
        gain = _gain_bound(_norm(p - g0[cell_of, : G.space_dim, -1]), length_scale_m)
        hi[i] = float(np.max(gain * (spread[cell_of, agents] + spread.max(axis=-1)[cell_of])))
        x_max = float(_norm(x).max())
        far = int(np.argmax(_norm(zr)))
        d = x - x[far]
        own = G.Ad_inv_apply(g[i], d)  # W Ad_{g_k}⁻¹ (ξ^r_k − ξ^r_far), every k
        theirs = -(d @ G.Ad(G.inverse(g[i, far])).T)  # W Ad_{g_far}⁻¹ (ξ^r_far − ξ^r_k)
        if w is not None:
            own, theirs = own * w, theirs * w
        lo[i] = max(float(_norm(own).max()), float(_norm(theirs).max()))
        # what rounding scales with: ‖B_k‖ × ‖Ad_{g_0}⁻¹‖ × |ξ^r| in the exact path, whatever cells it takes
        # (|p_k − p_0| ≤ 2 max |p|, |p_0| ≤ max |p|), and ‖W Ad_{g_k}⁻¹‖ × |ξ^r| here
        p_max = float(_norm(p).max())
        scale[i] = float(_gain_bound(2.0 * p_max, length_scale_m) * _gain_bound(p_max, 1.0)
                         + _gain_bound(p_max, length_scale_m)) * x_max
    return _widened(lo, hi, scale, finite)


def e_lic_bounded(G: type[LieGroup], g: np.ndarray, xi: np.ndarray, *, length_scale_m: float = 1.0) -> BoundedSeries:
    """E_LIC (`_metrics.e_lic`) of poses (T, N, d, d) and left velocities (T, N, n) as a `BoundedSeries`."""
    g = np.asarray(g, dtype=float)
    xi = np.asarray(xi, dtype=float)
    if g.ndim != 4 or g.shape[:-2] != xi.shape[:-1]:
        raise ValueError(f"e_lic_bounded: poses {g.shape} and velocities {xi.shape} must be (T, N, d, d), (T, N, n)")
    if xi.shape[1] <= M.ALL_PAIRS_MAX_N:
        return BoundedSeries.of(M.e_lic(G, g, xi, length_scale_m=length_scale_m))
    xr = M.xi_right(G, g, xi)
    w = M._weights(G, length_scale_m)
    if M._is_se(G):
        lo, hi = _lic_bounds(G, g, xr, length_scale_m)
    else:  # SO(3), Rⁿ: `_row_lic` is the diameter of ξ^r where the poses are finite
        lo, hi = _diameter_bounds(xr)
        ok = np.isfinite(g).all(axis=(-3, -2, -1))
        lo, hi = np.where(ok, lo, -np.inf), np.where(ok, hi, np.inf)
    return BoundedSeries(lo, hi, lambda i: M._row_lic(G, g[i], xr[i], w))


def _so3_diameter_bounds(G: type[LieGroup], x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of max_{k,j} ‖log(x_k⁻¹ x_j)‖ (the rotation angle) per sample of rotations x (T, N, 3, 3), through
    the centre `_row_group_diameter` uses, the rotation nearest the chordal mean."""
    T = x.shape[0]
    finite = np.isfinite(x).all(axis=(-3, -2, -1))
    lo, hi = np.zeros(T), np.zeros(T)
    for i in np.flatnonzero(finite):
        u, _, vt = np.linalg.svd(x[i].mean(axis=0))
        c = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        spread = _norm(G.log(c.T @ x[i]))
        far = int(np.argmax(spread))
        hi[i] = 2.0 * float(spread.max())
        lo[i] = float(_norm(G.log(x[i, far].T @ x[i])).max())
    # the angles are at most π; the log of a rotation near the antipode is the least accurate (some 1e-8 rad), but
    # those are far above any threshold: near one, the angles are small and accurate to some 1e-16 of π
    return _widened(lo, hi, np.full(T, np.pi), finite)


def formation_error_bounded(G: type[LieGroup], g: np.ndarray, offsets: np.ndarray, *,
                            length_scale_m: float = 1.0) -> BoundedSeries:
    """E_formation (`_metrics.formation_error`) as a `BoundedSeries`: bounded on SO(3) and Rⁿ above
    `ALL_PAIRS_MAX_N` agents, where it is the diameter of the virtual poses g h⁻¹; the metric's array otherwise."""
    g = np.asarray(g, dtype=float)
    h = np.asarray(offsets, dtype=float)
    if g.ndim != 4 or g.shape[1] <= M.ALL_PAIRS_MAX_N or M._is_se(G) or len(g) == 0 or h.shape != g.shape[1:]:
        return BoundedSeries.of(M.formation_error(G, g, h, length_scale_m=length_scale_m))
    x = g @ G.inverse(h)
    if issubclass(G, Rn):
        lo, hi = _diameter_bounds(G.log(x))
    else:
        lo, hi = _so3_diameter_bounds(G, x)
    return BoundedSeries(lo, hi, lambda i: M._row_group_diameter(G, x[i]))
