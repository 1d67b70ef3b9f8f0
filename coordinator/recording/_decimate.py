"""What the recording of a large swarm draws instead of every agent, as arrays (pure numpy, no Rerun).

The scenario's `[recording]` table (swarm.scenario.RecordingSpec) says which agents are drawn in full (label,
body axes, trail, estimate); the others are one point cloud per tick. Above `graph_view_max_agents` the graph
view gives way to a summary of the link states and of the delivered in-degree; above `series_max_agents` the
per-agent series to aggregates, among them quantiles of each agent's disagreement with the swarm. The truth is
logged whole whatever is drawn: `swarm check` reads it, not these pictures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm import metrics as M
from swarm.scenario import Scenario
from swarm.trajectory import DeliveredEdges

__all__ = [
    "CLOUD",
    "DISAGREEMENT_NAMES",
    "IN_DEGREE_NAMES",
    "LINK_COUNT_NAMES",
    "Drawn",
    "LinkSummary",
    "disagreement_quantiles",
    "drawn",
    "great_circles",
    "in_degree",
    "in_degree_quantiles",
    "link_summary",
    "rotation_axis_points",
    "row_quantiles",
]

CLOUD = (175, 195, 225, 170)  # the agents not drawn in full: one colour, a point each
LINK_COUNT_NAMES = ["up (delivered)", "lossy", "failed"]
IN_DEGREE_NAMES = ["in-degree min", "in-degree p50", "in-degree p90", "in-degree max"]
DISAGREEMENT_QUANTILES = (0.5, 0.9, 1.0)
DISAGREEMENT_NAMES = ["per-agent disagreement p50", "per-agent disagreement p90", "per-agent disagreement max"]
LOG10_FLOOR = -16.0


@dataclass(frozen=True)
class Drawn:
    """Which agents a recording draws in full, and which views it keeps, for a swarm of `n` agents."""

    n: int
    full: np.ndarray  # (K,) sorted ids drawn with label, axes, trail, estimate
    rest: np.ndarray  # (N − K,) sorted ids drawn as the point cloud
    graph_view: bool  # the graph view (else the link-state and in-degree summary)
    per_agent_series: bool  # one line per agent (else aggregates)

    @property
    def decimated(self) -> bool:
        """Some agents are drawn as the cloud only."""
        return len(self.rest) > 0

    def columns(self, x: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """x (B, N, ...) at the agents `ids` (x itself when they are all of them, in order)."""
        return x if len(ids) == self.n else x[:, ids]


def drawn(sc: Scenario) -> Drawn:
    spec, n = sc.recording_spec, sc.n_agents
    full = spec.full_ids(n)
    rest = np.setdiff1d(np.arange(n), full)
    return Drawn(n=n, full=full, rest=rest, graph_view=n <= spec.graph_view_max_agents,
                 per_agent_series=n <= spec.series_max_agents)


def rotation_axis_points(R: np.ndarray, omega: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """SO(3) attitudes (..., 3, 3) and body angular velocities ω (..., 3) → (points (..., 3), ok (...)): each
    agent's rotation axis in the world frame, R ω / ‖R ω‖, as a point on a sphere of this radius about the origin;
    a swarm rotating about one common axis (E_RIC → 0) is one spot on it. `ok`: a finite, non-zero rotation."""
    w = np.einsum("...ij,...j->...i", np.asarray(R, dtype=float), np.asarray(omega, dtype=float))
    norm = np.linalg.norm(w, axis=-1)
    ok = np.isfinite(norm) & (norm > 1e-9)
    return radius_m * w / np.where(ok, norm, 1.0)[..., None], ok


def great_circles(radius_m: float, *, k: int = 64) -> np.ndarray:
    """(3, k + 1, 3): the sphere's equator and two meridians, to draw it faint."""
    a = np.linspace(0.0, 2 * np.pi, k + 1)
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    return radius_m * np.stack([np.stack([c, s, z], -1), np.stack([c, z, s], -1), np.stack([z, c, s], -1)])


def row_quantiles(x: np.ndarray, qs) -> np.ndarray:
    """(B, Q) quantiles of each row of x (B, N) over its finite entries (linear, as np.quantile), NaN for a row
    with none: np.nanquantile goes row by row in Python."""
    x = np.sort(np.where(np.isfinite(x), x, np.inf), axis=1)  # the missing last
    count = np.isfinite(x).sum(axis=1)
    pos = np.asarray(qs, dtype=float)[None, :] * np.maximum(count - 1, 0)[:, None]
    lo = np.floor(pos).astype(np.intp)
    hi = np.minimum(lo + 1, np.maximum(count - 1, 0)[:, None])
    a, b = np.take_along_axis(x, lo, axis=1), np.take_along_axis(x, hi, axis=1)
    with np.errstate(invalid="ignore"):
        out = a + (pos - lo) * np.where(hi > lo, b - a, 0.0)
    out[count == 0] = np.nan
    return out


def in_degree(edges: DeliveredEdges, n: int) -> np.ndarray:
    """(B, N) delivered in-degree of each agent per tick, self-loops left out."""
    up = edges.without_self_loops()
    counts = up.counts()
    rows = np.repeat(np.arange(len(counts)), counts)
    deg = np.zeros((len(counts), n))
    np.add.at(deg, (rows, np.asarray(up.receiver, dtype=np.intp)), 1.0)
    return deg


@dataclass(frozen=True)
class LinkSummary:
    """Per tick: how many links of the schedule are up / lossy / failed, and the delivered in-degree over the live
    agents (min, p50, p90, max)."""

    counts: np.ndarray  # (B, 3)
    in_degree: np.ndarray  # (B, 4), NaN where no agent is alive


def link_summary(up: np.ndarray, lossy: np.ndarray, failed: np.ndarray, edges: DeliveredEdges,
                 alive: np.ndarray) -> LinkSummary:
    """From LinkStates.states' (B, E) masks and the delivered edges of the same ticks."""
    counts = np.stack([up.sum(axis=1), lossy.sum(axis=1), failed.sum(axis=1)], axis=1).astype(float)
    return LinkSummary(counts=counts, in_degree=in_degree_quantiles(edges, alive))


def in_degree_quantiles(edges: DeliveredEdges, alive: np.ndarray) -> np.ndarray:
    """(B, 4) min, p50, p90, max of the delivered in-degree over the live agents; NaN where none is alive."""
    alive = np.asarray(alive, dtype=bool)
    return row_quantiles(np.where(alive, in_degree(edges, alive.shape[1]), np.nan), [0.0, 0.5, 0.9, 1.0])


def disagreement_quantiles(G, law, aux: np.ndarray, alive: np.ndarray, *, length_scale_m: float) -> np.ndarray:
    """(B, 3) log10 of the p50, p90 and max over the live agents of each one's disagreement with the swarm,
    ‖η_k − η̄‖_W: its estimate of the common motion (the law's η^l_k) against the live agents' mean, in the
    weighted norm of the convergence report (E_eta_l is the largest pairwise one)."""
    alive = np.asarray(alive, dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        eta = np.where(alive[..., None], law.eta_left(np.asarray(aux, dtype=float)), np.nan)
        mean = np.nanmean(eta, axis=1, keepdims=True)
        d = M.weighted_norm(G, eta - mean, length_scale_m=length_scale_m)
        return np.log10(np.maximum(row_quantiles(d, DISAGREEMENT_QUANTILES), 10.0 ** LOG10_FLOOR))
