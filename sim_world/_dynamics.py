"""World dynamics: the exact zero-order-hold integration g ← g·exp(dt ξ)."""

from __future__ import annotations

import numpy as np

from swarm.lie import LieGroup

__all__ = ["apply_increment", "integrate", "orthonormalise"]


def _entries(g: np.ndarray) -> list[list[np.ndarray]]:
    """g[..., i, j] as contiguous arrays: a stack of 3×3 or 4×4 products then costs a few passes over
    contiguous memory, where np.matmul pays ~100 ns of set-up per matrix and strided reads cost 5×."""
    d = g.shape[-1]
    rows = np.ascontiguousarray(np.moveaxis(g.reshape(*g.shape[:-2], d * d), -1, 0))
    return [[rows[i * d + j] for j in range(d)] for i in range(d)]


def _newton_polar(R: list[list[np.ndarray]]) -> list[list[np.ndarray]]:
    """R (3I − RᵀR)/2 entrywise, each sum taken in increasing index as a matrix product takes it."""
    k = len(R)
    RtR = [[sum((R[m][i] * R[m][j] for m in range(1, k)), R[0][i] * R[0][j]) for j in range(k)] for i in range(k)]
    M = [[(1.5 if i == j else 0.0) - 0.5 * RtR[i][j] for j in range(k)] for i in range(k)]
    return [[sum((R[i][m] * M[m][j] for m in range(1, k)), R[i][0] * M[0][j]) for j in range(k)] for i in range(k)]


def _write(out: np.ndarray, R: list[list[np.ndarray]], p: list[np.ndarray] | None) -> np.ndarray:
    k = len(R)
    for i in range(k):
        for j in range(k):
            out[..., i, j] = R[i][j]
    if p is not None:
        for i in range(k):
            out[..., i, k] = p[i]
        out[..., k, :k] = 0.0
        out[..., k, k] = 1.0
    return out


def orthonormalise(G: type[LieGroup], g: np.ndarray) -> np.ndarray:
    """One Newton step of the polar decomposition, R ← R (3I − RᵀR)/2.

    Products of exact rotations drift from SO(n) by round-off only (~1e-16 a step); one Newton step removes
    that drift quadratically and costs two small matrix products, where an SVD per agent per step would
    dominate the run time of a 10,000-agent swarm."""
    k = G.space_dim
    if k == 0:
        return g
    g = np.asarray(g, dtype=float)
    e = _entries(g)
    out = g.copy()
    return _write(out, _newton_polar([row[:k] for row in e[:k]]), None)


def apply_increment(G: type[LieGroup], g_world_agent: np.ndarray, h: np.ndarray) -> np.ndarray:
    """g·h, re-orthonormalised: the world step once the body increment h = exp(dt ξ) is known."""
    k = G.space_dim
    g = np.asarray(g_world_agent, dtype=float)
    h = np.asarray(h, dtype=float)
    if k == 0:
        return g @ h
    a, b = _entries(g), _entries(h)
    R = [[sum((a[i][m] * b[m][j] for m in range(1, k)), a[i][0] * b[0][j]) for j in range(k)] for i in range(k)]
    has_p = G.matrix_dim > k  # SE(n); SO(3) poses are the bare rotation
    p = [sum((a[i][m] * b[m][k] for m in range(1, k)), a[i][0] * b[0][k]) + a[i][k] for i in range(k)] if has_p \
        else None
    out = np.empty(np.broadcast_shapes(g.shape, h.shape))
    return _write(out, _newton_polar(R), p)


def integrate(G: type[LieGroup], g_world_agent: np.ndarray, xi: np.ndarray, *, dt_s: float) -> np.ndarray:
    return apply_increment(G, g_world_agent, G.exp(dt_s * np.asarray(xi, dtype=float)))
