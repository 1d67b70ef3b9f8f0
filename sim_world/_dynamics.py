"""World dynamics: the exact zero-order-hold integration g ← g·exp(dt ξ)."""

from __future__ import annotations

import numpy as np

from swarm.lie import LieGroup

__all__ = ["integrate", "orthonormalise"]


def orthonormalise(G: type[LieGroup], g: np.ndarray) -> np.ndarray:
    """One Newton step of the polar decomposition, R ← R (3I − RᵀR)/2.

    Products of exact rotations drift from SO(n) by round-off only (~1e-16 a step); one Newton step removes
    that drift quadratically and costs two small matmuls, where an SVD per agent per step would dominate the
    run time of a 10,000-agent swarm."""
    k = G.space_dim
    if k == 0:
        return g
    R = g[..., :k, :k]
    RtR = np.swapaxes(R, -1, -2) @ R
    out = g.copy()
    out[..., :k, :k] = R @ (1.5 * np.eye(k) - 0.5 * RtR)
    return out


def integrate(G: type[LieGroup], g_world_agent: np.ndarray, xi: np.ndarray, *, dt_s: float) -> np.ndarray:
    return orthonormalise(G, g_world_agent @ G.exp(dt_s * np.asarray(xi, dtype=float)))
