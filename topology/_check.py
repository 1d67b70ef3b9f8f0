"""Uniform-connectivity certificate of a link pattern (docs/math.md#uniform-connectivity), pure numpy.

A pass at (δ, T) means: over *every* window of length T that starts on the sample grid of the record, the
links j ⇝ k that are on for at least δ within the window (in total — Moreau's integral — or, with
``contiguous``, in one unbroken stretch) contain a directed spanning tree, and one COMMON agent is a root of
that tree in every window. That is the hypothesis of Moreau's consensus theorem for switching digraphs. It is
a statement about the record only: a schedule evaluated over a finite horizon, or the delivered adjacency of
one run. A T as long as the whole record is one window (the union graph has a root), which is not uniform, so
the verdict asks for T strictly shorter than the record.

Two entry points:

* `schedule_adjacency` + `check_connectivity` for a scenario's communication schedule (``swarm topology
  check``), evaluated through ``build_schedule(sc).edges_at`` so that whatever the schedule models (dropouts,
  on/off links, scripted events) is what gets checked;
* `delivered_connectivity` for the adjacency a run actually delivered (``trajectory.adjacency``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm.text import agents_text
from swarm.ticks import steps, steps_ceil, steps_floor
from swarm.trajectory import DeliveredEdges
from topology._connectivity import LinkRecord, graph_roots, link_record, tightest_window, uniform_connectivity

__all__ = [
    "DEFAULT_DELTAS_S",
    "ConnectivityCheck",
    "ConnectivityRow",
    "check_connectivity",
    "delivered_connectivity",
    "format_check",
    "pose_dependent_note",
    "schedule_adjacency",
    "schedule_edges",
    "survivor_connectivity",
]

# Besides dt (any link at all) and the record's own dwell time: a few round values between them.
DEFAULT_DELTAS_S = (0.1, 0.5, 1.0)
def _grid(steps: int, dt_s: float) -> float:
    # 201 · 0.01 = 2.0100000000000002: keep reports and JSON free of float noise.
    return round(steps * dt_s, 9)


# ---------------------------------------------------------------------------------------------------
# Inputs


def schedule_edges(sc, *, horizon_s: float | None = None) -> DeliveredEdges:
    """The scenario's schedule step by step as edges: j ⇝ k at step t. O(T·E).

    T = ``sc.n_steps`` (the scenario duration) or ``steps(horizon_s, dt_s)`` (swarm.ticks: the nearest step).
    """
    from topology._schedule import build_schedule

    dt = float(sc.dt_s)
    n_steps = sc.n_steps if horizon_s is None else steps(float(horizon_s), dt)
    if n_steps < 1:
        raise ValueError(f"horizon {horizon_s} s is shorter than one step of {dt:g} s")
    schedule = build_schedule(sc)
    rows, parts = [], []
    for step in range(n_steps):
        e = np.asarray(schedule.edges_at(step, dt_s=dt), dtype=np.int64).reshape(-1, 2)  # (j, k)
        parts.append(e)
        rows.append(np.full(len(e), step, dtype=np.int64))
    e = np.concatenate(parts)
    return DeliveredEdges.from_coo(np.concatenate(rows), e[:, 1], e[:, 0], n_samples=n_steps, n_agents=sc.n_agents)


def schedule_adjacency(sc, *, horizon_s: float | None = None) -> np.ndarray:
    """(T, N, N) uint8 with a[t, k, j] = 1 iff j ⇝ k over step t of the scenario's schedule: `schedule_edges`
    made dense, for a small swarm."""
    return schedule_edges(sc, horizon_s=horizon_s).dense()


def pose_dependent_note(sc) -> str | None:
    """What a check of the schedule alone cannot say about the scenario's graph, or None if it says everything.

    A `range` graph keeps j ⇝ k while the agents are within `radius_m`: that depends on the poses of the run,
    so `schedule_adjacency` can only give the schedule with every pair in range (the complete graph), an upper
    bound. Failing it means the range graph fails too; passing it certifies nothing about the range graph."""
    s = sc.sensing
    if s.mode == "relative" and (s.range_m is not None or s.fov_rad is not None):
        sensing = ("relative sensing with a sensing range or field of view: a link is used only while its receiver "
                   "senses its sender, which depends on the poses of the run; checked here is the schedule, an "
                   "upper bound: a fail is a fail of the run's graph, a pass certifies nothing about it. The "
                   "delivered graph is checked after the run (summary.json → uniform_connectivity).")
    else:
        sensing = None
    if sc.graph.kind != "range":
        return sensing
    return (f"range graph (radius {sc.graph.radius_m:g} m): which links exist depends on the poses of the run, "
            "so before running it can only be bounded; checked here is its upper bound, the schedule with every "
            "pair in range (the complete graph): a fail is a fail of the range graph, a pass certifies nothing "
            "about it. The delivered graph is checked after the run (summary.json → uniform_connectivity)."
            + (" With relative sensing the sensors' range and field of view cut links further." if sensing else ""))


def _min_dwellsteps_ceil(a: np.ndarray | LinkRecord) -> int | None:
    """Shortest stretch over which the link set stays the same, or None if it never changes.

    The first and last stretches may be cut by the record's ends, so they count only when nothing else does.
    """
    T = a.shape[0]
    if T < 2:
        return None
    on = a.on if isinstance(a, LinkRecord) else a.reshape(T, -1)
    change = np.nonzero(np.any(on[1:] != on[:-1], axis=1))[0] + 1
    if len(change) == 0:
        return None
    bounds = np.concatenate([[0], change, [T]])
    runs = np.diff(bounds)
    interior = runs[1:-1]
    return int(interior.min()) if len(interior) else int(runs[:-1].min())


# ---------------------------------------------------------------------------------------------------
# The check


@dataclass(frozen=True)
class ConnectivityRow:
    delta_s: float
    tightest_window_s: float | None  # smallest passing T on the dt grid (or among the candidates), None if none
    failing_window_s: float | None  # the largest tested T below it that fails (None: nothing ≥ δ below it)
    common_roots: tuple[int, ...]  # common roots at the tightest T (empty if none)
    n_windows: int  # windows checked at the tightest T
    passes: bool  # tightest T exists and is shorter than the record (more than one window)
    reason: str = ""  # why it does not pass

    def to_dict(self) -> dict:
        return {
            "delta_s": self.delta_s,
            "tightest_window_s": self.tightest_window_s,
            "failing_window_s": self.failing_window_s,
            "common_roots": list(self.common_roots),
            "n_windows": self.n_windows,
            "passes": self.passes,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class ConnectivityCheck:
    n_agents: int
    dt_s: float
    n_samples: int
    record_s: float
    contiguous: bool
    rows: tuple[ConnectivityRow, ...]  # one per δ, ascending
    uniformly_connected: bool  # some row passes
    best: ConnectivityRow | None  # the passing row with the largest δ
    best_max_delta_s: float | None  # at the best T: the largest δ on the grid that still passes
    min_dwell_s: float | None  # shortest stretch with an unchanged link set (None: links never change)
    n_snapshots_rooted: int  # steps whose own links have a rooted spanning tree
    snapshots_connected: bool  # one common root in every single step (window = δ = dt)
    snapshot_common_roots: tuple[int, ...]

    @property
    def any_snapshot_rooted(self) -> bool:
        return self.n_snapshots_rooted > 0

    @property
    def verdict(self) -> str:
        return _verdict(self)

    def to_dict(self) -> dict:
        """JSON-ready. Keys: see `delivered_connectivity`."""
        return {
            "uniformly_connected": self.uniformly_connected,
            "delta_s": None if self.best is None else self.best.delta_s,
            "window_s": None if self.best is None else self.best.tightest_window_s,
            "common_roots": [] if self.best is None else list(self.best.common_roots),
            "max_delta_at_window_s": self.best_max_delta_s,
            "disjoint_windows": _disjoint_windows(self),
            "snapshots": {
                "n": self.n_samples,
                "rooted": self.n_snapshots_rooted,
                "any_rooted": self.any_snapshot_rooted,
                "all_connected": self.snapshots_connected,
                "common_roots": list(self.snapshot_common_roots),
            },
            "rows": [r.to_dict() for r in self.rows],
            "n_agents": self.n_agents,
            "dt_s": self.dt_s,
            "n_samples": self.n_samples,
            "record_s": self.record_s,
            "contiguous": self.contiguous,
            "min_dwell_s": self.min_dwell_s,
            "verdict": self.verdict,
        }


def _default_deltas(dt_s: float, n_samples: int, dwell_steps: int | None) -> list[float]:
    steps = {1, *(steps_ceil(d, dt_s) for d in DEFAULT_DELTAS_S)}
    if dwell_steps is not None:
        steps.add(dwell_steps)
    return [_grid(s, dt_s) for s in sorted(steps) if 1 <= s <= n_samples]


def _row(a: np.ndarray, *, dt_s: float, delta_s: float, windows_s, contiguous: bool) -> ConnectivityRow:
    T = a.shape[0]
    d_steps = max(1, steps_ceil(delta_s, dt_s))
    opts = {"dt_s": dt_s, "delta_s": delta_s, "contiguous": contiguous}
    if d_steps > T:
        return ConnectivityRow(delta_s, None, None, (), 0, False, f"δ = {delta_s:g} s is longer than the record")
    best = tightest_window(a, candidates_s=windows_s, **opts)
    # Windows shorter than δ cannot hold δ of anything: their failure says nothing about the pattern.
    if windows_s is None:
        f_steps = T if best is None else steps_ceil(best, dt_s) - 1
        failing = _grid(f_steps, dt_s) if f_steps >= d_steps else None
    else:
        below = [w for w in windows_s if steps_ceil(w, dt_s) >= d_steps and (best is None or w < best)]
        failing = max(below) if below else None
    if best is None:
        whole = uniform_connectivity(a, window_s=_grid(T, dt_s) if windows_s is None else max(windows_s), **opts)
        return ConnectivityRow(delta_s, None, failing, (), 0, False, whole.reason or "no tested window passes")
    best = _grid(steps_ceil(best, dt_s), dt_s) if windows_s is None else best
    rep = uniform_connectivity(a, window_s=best, **opts)
    passes = rep.n_windows > 1
    reason = "" if passes else "only the whole record passes (one window: the union graph has a root)"
    return ConnectivityRow(delta_s, best, failing, tuple(rep.common_roots), rep.n_windows, passes, reason)


def _max_delta(a: np.ndarray, *, dt_s: float, window_s: float, lo_s: float, contiguous: bool) -> float:
    """Largest δ on the grid that passes at window_s, given that lo_s does (passing is monotone in δ)."""

    def ok(steps: int) -> bool:
        return uniform_connectivity(a, dt_s=dt_s, window_s=window_s, delta_s=_grid(steps, dt_s),
                                    contiguous=contiguous).connected

    lo, hi = max(1, steps_ceil(lo_s, dt_s)), max(1, steps_floor(window_s, dt_s))
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid - 1
    return _grid(lo, dt_s)


def check_connectivity(
    adjacency: np.ndarray,
    *,
    dt_s: float,
    deltas_s: Sequence[float] | None = None,
    windows_s: Sequence[float] | None = None,
    contiguous: bool = False,
) -> ConnectivityCheck:
    """For each δ, the tightest window T that passes the uniform-connectivity test, its common roots, and the
    verdict (see the module docstring for what a pass means).

    ``adjacency`` is (T, N, N) with a[t, k, j] > 0 iff j ⇝ k over [t·dt, (t+1)·dt), or `DeliveredEdges`.
    ``deltas_s`` default: dt, 0.1, 0.5, 1 s and the record's shortest dwell time, on the dt grid and no longer
    than the record. ``windows_s``: candidate windows (default: every multiple of dt up to the record, by
    bisection).
    """
    a = link_record(adjacency)  # a self-loop carries nothing between agents
    if a.shape[0] == 0:
        raise ValueError(f"adjacency must be (T ≥ 1, N, N), got shape {a.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    T, n = a.shape[0], a.shape[1]
    dwell = _min_dwellsteps_ceil(a)
    if deltas_s is None:
        deltas = _default_deltas(dt_s, T, dwell)
    else:
        deltas = sorted({float(d) for d in deltas_s})
        if any(not (math.isfinite(d) and d > 0) for d in deltas):
            raise ValueError(f"deltas_s must be positive, got {list(deltas_s)}")
    if windows_s is not None:
        windows_s = sorted(float(w) for w in windows_s)
        if not windows_s or any(not (math.isfinite(w) and w > 0) for w in windows_s):
            raise ValueError(f"windows_s must be positive, got {windows_s}")
    rows: list[ConnectivityRow] = []
    for d in deltas:
        prev = rows[-1] if rows else None
        if prev is not None and prev.tightest_window_s is None and not prev.reason.startswith("δ ="):
            # A larger δ keeps fewer links in every window, so it fails wherever a smaller one did.
            why = prev.reason if prev.reason.startswith("fails already") else f"fails already at δ = {prev.delta_s:g} s"
            rows.append(ConnectivityRow(d, None, prev.failing_window_s, (), 0, False, why))
            continue
        rows.append(_row(a, dt_s=dt_s, delta_s=d, windows_s=windows_s, contiguous=contiguous))
    passing = [r for r in rows if r.passes]
    # The largest δ is the strongest certificate: links that must persist longest still suffice.
    best = max(passing, key=lambda r: r.delta_s) if passing else None
    best_max_delta = (
        None
        if best is None
        else _max_delta(a, dt_s=dt_s, window_s=best.tightest_window_s, lo_s=best.delta_s, contiguous=contiguous)
    )
    roots = graph_roots(a)  # each step on its own
    common = np.logical_and.reduce(roots, axis=0)
    return ConnectivityCheck(
        n_agents=n,
        dt_s=float(dt_s),
        n_samples=T,
        record_s=_grid(T, dt_s),
        contiguous=contiguous,
        rows=tuple(rows),
        uniformly_connected=best is not None,
        best=best,
        best_max_delta_s=best_max_delta,
        min_dwell_s=None if dwell is None else _grid(dwell, dt_s),
        n_snapshots_rooted=int(np.count_nonzero(roots.any(axis=-1))),
        snapshots_connected=bool(common.any()),
        snapshot_common_roots=tuple(int(r) for r in np.nonzero(common)[0]),
    )


# ---------------------------------------------------------------------------------------------------
# Text


def _roots_text(roots: Sequence[int], n: int) -> str:
    return agents_text(roots, n)


def _s(x: float | None) -> str:
    return "—" if x is None else f"{x:g}"


def _snapshot_text(c: ConnectivityCheck) -> str:
    if c.snapshots_connected:
        return f"every snapshot is connected (common roots: {_roots_text(c.snapshot_common_roots, c.n_agents)})"
    if c.n_snapshots_rooted == 0:
        return "no snapshot is connected"
    return f"{c.n_snapshots_rooted} of {c.n_samples} snapshots have a rooted spanning tree, with no common root"


def _disjoint_windows(c: ConnectivityCheck) -> int:
    return 0 if c.best is None else c.n_samples // max(1, steps_ceil(c.best.tightest_window_s, c.dt_s))


def _verdict(c: ConnectivityCheck) -> str:
    if c.best is None:
        return f"NOT uniformly connected over the {c.record_s:g} s record; {_snapshot_text(c)}"
    b = c.best
    return (
        f"uniformly connected: δ = {b.delta_s:g} s, T = {b.tightest_window_s:g} s, "
        f"common roots: {_roots_text(b.common_roots, c.n_agents)}; {_snapshot_text(c)}"
    )


def format_check(check: ConnectivityCheck) -> str:
    """Table (δ, tightest T, largest failing T, common roots) and a one-line verdict."""
    c = check
    header = ["δ s", "tightest T s", "fails at T s", "common roots", ""]
    body = [
        [_s(r.delta_s), _s(r.tightest_window_s), _s(r.failing_window_s), _roots_text(r.common_roots, c.n_agents),
         r.reason]
        for r in c.rows
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]

    def line(cells):
        nums = [cell.rjust(w) for cell, w in zip(cells[:3], widths[:3], strict=True)]
        return "  ".join([*nums, cells[3].ljust(widths[3]), cells[4]]).rstrip()

    mode = "in one unbroken stretch" if c.contiguous else "in total (Moreau's integral)"
    dwell = "" if c.min_dwell_s is None else f", links change after ≥ {c.min_dwell_s:g} s"
    out = [
        f"{c.n_agents} agents, dt = {c.dt_s:g} s, record {c.record_s:g} s ({c.n_samples} samples){dwell}",
        f"pass at (δ, T): in every window of T s, the links on for ≥ δ s {mode}",
        "contain a directed spanning tree rooted at one common agent (docs/math.md#uniform-connectivity); "
        "it certifies this record only",
        "",
        line(header),
        "  ".join("-" * w for w in widths[:4]),
        *(line(b) for b in body),
        "",
    ]
    if c.best is not None and c.best_max_delta_s is not None:
        out.append(f"at T = {c.best.tightest_window_s:g} s the largest passing δ is {c.best_max_delta_s:g} s")
    if c.best is not None and _disjoint_windows(c) < 2:
        out.append(f"note: the {c.record_s:g} s record holds a single window of T = {c.best.tightest_window_s:g} s "
                   "end to end; a longer record gives a firmer answer")
    out.append(c.verdict)
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------------
# After a run


def delivered_connectivity(
    traj,
    *,
    deltas_s: Sequence[float] | None = None,
    windows_s: Sequence[float] | None = None,
    contiguous: bool = False,
) -> dict:
    """`check_connectivity` of the graph a run delivered (``traj.edges``), as a JSON-ready dict.

    Keys:

    * ``uniformly_connected`` (bool): some δ has a passing T shorter than the record;
    * ``delta_s``, ``window_s``, ``common_roots``: the best pair (largest passing δ, its tightest T) and the
      common roots there (None, None, [] when not uniformly connected);
    * ``max_delta_at_window_s``: at that T, the largest δ on the grid that still passes;
    * ``disjoint_windows``: how many windows of that T fit end to end in the record (< 2: a weak certificate);
    * ``snapshots``: {``n``, ``rooted`` (steps with a rooted spanning tree of their own), ``any_rooted``,
      ``all_connected`` (one common root in every step), ``common_roots``};
    * ``rows``: one per δ, {``delta_s``, ``tightest_window_s``, ``failing_window_s`` (largest tested T below
      it that fails), ``common_roots``, ``n_windows``, ``passes``, ``reason``};
    * ``n_agents``, ``dt_s`` (the sample spacing used), ``n_samples``, ``record_s``, ``contiguous``,
      ``min_dwell_s`` (shortest unchanged stretch of the link set, None if it never changes), ``verdict``
      (the one-line text);
    * ``source``: "delivered"; ``record_every``: samples are this many steps apart. When > 1, each recorded
      adjacency is taken as held until the next sample, so dropouts between samples are not seen.
    """
    a = traj.edges
    dt = float(traj.dt_s)
    every = 1
    t = np.asarray(traj.t, dtype=float)
    if len(t) >= 2:
        spacing = float(np.median(np.diff(t)))
        every = max(1, steps(spacing, dt))
    out = check_connectivity(a, dt_s=dt * every, deltas_s=deltas_s, windows_s=windows_s,
                             contiguous=contiguous).to_dict()
    out["source"] = "delivered"
    out["record_every"] = every
    return out


def survivor_connectivity(traj) -> dict:
    """`delivered_connectivity` among the agents still in the run at its end (the ones judged for coordination)."""
    from swarm.trajectory import Trajectory

    keep = traj.survivors()
    if len(keep) == traj.n_agents:  # all of them: the run's own edges (renumbering 10,000 agents' costs a second)
        out = delivered_connectivity(traj)
    else:
        view = Trajectory(t=traj.t, g=traj.g[:, keep], xi=traj.xi[:, keep], aux=traj.aux[:, keep],
                          edges=traj.edges.among(keep), group=traj.group, law=traj.law, dt_s=traj.dt_s)
        out = delivered_connectivity(view)
    out["agents"] = [int(k) for k in keep]
    return out
