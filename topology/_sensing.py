"""Relative sensing: what each agent's sensors tell it of the agents around it, and private frames. Pure, seeded.

In `sensing.mode = "relative"` the world plays every agent's relative sensors: at each tick it gives agent k the
relative pose λ_jk = g_k⁻¹ g_j (j seen from k's body frame) of every agent j that k could hear (an in-link of the
schedule's union) and senses: within `range_m` and inside the field of view (a cone of full angle `fov_rad` about
the body axis e1, SE(2) / SE(3)), judged on the true λ. What is delivered is λ̃ = λ·exp(ε), ε Gaussian in the Lie
algebra (σ_rot on the rotational components, σ_trans on the translational ones). The noise of link j ⇝ k at tick t
is a pure function of (seed, j, k, t) — the channel model's counter-based hash, vectorised — so the world and the
reference swarm draw the very same numbers, whoever asks first and in whatever batch.

Private frames: agent k sees every absolute quantity in a fixed frame of its own, f_k·g_k instead of g_k; the
offsets f_k are a seeded draw of the scenario (`frame_offsets`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SensedEdges", "SensorModel", "frame_offsets", "normal_draws", "uniform_draws"]

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)
_STREAM_NOISE = 16  # the first of the sensor's streams (the channel model's are 1..4): 2 per algebra component


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """topology._channel._splitmix64 over uint64 arrays (numpy's unsigned arithmetic wraps modulo 2⁶⁴)."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def uniform_draws(seed: int, src, dst, index, stream) -> np.ndarray:
    """topology._channel.uniform over arrays (broadcast): a uniform in [0, 1) per element, a function of its
    arguments alone, bit for bit the scalar's."""
    return _stream_draws(_hash_prefix(seed, src, dst, index), stream)


def _mix(h: np.ndarray, part) -> np.ndarray:
    p = np.asarray(part, dtype=np.int64).astype(np.uint64)  # two's complement, as the scalar's `& mask`
    return _splitmix64(h ^ p)


def _hash_prefix(seed: int, src, dst, index) -> np.ndarray:
    """The hash after (seed, src, dst, index): what the streams of one draw share."""
    h = _splitmix64(np.asarray(seed & 0xFFFFFFFFFFFFFFFF, dtype=np.uint64))
    for part in (src, dst, index):
        h = _mix(h, part)
    return h


def _stream_draws(prefix: np.ndarray, stream) -> np.ndarray:
    return (_mix(prefix, stream) >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def normal_draws(seed: int, src, dst, index, component) -> np.ndarray:
    """Standard normals, one per element (broadcast), by Box–Muller from two of the hash's streams per component
    (their common prefix hashed once)."""
    base = _STREAM_NOISE + 2 * np.asarray(component, dtype=np.int64)
    prefix = _hash_prefix(seed, src, dst, index)
    u1 = _stream_draws(prefix, base)
    u2 = _stream_draws(prefix, base + 1)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)


@dataclass(frozen=True, eq=False)
class SensedEdges:
    """What the sensors gave at one tick: edges (j, k), sorted by receiver k then source j, and λ̃_jk."""

    edges: np.ndarray  # (E, 2) int
    lam: np.ndarray  # (E, d, d)

    def into(self, receivers: np.ndarray) -> SensedEdges:
        """The rows whose receiver is one of `receivers`."""
        keep = np.isin(self.edges[:, 1], receivers)
        return SensedEdges(self.edges[keep], self.lam[keep])


class SensorModel:
    """The relative sensors of a scenario's agents (module docstring). `candidates`: the (j, k) pairs a sensor
    may report, (E, 2); the schedule's union, sorted by receiver then source."""

    def __init__(self, sc, candidates: np.ndarray) -> None:
        s = sc.sensing
        self.group = G = sc.lie_group()
        e = np.unique(np.asarray(candidates, dtype=np.intp).reshape(-1, 2), axis=0)
        self.candidates = e[np.lexsort((e[:, 0], e[:, 1]))]
        self.range_m = s.range_m
        self.half_fov = None if s.fov_rad is None or s.fov_rad >= 2.0 * math.pi else 0.5 * s.fov_rad
        rot = _rotational_components(G)
        self.sigma = np.where(rot, s.sigma_rot_rad, s.sigma_trans_m).astype(float)
        self.noisy = bool((self.sigma > 0).any())
        self.seed = int(np.random.SeedSequence([sc.seed, 4]).generate_state(1, dtype=np.uint64)[0])

    def sense(self, g_world_agent: np.ndarray, tick: int, *, receivers: np.ndarray | None = None) -> SensedEdges:
        """λ̃_jk at `tick` from the true poses (N, d, d), for the candidates into `receivers` (None: all)."""
        G, e = self.group, self.candidates
        if receivers is not None and len(receivers) < len(g_world_agent):
            e = e[np.isin(e[:, 1], receivers)]
        g = np.asarray(g_world_agent, dtype=float)
        lam = np.asarray(G.relative_at(g, e[:, 1], e[:, 0])).reshape(len(e), G.matrix_dim, G.matrix_dim)
        keep = self._seen(lam)
        if keep is not None:
            e, lam = e[keep], lam[keep]
        if self.noisy and len(e):
            eps = normal_draws(self.seed, e[:, :1], e[:, 1:], tick, np.arange(G.dim)[None, :])  # (E, n)
            lam = lam @ G.exp(eps * self.sigma)
        return SensedEdges(e, lam)

    def _seen(self, lam: np.ndarray) -> np.ndarray | None:
        if self.range_m is None and self.half_fov is None:
            return None
        t = self.group.translation(lam)
        dist = np.linalg.norm(t, axis=-1)
        keep = np.ones(len(lam), dtype=bool)
        if self.range_m is not None:
            keep &= dist < self.range_m
        if self.half_fov is not None:
            # the bearing of j off k's body axis e1: arccos(t·e1 / ‖t‖); an agent at k's very position is seen
            cos = np.divide(t[:, 0], dist, out=np.ones_like(dist), where=dist > 0)
            keep &= np.arccos(np.clip(cos, -1.0, 1.0)) <= self.half_fov
        return keep


def _rotational_components(G) -> np.ndarray:
    """Which components of an algebra vector ξ = (v, ω) are rotational."""
    rot = np.zeros(G.dim, dtype=bool)
    if G.name == "SO3":
        rot[:] = True
    elif G.space_dim:  # SE(n): (v, ω), the translational components first
        rot[G.space_dim:] = True
    return rot


def frame_offsets(sc) -> np.ndarray | None:
    """With `sensing.private_frames`, each agent's fixed frame offset f_k (N, d, d): a seeded draw (a uniform
    rotation, a translation within ±10 m); None without."""
    if not sc.sensing.private_frames:
        return None
    return sc.lie_group().random(sc.rng("frames"), (sc.n_agents,), position_scale=10.0)
