"""World dynamics: the exact zero-order-hold integration g ← g·exp(dt ξ)."""

from __future__ import annotations

import numpy as np

from swarm.lie import LieGroup, batch_shape, entries, pose_buffer, sum_products

__all__ = ["apply_increment", "integrate", "orthonormalise", "world_step"]

# Below this many poses the entry-by-entry path's ~150 numpy calls cost more than np.matmul's per-matrix set-up
# (the world process steps a handful of agents at 50 Hz). The world and the reference step the same N agents,
# so they always take the same path.
_MATMUL_BELOW = 256


_THREE_HALVES_I = {k: 1.5 * np.eye(k) for k in (2, 3)}  # the polar step's 3I/2, per rotation block size


def _polar_step(R: np.ndarray) -> np.ndarray:
    k = R.shape[-1]
    three_halves = _THREE_HALVES_I[k] if k in _THREE_HALVES_I else 1.5 * np.eye(k)
    return R @ (three_halves - 0.5 * (np.swapaxes(R, -1, -2) @ R))


def _newton_polar_into(buf: np.ndarray, d: int, R: list[list[np.ndarray]]) -> None:
    """Entries of R (3I − RᵀR)/2 into the pose buffer, each sum taken in increasing index as matmul takes it.

    Entry by entry over the batch (swarm._lie, "component-major arithmetic"): two stacked 3×3 matmuls cost
    several times more at N = 10,000."""
    k = len(R)
    RtR = [[sum_products([(R[m][i], R[m][j]) for m in range(k)]) for j in range(k)] for i in range(k)]
    M = [[(1.5 if i == j else 0.0) - 0.5 * RtR[i][j] for j in range(k)] for i in range(k)]
    for i in range(k):
        for j in range(k):
            sum_products([(R[i][m], M[m][j]) for m in range(k)], out=buf[i * d + j, ...])


def orthonormalise(G: type[LieGroup], g: np.ndarray) -> np.ndarray:
    """One Newton step of the polar decomposition, R ← R (3I − RᵀR)/2.

    Products of exact rotations drift from SO(n) by round-off only (~1e-16 a step); one Newton step removes
    that drift quadratically and costs two small matrix products, where an SVD per agent per step would
    dominate the run time of a 10,000-agent swarm."""
    k = G.space_dim
    if k == 0:
        return g
    g = np.asarray(g, dtype=float)
    if g.size < _MATMUL_BELOW * g.shape[-1] ** 2:
        out = g.copy()
        out[..., :k, :k] = _polar_step(g[..., :k, :k])
        return out
    d = g.shape[-1]
    e = entries(g, 2)
    buf, out = pose_buffer(g.shape[:-2], d)
    buf[...] = e
    _newton_polar_into(buf, d, [[e[i * d + j] for j in range(k)] for i in range(k)])
    return out


def apply_increment(G: type[LieGroup], g_world_agent: np.ndarray, h: np.ndarray) -> np.ndarray:
    """g·h, re-orthonormalised: the world step once the body increment h = exp(dt ξ) is known.

    The pose comes back component-major (swarm._lie.pose_buffer), as exp gives h: the next step reads its
    entries without a transposing copy."""
    k = G.space_dim
    g = np.asarray(g_world_agent, dtype=float)
    h = np.asarray(h, dtype=float)
    if k == 0:
        return g @ h
    if max(g.size, h.size) < _MATMUL_BELOW * g.shape[-1] ** 2:
        out = g @ h
        out[..., :k, :k] = _polar_step(out[..., :k, :k])
        return out
    d = g.shape[-1]
    a, b = entries(g, 2), entries(h, 2)
    buf, out = pose_buffer(batch_shape(g.shape[:-2], h.shape[:-2]), d)
    R = [[sum_products([(a[i * d + m], b[m * d + j]) for m in range(k)]) for j in range(k)] for i in range(k)]
    _newton_polar_into(buf, d, R)
    if d > k:  # SE(n): translation r_g + R_g r_h, summed as the homogeneous product sums it; SO(3) has none
        for i in range(k):
            sum_products([(a[i * d + m], b[m * d + k]) for m in range(k)], out=buf[i * d + k, ...])
            buf[i * d + k, ...] += a[i * d + k]
        buf[k * d : k * d + k] = 0.0
        buf[d * d - 1] = 1.0
    return out


def integrate(G: type[LieGroup], g_world_agent: np.ndarray, xi: np.ndarray, *, dt_s: float) -> np.ndarray:
    return apply_increment(G, g_world_agent, G.exp(dt_s * np.asarray(xi, dtype=float)))


def world_step(G: type[LieGroup], g_world_agent: np.ndarray, xi: np.ndarray, alive: np.ndarray | None, *,
               dt_s: float, h: np.ndarray | None = None) -> np.ndarray:
    """The world's tick, shared by the world node and the reference swarm: every agent's pose g·exp(dt ξ) from the
    applied velocities `xi` (N, n), re-orthonormalised; an agent that is not `alive` (N,) bool (None: all are)
    neither moves nor turns. `h` (N, d, d): exp(dt ξ) already taken (as the law took it), not taken again."""
    g_next = apply_increment(G, g_world_agent, G.exp(dt_s * np.asarray(xi, dtype=float)) if h is None else h)
    if alive is not None and not alive.all():
        dead = ~np.asarray(alive, dtype=bool)
        g_next[dead] = np.asarray(g_world_agent)[dead]
    return g_next
