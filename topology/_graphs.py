"""Graph generators. An edge (j, k) means j ⇝ k: j's messages reach k (a_kj = 1)."""

from __future__ import annotations

import numpy as np

__all__ = [
    "binary_tree",
    "complete",
    "path",
    "random_directed",
    "ring",
    "star",
    "switch_base",
    "symmetrise",
    "to_adjacency",
]


def _arr(edges) -> np.ndarray:
    a = np.asarray(list(edges), dtype=np.intp).reshape(-1, 2)
    if len(a):
        a = np.unique(a, axis=0)  # one row per directed link, in a canonical order
    return a


def symmetrise(edges: np.ndarray) -> np.ndarray:
    e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    return _arr(np.concatenate([e, e[:, ::-1]]))


def ring(n: int, *, directed: bool = False) -> np.ndarray:
    if n < 2:
        return _arr([])
    e = _arr((k, (k + 1) % n) for k in range(n))
    return e if directed else symmetrise(e)


def path(n: int, *, directed: bool = False) -> np.ndarray:
    e = _arr((k, k + 1) for k in range(n - 1))
    return e if directed else symmetrise(e)


def star(n: int, *, directed: bool = False) -> np.ndarray:
    e = _arr((0, k) for k in range(1, n))
    return e if directed else symmetrise(e)


def binary_tree(n: int, *, directed: bool = False) -> np.ndarray:
    """parent(k) = ⌊(k − 1)/2⌋ (docs/math.md#uniform-connectivity); directed: parent ⇝ child."""
    e = _arr(((k - 1) // 2, k) for k in range(1, n))
    return e if directed else symmetrise(e)


def complete(n: int) -> np.ndarray:
    return _arr((j, k) for j in range(n) for k in range(n) if j != k)


_RANDOM_ROWS = 256  # rows of the (n, n) draw at a time: 10,000 agents draw 20 MB at once, not 800 MB


def random_directed(n: int, *, p: float, rng: np.random.Generator) -> np.ndarray:
    """Each ordered pair j ⇝ k (j ≠ k) with probability p: the (n, n) uniform draw, made in slices of rows (the
    generator's stream is the same whatever the slices), so the graph of a seed is the same at any N."""
    parts = []
    for lo in range(0, n, _RANDOM_ROWS):
        mask = rng.random((min(_RANDOM_ROWS, n - lo), n)) < p
        k, j = np.nonzero(mask)
        k = k + lo
        keep = k != j
        parts.append(np.stack([j[keep], k[keep]], axis=1))
    e = np.concatenate(parts) if parts else np.zeros((0, 2), dtype=np.intp)
    return _arr(e)


def switch_base(n: int) -> np.ndarray:
    """The `switch` base digraph (docs/math.md#uniform-connectivity): ring k → k+1 plus chords k → k+3 for even k."""
    ring_edges = [(k, (k + 1) % n) for k in range(n)]
    chords = [(k, (k + 3) % n) for k in range(0, n, 2) if (k + 3) % n != k]
    return _arr(e for e in ring_edges + chords if e[0] != e[1])


def to_adjacency(edges: np.ndarray, n: int) -> np.ndarray:
    """a[k, j] = 1 when j ⇝ k."""
    a = np.zeros((n, n), dtype=np.uint8)
    e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    a[e[:, 1], e[:, 0]] = 1
    return a
