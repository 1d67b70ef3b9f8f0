"""Communication schedules: which directed links exist at each step. Pure and seeded, so the reference
swarm and the live system ask the same object the same question and get the same answer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.scenario import Scenario, ScenarioError
from topology._graphs import (
    binary_tree,
    complete,
    path,
    random_directed,
    ring,
    star,
    switch_base,
)

__all__ = ["FixedSchedule", "PeriodicSchedule", "Schedule", "base_edges", "build_schedule"]


class Schedule:
    n_agents: int

    def edges_at(self, step: int, *, dt_s: float) -> np.ndarray:
        """(E, 2) array of (j, k), j ⇝ k, active over [step·dt, (step+1)·dt)."""
        raise NotImplementedError

    def union(self) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True)
class FixedSchedule(Schedule):
    n_agents: int
    edges: np.ndarray

    def edges_at(self, step, *, dt_s):
        return self.edges

    def union(self):
        return self.edges


@dataclass(frozen=True)
class PeriodicSchedule(Schedule):
    """Edge classes active one at a time, each for `dwell_s`; switching instants lie on the step grid."""

    n_agents: int
    classes: tuple[np.ndarray, ...]
    dwell_s: float

    def edges_at(self, step, *, dt_s):
        # Round to the step grid: 1.0 / 0.01 must be exactly 100 steps, not 99.999….
        steps_per_class = max(1, round(self.dwell_s / dt_s))
        return self.classes[(step // steps_per_class) % len(self.classes)]

    def union(self):
        return np.unique(np.concatenate(self.classes), axis=0) if self.classes else np.zeros((0, 2), np.intp)


def base_edges(sc: Scenario) -> np.ndarray:
    g, n = sc.graph, sc.n_agents
    if g.kind == "ring":
        return ring(n, directed=g.directed)
    if g.kind == "path":
        return path(n, directed=g.directed)
    if g.kind == "star":
        return star(n, directed=g.directed)
    if g.kind == "tree":
        return binary_tree(n, directed=g.directed)
    if g.kind == "complete":
        return complete(n)
    if g.kind == "random":
        seed = sc.seed if g.seed is None else g.seed
        return random_directed(n, p=g.p, rng=np.random.default_rng(np.random.SeedSequence([seed, 2])))
    if g.kind == "switch":
        return switch_base(n)
    if g.kind == "edges":
        e = np.asarray(g.edges, dtype=np.intp).reshape(-1, 2)
        return np.unique(e, axis=0)
    raise ScenarioError(f"graph.kind: unknown {g.kind!r}")


def build_schedule(sc: Scenario) -> Schedule:
    n = sc.n_agents
    base = base_edges(sc)
    s = sc.graph.schedule
    if s.kind == "fixed" and sc.graph.kind != "switch":
        return FixedSchedule(n, base)
    if s.classes is not None:
        classes = tuple(np.unique(np.asarray(c, dtype=np.intp).reshape(-1, 2), axis=0) for c in s.classes)
    else:
        # Split by source k mod n_classes: for the SPEC.md A.5 digraph no class alone has a rooted
        # spanning tree, while the union over one period is strongly connected.
        classes = tuple(base[base[:, 0] % s.n_classes == c] for c in range(s.n_classes))
    return PeriodicSchedule(n, classes, s.dwell_s)
