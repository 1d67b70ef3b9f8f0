"""What a recording draws, tick by tick, as arrays: the agents' positions and body axes, trails, each agent's
estimate of the common motion, the links' states, delivery ratios, latency, connectivity windows, the error
series and the palette (the event texts: coordinator/recording/_texts.py).

Pure numpy over batches of ticks (`TickBatch`): no Rerun here, so every piece is tested on its own. Each stateful
piece carries only what the next batch needs of the last one (a trail's last point, a window's tail), never a
tick store. coordinator/recording/_rerun.py turns what these return into Rerun entities.
"""

from __future__ import annotations

import colorsys
import itertools
import math
from dataclasses import dataclass

import numpy as np

from coordinator.recording._decimate import Drawn, drawn, rotation_axis_points
from coordinator.recording._texts import scripted_texts
from swarm import metrics as M
from swarm.report import error_series
from swarm.scenario import Scenario
from swarm.ticks import steps
from swarm.trajectory import DeliveredEdges, TickBatch, Trajectory, unique_ints
from topology import (
    LinkFaults,
    MarkovSchedule,
    ScriptedSchedule,
    apply_live_fault,
    build_schedule,
    edge_roots,
    schedule_edges,
    tightest_window,
)

__all__ = ["MAX_SERIES", "Connectivity", "DeliveryRatio", "ErrorPlot", "Estimates", "FormationTarget", "Geometry",
           "HeldLatency", "LinkArrows", "LinkStates", "Scene", "TickBatch", "Trails", "agent_colours",
           "changed_rows", "error_colours", "error_stride", "estimates",
           "formation_target", "graph_edge_lists", "hold_last", "link_latency", "rgba", "scene_extent_m",
           "so3_ring_radius"]

MAX_SERIES = 32  # more links (or agents) than this: plot their mean and minimum, not one line each
MAX_UP_ARROWS = 600  # more links than this per tick: draw only the lossy and failed ones
LOG10_FLOOR = -16.0
# The coordination errors cost O(N) a tick (swarm/_metrics.py: exact maxima by pruning). Above this many agents
# the error plot takes every s-th tick only (s = ⌈N / budget⌉: a thousand agents at 20 Hz, four a second), so the
# recorder keeps up; the truth is still logged every tick and `swarm check` recomputes from it.
ERROR_AGENTS_PER_TICK = 200
DELIVERY_WINDOW_S = 1.0
MIN_CONN_WINDOW_S = 1.0
CIRCLE_EVERY_S = 0.1  # SE(2) estimated circles: ten a second are enough to see them settle

UP, LOSSY, FAILED = (70, 200, 110, 200), (255, 170, 0, 230), (235, 50, 50, 255)
LINK_PALETTE = np.array([(0, 0, 0, 0), UP, LOSSY, FAILED], dtype=np.uint8)  # by link state code 0..3
SENSED = (110, 150, 255, 170)  # relative sensing: a link whose receiver sensed its sender
GREY = np.array([90, 90, 90], dtype=np.uint8)  # a dead agent in the graph view
_TAB10 = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
          (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
_ERROR_FIXED = {"E_RIC": (80, 160, 255), "E_LIC": (255, 140, 40), "E_TC": (240, 240, 240)}
_ERROR_OTHERS = [(120, 220, 120), (220, 100, 220), (230, 210, 80), (100, 220, 220), (200, 120, 90)]


# -- palette -----------------------------------------------------------------------------------------------------
def agent_colours(n: int) -> np.ndarray:
    """(N, 3) uint8: tab10, then golden-ratio hues, which stay distinct for a long while."""
    cols = list(_TAB10[:n])
    for i in range(len(cols), n):
        r, g, b = colorsys.hsv_to_rgb((0.11 + 0.618034 * i) % 1.0, 0.65, 0.95)
        cols.append((int(255 * r), int(255 * g), int(255 * b)))
    return np.asarray(cols, dtype=np.uint8).reshape(n, 3)


def error_colours(names: list[str]) -> list[tuple[int, int, int]]:
    out, i = [], 0
    for name in names:
        if name in _ERROR_FIXED:
            out.append(_ERROR_FIXED[name])
        else:
            out.append(_ERROR_OTHERS[i % len(_ERROR_OTHERS)])
            i += 1
    return out


def rgba(rgb: np.ndarray, alpha: int) -> np.ndarray:
    return np.concatenate([rgb, np.full((len(rgb), 1), alpha, dtype=np.uint8)], axis=1)


# -- batches -----------------------------------------------------------------------------------------------------
def changed_rows(x: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """Rows of x (B, ...) that differ from the row before them (`before` ahead of the first; None: changed)."""
    diff = np.any((x[1:] != x[:-1]).reshape(max(0, len(x) - 1), int(np.prod(x.shape[1:]))), axis=1)
    first = before is None or bool(np.any(x[0] != before))
    return np.flatnonzero(np.concatenate([[first], diff]))


def hold_last(x: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(B, K) with NaN gaps → each gap holds the value before it (`last` before the first row)."""
    x = np.vstack([np.asarray(last, dtype=float)[None], x])
    idx = np.where(np.isfinite(x), np.arange(len(x))[:, None], 0)
    np.maximum.accumulate(idx, axis=0, out=idx)
    return np.take_along_axis(x, idx, axis=0)[1:]


# -- geometry ----------------------------------------------------------------------------------------------------
def so3_ring_radius(n: int) -> float:
    return max(2.0, 1.6 * n / (2 * math.pi))


def scene_extent_m(sc: Scenario) -> float:
    """A generous half-width of where the swarm goes, for the initial camera (the viewer can be zoomed)."""
    G = sc.lie_group()
    if G.name == "SO3":  # the ring of the agents drawn in full (the attitude sphere of the others sits inside it)
        return so3_ring_radius(len(drawn(sc).full)) + 1.5
    s = sc.init.position_scale
    if sc.init.poses is not None:
        p = np.asarray(sc.init.poses, dtype=float)[:, :-1, -1]
        s = float(np.abs(p).max()) if p.size else s
    return 1.25 * s + 3.0


class Geometry:
    """Where each agent is drawn: its position in 3D (SE(2) in the plane z = 0; SO(3) attitudes at fixed points
    on a circle), its body axes, the point its trail follows."""

    def __init__(self, G, n: int) -> None:
        self.G, self.n = G, n
        self.k_axes = 3 if G.name in ("SO3", "SE3") else 2
        self.has_frames = G.name in ("SO3", "SE3", "SE2")
        self.axis_len_m = 0.6 if G.name == "SO3" else 0.45
        r = so3_ring_radius(n)
        a = 2 * np.pi * np.arange(n) / n
        self._anchors = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], axis=-1)

    def positions(self, g: np.ndarray) -> np.ndarray:
        """(B, N, d, d) → (B, N, 3) points to draw the agents at."""
        if self.G.name == "SO3":
            return np.broadcast_to(self._anchors, (*g.shape[:-2], 3)).copy()
        p = np.asarray(self.G.translation(g), dtype=float)
        out = np.zeros((*p.shape[:-1], 3))
        k = min(3, p.shape[-1])
        out[..., :k] = p[..., :k]
        return out

    def frames(self, g: np.ndarray) -> np.ndarray | None:
        """(B, N, 3, 3) body axes as columns, embedded in 3D; None for R^n."""
        G = self.G
        if G.name in ("SO3", "SE3"):
            return np.asarray(G.rotation(g), dtype=float)
        if G.name == "SE2":
            R = np.zeros((*g.shape[:-2], 3, 3))
            R[..., :2, :2] = G.rotation(g)
            R[..., 2, 2] = 1.0
            return R
        return None

    def body_axes(self, g: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(vectors, origins), (B·N·k, 3) each, of the body axes drawn at P; None for R^n."""
        R = self.frames(g)
        if R is None:
            return None
        vec = (self.axis_len_m * np.swapaxes(R, -1, -2)[..., :self.k_axes, :]).reshape(-1, 3)  # rows: the axes
        return vec, np.repeat(P.reshape(-1, 3), self.k_axes, axis=0)

    def trail_points(self, g: np.ndarray) -> np.ndarray:
        P = self.positions(g)
        if self.G.name == "SO3":  # attitudes stay put: trace the tip of the body x axis instead
            P = P + self.axis_len_m * np.asarray(self.G.rotation(g), dtype=float)[..., :, 0]
        return P


class Trails:
    """One segment per agent and tick, from its previous trail point to this one."""

    def __init__(self, geometry: Geometry) -> None:
        self.geometry = geometry
        self._prev: np.ndarray | None = None

    def segments(self, g: np.ndarray) -> np.ndarray:
        """(B·N, 2, 3)."""
        tips = self.geometry.trail_points(g)
        prev = tips[:1] if self._prev is None else self._prev[None]
        starts = np.concatenate([prev, tips[:-1]], axis=0)
        self._prev = tips[-1].copy()
        return np.stack([starts, tips], axis=2).reshape(-1, 2, 3)


@dataclass(frozen=True)
class Estimates:
    """Each agent's estimate of the common motion, from its own auxiliary state (the η^l_k it encodes), per tick:
    points (SE(2) circle centres, SE(3) axis points), axis segments (SE(3) helix axes, SO(3) rotation axes, R^n
    velocities) and, on every `CIRCLE_EVERY_S`, SE(2) circles. `*_ok` (B, N): which are drawn."""

    points: np.ndarray | None = None  # (B, N, 3)
    points_ok: np.ndarray | None = None
    axes: np.ndarray | None = None  # (B, N, 2, 3)
    axes_ok: np.ndarray | None = None
    circle_rows: np.ndarray | None = None  # (R,) rows of the batch that draw circles
    circles: np.ndarray | None = None  # (K, 41, 3): the circles drawn on those rows, row by row
    circles_ok: np.ndarray | None = None  # (R, N)


_RING = np.stack([np.cos(np.linspace(0.0, 2 * np.pi, 41)), np.sin(np.linspace(0.0, 2 * np.pi, 41)),
                  np.zeros(41)], axis=-1)


def estimates(G, law, b: TickBatch, P: np.ndarray, *, circle_every: int) -> Estimates:
    with np.errstate(invalid="ignore", divide="ignore"):
        eta = law.eta_left(np.asarray(b.aux, dtype=float))
    if G.name == "SE2":
        with np.errstate(invalid="ignore", divide="ignore"):
            fit = M.se2_circle_centres(G, b.g, eta)
        c = np.concatenate([fit.centres_m, np.zeros((*fit.centres_m.shape[:-1], 1))], axis=-1)
        ok = np.isfinite(c).all(axis=-1) & (np.abs(c) < 1e4).all(axis=-1)
        rows = np.flatnonzero(b.ticks % circle_every == 0)
        r = np.abs(np.asarray(fit.radius_m, dtype=float))
        sel = (ok & np.isfinite(r) & (r < 1e3))[rows]
        strips = c[rows][sel][:, None, :] + r[rows][sel][:, None, None] * _RING[None]
        return Estimates(points=c, points_ok=ok, circle_rows=rows, circles=strips, circles_ok=sel)
    if G.name == "SE3":
        with np.errstate(invalid="ignore", divide="ignore"):
            fit = M.se3_helix_from_velocity(G, b.g, eta)
        p0, u = fit.axis_point_m, fit.direction
        ok = np.isfinite(p0).all(axis=-1) & np.isfinite(u).all(axis=-1) & (np.abs(p0) < 1e4).all(axis=-1)
        half = 3.0
        return Estimates(points=p0, points_ok=ok, axes=np.stack([p0 - half * u, p0 + half * u], axis=-2), axes_ok=ok)
    if G.name == "SO3":
        w = np.einsum("...ij,...j->...i", np.asarray(G.rotation(b.g), dtype=float), eta[..., -3:])
        norm = np.linalg.norm(w, axis=-1)
        ok = np.isfinite(norm) & (norm > 1e-9)
        u = np.where(ok[..., None], w / np.where(ok, norm, 1.0)[..., None], 0.0)
        return Estimates(axes=np.stack([P - 1.1 * u, P + 1.1 * u], axis=-2), axes_ok=ok)
    v = np.zeros((*eta.shape[:-1], 3))
    k = min(3, eta.shape[-1])
    v[..., :k] = eta[..., :k]
    return Estimates(axes=np.stack([P, P + v], axis=-2), axes_ok=np.isfinite(v).all(axis=-1))


@dataclass(frozen=True)
class FormationTarget:
    """Where the formation's shape wants each agent, per tick: the offsets h_k placed on the frame of the
    lowest-numbered live agent a, target_k = x_a h_k with x_a = g_a h_a⁻¹ its virtual pose. A reached formation has
    one virtual pose for all, so the target is drawn on the agents themselves; before that, each agent's line to its
    slot shows how far it is. `ok` (B,): rows with a live agent (the others draw nothing)."""

    ok: np.ndarray  # (B,) bool
    points: np.ndarray  # (R, N, 3) the slots, R = ok.sum()
    lines: np.ndarray | None  # (R, N, 2, 3) agent → its slot; None where positions say nothing (SO(3) attitudes)
    axes: tuple[np.ndarray, np.ndarray] | None  # (vectors, origins) of the slots' body axes, R·N·k rows each


def formation_target(geometry: Geometry, offsets: np.ndarray, b: TickBatch, P: np.ndarray,
                     ids: np.ndarray | None = None) -> FormationTarget:
    """The slots of the agents `ids` (all of them by default; P and `geometry` are theirs), placed on the frame of
    the lowest-numbered live agent of the whole swarm."""
    G = geometry.G
    alive = np.asarray(b.alive, dtype=bool)
    ok = alive.any(axis=1)
    rows = np.flatnonzero(ok)
    a = np.argmax(alive[rows], axis=1)  # the first live agent of each row
    h = np.asarray(offsets, dtype=float)
    x_a = np.asarray(b.g, dtype=float)[rows, a] @ G.inverse(h[a])  # (R, d, d)
    target = x_a[:, None] @ (h if ids is None else h[ids])[None]  # (R, K, d, d)
    slots = geometry.positions(target)
    lines = None if G.name == "SO3" else np.stack([P[rows], slots], axis=-2)
    return FormationTarget(ok=ok, points=slots, lines=lines, axes=geometry.body_axes(target, slots))


# -- links -------------------------------------------------------------------------------------------------------
def _nominal_schedule(schedule):
    """The schedule without its faults (scripted events, Markov outages): what the links would be if all were up."""
    while isinstance(schedule, (ScriptedSchedule, MarkovSchedule)):
        schedule = schedule.base
    return schedule


@dataclass(frozen=True)
class LinkArrows:
    """The 3D arrows of the links drawn at a batch's ticks, row after row (`lengths` per tick)."""

    origins: np.ndarray  # (A, 3)
    vectors: np.ndarray  # (A, 3)
    colours: np.ndarray  # (A, 4) uint8
    lengths: list[int]  # (B,)


class LinkStates:
    """The schedule's links (its union, sorted) and their state at each tick: nominal (the schedule without
    faults), up (delivered), lossy (scheduled, not faulted, not delivered), failed (nominal but down: a fault, a
    Markov outage, a death). Links, not an N×N matrix: a ring of a thousand has 2,000 of them against a million.

    Live faults apply as the agents apply them (topology.apply_live_fault): from the first tick drawn at or after
    the tick they were queued for, every receiver at once."""

    def __init__(self, sc: Scenario) -> None:
        self.sc, self.n, self.dt = sc, sc.n_agents, sc.dt_s
        self.schedule = build_schedule(sc)
        self.nominal = _nominal_schedule(self.schedule)
        union = np.asarray(self.schedule.union(), dtype=np.intp).reshape(-1, 2)
        self.links = [tuple(int(x) for x in e) for e in np.unique(union, axis=0)] if len(union) else []
        self.link_j = np.array([e[0] for e in self.links], dtype=np.intp)
        self.link_k = np.array([e[1] for e in self.links], dtype=np.intp)
        self._keys = self.link_j * self.n + self.link_k  # sorted, as the links are
        self._masks: dict[bytes, np.ndarray] = {}
        self._by_id: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # id → (an edge array asked for, its mask)
        self.live = LinkFaults()
        self._queued: list[tuple[int, object]] = []  # (from tick, Fault) of live faults not applied yet

    def queue_fault(self, fault, *, from_tick: int) -> None:
        self._queued.append((from_tick, fault))

    def faults_at(self, tick: int) -> LinkFaults:
        """The live faults at `tick` (ticks are asked for in increasing order)."""
        if self._queued:
            due = [f for t, f in self._queued if t <= tick]
            self._queued = [(t, f) for t, f in self._queued if t > tick]
            for f in due:
                apply_live_fault(f, tick=tick, dt_s=self.dt, faults=self.live, receives=lambda _k: True,
                                 link_of=lambda _j, _k: None)  # a channel change (`swarm link`) is no up or down
        self.live.expire(tick)
        return self.live

    def states(self, ticks: np.ndarray, alive: np.ndarray, edges: DeliveredEdges):
        """(nominal, up, lossy, failed), each (B, E) bool over `links`."""
        B, E = len(ticks), len(self.links)
        lj, lk = self.link_j, self.link_k
        nominal = np.zeros((B, E), dtype=bool)
        sched = np.zeros((B, E), dtype=bool)
        for i, t in enumerate(np.asarray(ticks).tolist()):
            nominal[i] = self._edge_mask(self.nominal.edges_at(t, dt_s=self.dt))
            e = self.schedule.edges_at(t, dt_s=self.dt)
            faults = self.faults_at(t)
            if len(e) and (faults.failed or faults.partition is not None or faults.killed):
                e = e[faults.mask(e)]
            sched[i] = self._edge_mask(e)
        alive = np.asarray(alive, dtype=bool)
        up = edges.has(lk, lj)
        sched &= alive[:, lj] & alive[:, lk]
        failed = nominal & ~sched & ~up
        lossy = sched & ~up
        if self.sc.graph.kind == "range":  # out of range is the graph itself, not a lossy link
            lossy[:] = False
        return nominal, up, lossy, failed

    def _edge_mask(self, edges: np.ndarray) -> np.ndarray:
        # a schedule gives the same array for every tick of one graph: found by identity first, without the copy
        # and hash of its bytes (40,000 edges: 0.6 MB, twice a tick)
        same = self._by_id.get(id(edges))
        if same is not None and same[0] is edges:
            return same[1]
        key = np.asarray(edges, dtype=np.intp).tobytes()
        m = self._masks.get(key)
        if m is None:
            e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
            m = np.zeros(len(self.links), dtype=bool)
            if len(e):
                at = self.positions(e[:, 0], e[:, 1])
                m[at[at >= 0]] = True
            self._masks[key] = m
        if len(self._by_id) >= 16:  # arrays made per tick (a faulted schedule's) come and go
            self._by_id.clear()
        self._by_id[id(edges)] = (edges, m)  # holding `edges`: its id cannot be reused while kept
        return m

    def positions(self, j, k) -> np.ndarray:
        """The position of each link j ⇝ k in `links` (-1 for a pair that is not one of them)."""
        want = np.asarray(j, dtype=np.int64) * self.n + np.asarray(k, dtype=np.int64)
        if not self.links:
            return np.full(np.shape(want), -1, dtype=np.intp)
        at = np.minimum(np.searchsorted(self._keys, want), len(self.links) - 1)
        return np.where(self._keys[at] == want, at, -1)

    def index(self, j: int, k: int) -> int | None:
        at = int(self.positions(j, k))
        return at if at >= 0 else None

    def arrows(self, P: np.ndarray, up: np.ndarray, lossy: np.ndarray, failed: np.ndarray,
               drawn: np.ndarray | None = None) -> LinkArrows | None:
        """The arrows j → k between the agents' markers, coloured by state (up ones only up to `MAX_UP_ARROWS`
        links; only the links `drawn` (E,) when given); None when there is none to draw."""
        draw_up = up if len(self.links) <= MAX_UP_ARROWS else np.zeros_like(up)
        state = np.where(failed, 3, np.where(lossy, 2, np.where(draw_up, 1, 0))).astype(np.uint8)
        if drawn is not None:
            state[:, ~drawn] = 0
        bi, ei = np.nonzero(state)
        if not len(bi):
            return None
        origins, vectors, _ = _between_markers(P[bi, self.link_j[ei]], P[bi, self.link_k[ei]])
        return LinkArrows(origins=origins, vectors=vectors, colours=LINK_PALETTE[state[bi, ei]],
                          lengths=np.bincount(bi, minlength=len(P)).tolist())


def _between_markers(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origins, vectors, the raw vectors) of arrows from src to dst trimmed to stay between the two agents'
    markers, with the head visible."""
    vec = dst - src
    dist = np.linalg.norm(vec, axis=-1, keepdims=True)
    trim = np.minimum(0.18, 0.3 * dist) / np.where(dist > 0, dist, 1.0)
    return src + trim * vec, vec * (1.0 - 2.0 * trim), vec


def sensed_arrows(P: np.ndarray, sensed: np.ndarray, links: LinkStates) -> LinkArrows | None:
    """Relative sensing: thin arrows j → k of the schedule's links whose receiver k sensed j, beside the heard
    ones (`LinkStates.arrows`), offset sideways so the two never hide each other; up to `MAX_UP_ARROWS` links."""
    if not links.links or len(links.links) > MAX_UP_ARROWS:
        return None
    on = np.asarray(sensed, dtype=bool)[:, links.link_k, links.link_j]  # (B, E)
    bi, ei = np.nonzero(on)
    if not len(bi):
        return None
    origins, vectors, vec = _between_markers(P[bi, links.link_j[ei]], P[bi, links.link_k[ei]])
    side = np.cross(vec, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(side, axis=-1, keepdims=True)
    side = 0.06 * side / np.where(norm > 0, norm, 1.0)
    return LinkArrows(origins=origins + side, vectors=vectors,
                      colours=np.broadcast_to(np.array(SENSED, dtype=np.uint8), (len(bi), 4)).copy(),
                      lengths=np.bincount(bi, minlength=len(P)).tolist())


class GraphChanges:
    """The graph view's delivered edges (j → k) and node colours (grey: dead), on the ticks where they change."""

    def __init__(self, links: LinkStates, colours: np.ndarray) -> None:
        self.links, self.colours = links, colours
        self._prev_up: np.ndarray | None = None
        self._prev_alive: np.ndarray | None = None

    def edges(self, up: np.ndarray) -> tuple[list[int], np.ndarray, list[int]]:
        """(rows that changed, their edges j → k row after row as (E, 2) node ids, edges per row)."""
        rows = changed_rows(up, self._prev_up).tolist()
        self._prev_up = up[-1].copy()
        if not rows:
            return rows, np.zeros((0, 2), dtype=np.int64), []
        r, e = np.nonzero(up[rows])
        lengths = np.bincount(r, minlength=len(rows)).tolist()
        return rows, np.stack([self.links.link_j[e], self.links.link_k[e]], axis=1), lengths

    def nodes(self, alive: np.ndarray) -> tuple[list[int], np.ndarray]:
        """(rows where who is alive changed, (rows·N, 3) node colours)."""
        alive = np.asarray(alive, dtype=bool)
        rows = changed_rows(alive, self._prev_alive).tolist()
        self._prev_alive = alive[-1].copy()
        if not rows:
            return rows, np.zeros((0, 3), dtype=np.uint8)
        return rows, np.concatenate([np.where(alive[i][:, None], self.colours, GREY) for i in rows])


def graph_edge_lists(edges: DeliveredEdges) -> tuple[np.ndarray, list[int]]:
    """Delivered edges → j → k as (E, 2) node ids row after row (self-loops left out), and their count per row."""
    up = edges.without_self_loops()
    return np.stack([up.sender, up.receiver], axis=1), up.counts().tolist()


class DeliveryRatio:
    """Each link's delivered share of its nominal ticks over the last `DELIVERY_WINDOW_S` (a link off by schedule
    for a whole window keeps its last ratio); above `MAX_SERIES` links, their mean and minimum."""

    def __init__(self, links: LinkStates, dt_s: float) -> None:
        self.links = links
        E = len(links.links)
        self.w = max(1, steps(DELIVERY_WINDOW_S, dt_s))
        self._hist = np.zeros((0, 2, E), dtype=bool)
        self._last = np.ones(E)
        if links.links and E <= MAX_SERIES:
            self.names = [f"{j}→{k}" for j, k in links.links]
        else:
            self.names = ["mean over links", "min over links"]

    def update(self, nominal: np.ndarray, up: np.ndarray) -> np.ndarray | None:
        """(B, S) ratios for the batch; None without links."""
        E = len(self.links.links)
        if not E:
            return None
        W = self.w
        cur = np.stack([nominal, up & nominal], axis=1)  # (B, 2, E)
        hist = np.concatenate([self._hist, cur], axis=0)
        nom, got = _window_sums(hist, len(self._hist), W)
        ratios = hold_last(np.where(nom > 0, got / np.where(nom > 0, nom, 1.0), np.nan), self._last)
        self._last = ratios[-1]
        self._hist = hist[-(W - 1):] if W > 1 else hist[:0]
        if E > MAX_SERIES:
            ratios = np.stack([ratios.mean(axis=1), ratios.min(axis=1)], axis=1)
        return ratios


def _window_sums(hist: np.ndarray, h0: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """(nominal, delivered) ticks (B, E) over the last W rows of `hist` (H, 2, E) bool up to each of its rows after
    the first h0: a running sum, a row in and a row out per tick (a prefix sum over every row cost 25× more at
    40,000 links)."""
    B = len(hist) - h0
    sums = np.empty((B, *hist.shape[1:]), dtype=np.int32)
    acc = hist[max(0, h0 + 1 - W):h0].sum(axis=0, dtype=np.int32)
    for b in range(B):
        end = h0 + b + 1
        acc += hist[end - 1]
        sums[b] = acc
        if end - W >= 0:
            acc -= hist[end - W]
    return sums[:, 0], sums[:, 1]


class HeldLatency:
    """Each sender's state latency to the coordinator, a gap holding the value before it; above `max_series`
    agents (the scenario's `recording.series_max_agents`), their mean and maximum."""

    def __init__(self, n: int, *, max_series: int = MAX_SERIES) -> None:
        self.n, self.per_agent = n, n <= max_series
        self._last = np.full(n, np.nan)
        self.names = [f"agent {k}" for k in range(n)] if self.per_agent else ["mean", "max"]

    def update(self, latency_ms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows to draw, (rows, S) values): before the first state of every agent there is no line to draw."""
        lat = hold_last(np.asarray(latency_ms, dtype=float), self._last)
        self._last = lat[-1]
        if not self.per_agent:
            with np.errstate(all="ignore"):
                lat = np.stack([np.nanmean(lat, axis=1), np.nanmax(lat, axis=1)], axis=1)
        keep = np.isfinite(lat).all(axis=1)
        return np.flatnonzero(keep), lat[keep]


@dataclass(frozen=True)
class LinkLatency:
    """The per-link latency the receivers reported: one series per link (`per_link`: link → (ticks, ms)) up to
    `MAX_SERIES` links, else the delivered-weighted mean and the max over the links that reported at a tick."""

    per_link: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]
    ticks: np.ndarray  # (R,) of the aggregate
    mean_max: np.ndarray  # (R, 2)
    unknown: int  # entries on no link of the schedule: not drawn, counted


def link_latency(reports: list, links: LinkStates) -> LinkLatency:
    """The `LinkStats` reports heard since the last batch: every entry of every report flattened into arrays, the
    links found by one search (a report of a 2,500-agent block has 10,000 entries)."""
    tick, k, j, c, mean, peak = _link_entries(reports)
    e = links.positions(j, k)
    on = e >= 0
    unknown = int(len(e) - on.sum())
    tick, e, c, mean, peak = tick[on], e[on], c[on], mean[on], peak[on]
    series: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    ticks, vals = np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    if len(links.links) <= MAX_SERIES:
        order = np.lexsort((mean, tick, e))  # per link, by tick then value
        e, tick, mean = e[order], tick[order], mean[order]
        cuts = np.flatnonzero(np.diff(e)) + 1
        for at, t_e, m_e in zip(np.split(e, cuts), np.split(tick, cuts), np.split(mean, cuts), strict=True):
            if len(at):
                series[links.links[int(at[0])]] = (t_e, m_e)
    elif len(tick):
        order = np.argsort(tick, kind="stable")  # per tick, the entries in the order they came
        tick, c, mean, peak = tick[order], c[order], mean[order], peak[order]
        ticks, starts = np.unique(tick, return_index=True)
        out = []
        for lo, hi in zip(starts.tolist(), [*starts[1:].tolist(), len(tick)], strict=True):
            out.append((float((c[lo:hi] * mean[lo:hi]).sum() / max(c[lo:hi].sum(), 1.0)), float(peak[lo:hi].max())))
        ticks, vals = ticks.astype(np.int64), np.asarray(out, dtype=float).reshape(-1, 2)
    return LinkLatency(series, ticks, vals, unknown)


def _link_entries(reports: list) -> tuple[np.ndarray, ...]:
    """(tick, k, j, delivered, mean ms, max ms) of every entry of `reports`, as flat arrays in report order."""
    chain = itertools.chain.from_iterable
    per_k = [np.fromiter(map(len, msg.sources), dtype=np.int64, count=len(msg.sources)) for msg in reports]
    per_msg = [int(x.sum()) for x in per_k]
    total = sum(per_msg)
    tick = np.repeat(np.array([msg.tick for msg in reports], dtype=np.int64), per_msg)
    k = np.repeat(np.fromiter(chain(msg.agents for msg in reports), dtype=np.int64),
                  np.concatenate(per_k) if per_k else np.zeros(0, dtype=np.int64))

    def flat(field: str, dtype) -> np.ndarray:
        return np.fromiter(chain(chain(getattr(msg, field) for msg in reports)), dtype=dtype, count=total)

    return (tick, k, flat("sources", np.int64), flat("delivered", np.float64), flat("latency_ms", np.float64),
            flat("latency_max_ms", np.float64))


# -- connectivity ------------------------------------------------------------------------------------------------
def _roots_of(n: int, receiver: np.ndarray, sender: np.ndarray, dead: np.ndarray) -> np.ndarray:
    """(N,) roots of a window's edges with `dead` (N,) out of the graph: a dead agent neither blocks (everyone
    reaches it, through one extra vertex every agent links to) nor is a root."""
    d = np.flatnonzero(dead)
    if len(d):
        hub = np.full(n, n)
        receiver = np.concatenate([receiver, hub, d])
        sender = np.concatenate([sender, np.arange(n), np.full(len(d), n)])
        return edge_roots(n + 1, receiver, sender)[:n] & ~dead
    return edge_roots(n, receiver, sender)


@dataclass(frozen=True)
class ConnectivityRows:
    ticks: np.ndarray  # (R,): the batch's ticks that end a full window
    rooted: np.ndarray  # (R,) 1.0 when the window's delivered links have a root
    common_roots: np.ndarray  # (R,) roots common to every window so far
    lost_at: int | None  # the first tick with no common root left, said once per run


class Connectivity:
    """Whether the last window T of delivered links had a root, and how many roots all windows so far share.
    T is the schedule's own tightest window, but no shorter than `MIN_CONN_WINDOW_S`: a fixed graph's is one tick,
    which one late message in realtime already breaks; a schedule that never connects gets it too, so the plot
    says so."""

    def __init__(self, sc: Scenario) -> None:
        self.n, self.dt = sc.n_agents, sc.dt_s
        self.delta_steps = 1
        w = None
        try:
            w = tightest_window(schedule_edges(sc), dt_s=self.dt, delta_s=self.dt)
        except ValueError:
            pass
        self.window_s = max(MIN_CONN_WINDOW_S, float(w)) if w is not None else MIN_CONN_WINDOW_S
        self.w = max(1, steps(self.window_s, self.dt))
        self._hist: list[np.ndarray] = []  # the last W − 1 ticks' link keys (receiver·N + sender)
        self._common = np.ones(self.n, dtype=bool)
        self._lost_said = False
        self._last: tuple[bytes, bytes, np.ndarray] | None = None  # (window keys, dead, roots) of the last window

    def _window_roots(self, keys: list[np.ndarray], dead: np.ndarray) -> np.ndarray:
        """Roots of the union of these ticks' links (δ = one tick), the last window's answer when it is the same."""
        if keys and all(np.array_equal(k, keys[0]) for k in keys[1:]):  # a graph that held: its own union
            union = keys[0]  # (a tick's keys are sorted and distinct: the edges' order)
        else:
            union = unique_ints(np.concatenate(keys)) if keys else np.zeros(0, dtype=np.int64)
        tag = (union.tobytes(), np.packbits(dead).tobytes())
        if self._last is not None and self._last[:2] == tag:
            return self._last[2]
        k, j = np.divmod(union, max(1, self.n))
        roots = _roots_of(self.n, k, j, dead)
        self._last = (*tag, roots)
        return roots

    def update(self, ticks: np.ndarray, edges: DeliveredEdges, alive: np.ndarray) -> ConnectivityRows | None:
        W = self.w
        up = edges.without_self_loops()
        keys = up.keys()
        rows = [keys[up.ptr[i]:up.ptr[i + 1]] for i in range(len(ticks))]
        hist = self._hist + rows
        h0 = len(self._hist)
        ends = np.arange(h0 + 1, h0 + len(ticks) + 1)
        full = ends >= W  # a window that has not filled yet says nothing
        self._hist = hist[-(W - 1):] if W > 1 else []
        if not full.any():
            return None
        dead = ~np.asarray(alive, dtype=bool)[full]  # each window on who is dead at its end
        roots = np.stack([self._window_roots(hist[e - W:e], dead[i]) for i, e in enumerate(ends[full].tolist())])
        common = np.logical_and.accumulate(np.vstack([self._common[None], roots]), axis=0)[1:]
        self._common = common[-1]
        at = np.asarray(ticks)[full]
        lost_at = None
        if not self._lost_said and not common[-1].any():
            self._lost_said = True
            lost_at = int(at[int(np.flatnonzero(~common.any(axis=1))[0])])
        return ConnectivityRows(at, roots.any(axis=1).astype(float), common.sum(axis=1).astype(float), lost_at)


# -- errors ------------------------------------------------------------------------------------------------------
def error_stride(n: int) -> int:
    """Every how many ticks the error plot is drawn for N agents (see `ERROR_AGENTS_PER_TICK`)."""
    return max(1, math.ceil(n / ERROR_AGENTS_PER_TICK))


class ErrorPlot:
    """The convergence report's error series, log10, tick by tick (each tick judged on its live agents), with the
    eps line; the law's target error drawn wider."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.G, self.law = sc.lie_group(), sc.build_law()
        self.n, self.dt = sc.n_agents, sc.dt_s
        self.stride = error_stride(self.n)
        self.names = self._error_names()
        target = f"E_{self.law.target}"
        self.labels = [*(f"{e} (target)" if e == target else e for e in self.names), f"eps = {sc.convergence.eps:g}"]
        self.widths = [3.0 if e == target else 1.5 for e in self.names] + [1.0]
        self.colours = [*error_colours(self.names), (150, 150, 150)]

    def _error_names(self) -> list[str]:
        d, n, m = self.G.matrix_dim, self.n, self.law.aux_dim
        one = Trajectory(t=np.zeros(1), g=np.broadcast_to(np.eye(d), (1, n, d, d)).copy(),
                         xi=np.zeros((1, n, self.G.dim)), aux=np.zeros((1, n, m)),
                         edges=DeliveredEdges.empty(1, n), group=self.G.name, law=self.law.name,
                         dt_s=self.dt)
        try:
            return list(error_series(self.sc, one))
        except (ValueError, FloatingPointError):
            return ["E_RIC", "E_LIC", "E_TC"]

    def errors(self, b: TickBatch) -> dict[str, np.ndarray]:
        """The error series on these ticks alone, each tick judged on its live agents."""
        out: dict[str, np.ndarray] = {}
        alive = np.asarray(b.alive, dtype=bool)
        starts = [*changed_rows(alive, None).tolist(), len(b)]
        for s, e in itertools.pairwise(starts):
            sub = Trajectory(t=b.ticks[s:e] * self.dt, g=b.g[s:e], xi=b.xi[s:e], aux=b.aux[s:e],
                             edges=b.edges.take(slice(s, e)), group=self.G.name, law=self.law.name, dt_s=self.dt,
                             alive=alive[s:e])
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                for name, v in error_series(self.sc, sub).items():
                    out.setdefault(name, np.full(len(b), np.nan))[s:e] = v
        return out

    def rows(self, b: TickBatch) -> tuple[np.ndarray, np.ndarray] | None:
        """(ticks, (R, S) log10 values) of the batch's plotted ticks (every `stride`-th); None if it has none."""
        if self.stride > 1:
            b = b.rows(b.ticks % self.stride == 0)
            if not len(b):
                return None
        errs = self.errors(b)
        cols = [errs.get(name, np.full(len(b), np.nan)) for name in self.names]
        v = np.stack([*cols, np.full(len(b), self.sc.convergence.eps)], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return b.ticks, np.log10(np.maximum(np.abs(v), 10.0 ** LOG10_FLOOR))


# -- a run's scene -----------------------------------------------------------------------------------------------
class Scene:
    """Everything drawn of one run, batch after batch: the pieces above, built once for the scenario. A ghost
    draws its poses and trails only."""

    def __init__(self, sc: Scenario, *, ghost: bool = False) -> None:
        self.sc, self.ghost = sc, ghost
        self.G = sc.lie_group()
        self.law = sc.build_law()
        self.n, self.dt = sc.n_agents, sc.dt_s
        self.d, self.n_alg, self.m = self.G.matrix_dim, self.G.dim, self.law.aux_dim
        self.colours = agent_colours(self.n)
        self.drawn: Drawn = drawn(sc)
        self.geometry = Geometry(self.G, len(self.drawn.full))  # of the agents drawn in full
        self.trails = Trails(self.geometry)
        # the cloud of the others: their positions, or on SO(3) their rotation axes on a sphere inside the ring
        self.sphere_radius_m = 0.5 * so3_ring_radius(len(self.drawn.full))
        self._cloud_geometry = Geometry(self.G, len(self.drawn.rest))
        self.circle_every = max(1, steps(CIRCLE_EVERY_S, self.dt))
        if ghost:
            return
        self.offsets = sc.formation_offsets()  # the formation's shape, drawn faint on the swarm (None: no formation)
        self.links = LinkStates(sc)
        full = np.zeros(self.n, dtype=bool)
        full[self.drawn.full] = True
        # the 3D arrows: between agents drawn in full (all links when every agent is)
        self.links_drawn = None if not self.drawn.decimated else full[self.links.link_j] & full[self.links.link_k]
        self.graph = GraphChanges(self.links, self.colours)
        self.delivery = DeliveryRatio(self.links, self.dt)
        self.latency = HeldLatency(self.n, max_series=sc.recording_spec.series_max_agents)
        self.connectivity = Connectivity(sc)
        self.errors = ErrorPlot(sc)
        self._scripted = scripted_texts(sc)

    def cloud_points(self, g: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((B, R, 3) points, (B, R) which are drawn) of the agents not drawn in full, from their poses
        (B, R, d, d) and applied velocities (B, R, n): their positions, or on SO(3) their rotation axes."""
        if self.G.name == "SO3":
            return rotation_axis_points(self.G.rotation(g), xi, self.sphere_radius_m)
        P = self._cloud_geometry.positions(g)
        return P, np.isfinite(P).all(axis=-1)

    def scripted_due(self, last_tick: int) -> list[tuple[float, str, str]]:
        """(t_s, level, text) of the scripted events up to `last_tick` not said yet."""
        out = []
        while self._scripted and self._scripted[0][0] <= last_tick:
            step, level, text = self._scripted.pop(0)
            out.append((step * self.dt, level, text))
        return out
