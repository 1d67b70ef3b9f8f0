"""Communication schedules: which directed links exist at each step. Pure and seeded, so the reference
swarm and the live system ask the same object the same question and get the same answer."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from swarm.scenario import Scenario, ScenarioError
from swarm.ticks import steps, steps_ceil
from topology._channel import uniform
from topology._gains import check_gains
from topology._graphs import (
    binary_tree,
    complete,
    path,
    random_directed,
    ring,
    star,
    switch_base,
)

__all__ = ["FixedSchedule", "LinkFaults", "MarkovSchedule", "PeriodicSchedule", "Schedule", "ScriptedSchedule",
           "base_edges", "build_schedule", "step_of"]

_STREAM_MARKOV = 5


class Schedule:
    n_agents: int

    def edges_at(self, step: int, *, dt_s: float) -> np.ndarray:
        """(E, 2) array of (j, k), j ⇝ k, active over [step·dt, (step+1)·dt)."""
        raise NotImplementedError

    def union(self) -> np.ndarray:
        raise NotImplementedError

    def killed_at(self, step: int) -> set[int]:
        """Agents a scripted `kill` event has removed by `step`."""
        return set()

    def scripted_kills(self) -> set[int]:
        """Agents that some scripted `kill` removes: their end is known by tick, not by liveliness."""
        return set()

    def token_changes(self, joined: np.ndarray, left: np.ndarray) -> tuple[list[int], list[int]]:
        """An agent-token change (the agents that joined and left by it) less the agents a scripted kill removes:
        their end takes effect at its tick, and their token's departure may overtake their last data. What the
        world and the agents act on."""
        scripted = self.scripted_kills()
        return ([k for k in np.asarray(joined).tolist() if k not in scripted],
                [k for k in np.asarray(left).tolist() if k not in scripted])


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
        steps_per_class = max(1, steps(self.dwell_s, dt_s))
        return self.classes[(step // steps_per_class) % len(self.classes)]

    def union(self):
        return np.unique(np.concatenate(self.classes), axis=0) if self.classes else np.zeros((0, 2), np.intp)


@functools.lru_cache(maxsize=4)
def _random_graph(n: int, p: float, seed: int) -> np.ndarray:
    """The random digraph of a seed, drawn once per process (n² uniforms: 1.3 s at 10,000 agents, and a process
    builds its schedule several times); read-only, as every caller shares it."""
    e = random_directed(n, p=p, rng=np.random.default_rng(np.random.SeedSequence([seed, 2])))
    e.flags.writeable = False
    return e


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
        return _random_graph(n, g.p, sc.seed if g.seed is None else g.seed)
    if g.kind == "switch":
        return switch_base(n)
    if g.kind == "range":
        # every pair may talk; the receiver keeps a link while the relative distance is below the radius
        return complete(n)
    if g.kind == "edges":
        e = np.asarray(g.edges, dtype=np.intp).reshape(-1, 2)
        return np.unique(e, axis=0)
    raise ScenarioError(f"graph.kind: unknown {g.kind!r}")


def build_schedule(sc: Scenario) -> Schedule:
    """The scenario's schedule: base graph, then its switching (periodic or Markov), then scripted events."""
    n = sc.n_agents
    base = base_edges(sc)
    s = sc.graph.schedule
    sched: Schedule
    if s.kind == "periodic" or (sc.graph.kind == "switch" and s.kind == "fixed"):
        if s.classes is not None:
            classes = tuple(np.unique(np.asarray(c, dtype=np.intp).reshape(-1, 2), axis=0) for c in s.classes)
        else:
            # Split by source k mod n_classes: for the `switch` digraph no class alone has a rooted
            # spanning tree, while the union over one period is strongly connected.
            classes = tuple(base[base[:, 0] % s.n_classes == c] for c in range(s.n_classes))
        sched = PeriodicSchedule(n, classes, s.dwell_s)
    else:
        sched = FixedSchedule(n, base)
    if s.kind == "markov":
        sched = MarkovSchedule(sched, s.mean_up_s, s.mean_down_s, sc.dt_s, sc.seed)
    if any(ev.action == "link" for ev in sc.events):  # the union only then: a complete graph of 1,000 has 10⁶ links
        union = {(int(j), int(k)) for j, k in sched.union()}
        for i, ev in enumerate(sc.events):
            if ev.action == "link" and tuple(ev.edge) not in union:
                raise ScenarioError(f"events[{i}].edge: [{ev.edge[0]}, {ev.edge[1]}] is not a link of the graph")
    topology_events = tuple(ev for ev in sc.events if ev.action != "link")  # `link` acts on the channel (_link.py)
    if topology_events:
        sched = ScriptedSchedule(sched, topology_events, sc.dt_s)
    check_gains(sc, sched)  # the gains' step bound needs the schedule's in-degrees: here, before any process runs
    return sched


def step_of(t_s: float, dt_s: float) -> int:
    """The step from which an event at t_s applies: the first that starts at or after t_s (on the grid: its own)."""
    return max(0, steps_ceil(t_s, dt_s))


class LinkFaults:
    """Failed links and partitions, as scripted by a scenario or injected live; pure bookkeeping."""

    def __init__(self) -> None:
        self.failed: dict[tuple[int, int], int | None] = {}  # edge → step it heals at (None: until healed)
        self.partition: tuple[tuple[int, ...], ...] | None = None
        self.partition_until: int | None = None
        self.killed: set[int] = set()

    def fail(self, edge: tuple[int, int], *, until_step: int | None = None) -> None:
        self.failed[(int(edge[0]), int(edge[1]))] = until_step

    def heal(self, edge: tuple[int, int] | None = None) -> None:
        if edge is None:
            self.failed.clear()
        else:
            self.failed.pop((int(edge[0]), int(edge[1])), None)

    def split(self, groups, *, until_step: int | None = None) -> None:
        self.partition = tuple(tuple(int(a) for a in g) for g in groups)
        self.partition_until = until_step

    def rejoin(self) -> None:
        self.partition, self.partition_until = None, None

    def kill(self, agent: int) -> None:
        self.killed.add(int(agent))

    def expire(self, step: int) -> None:
        for edge, until in list(self.failed.items()):
            if until is not None and step >= until:
                del self.failed[edge]
        if self.partition_until is not None and step >= self.partition_until:
            self.rejoin()

    def is_down(self, j: int, k: int) -> bool:
        if (j, k) in self.failed or j in self.killed or k in self.killed:
            return True
        if self.partition is not None:
            side = {a: i for i, grp in enumerate(self.partition) for a in grp}
            # an agent named in no group is cut off from everyone
            return side.get(j, -1) != side.get(k, -2) or j not in side
        return False

    def mask(self, edges: np.ndarray) -> np.ndarray:
        if not (self.failed or self.partition is not None or self.killed) or len(edges) == 0:
            return np.ones(len(edges), dtype=bool)
        return np.array([not self.is_down(int(j), int(k)) for j, k in edges], dtype=bool)

    def apply_event(self, ev, *, step: int, dt_s: float) -> None:
        until = None if ev.for_s is None else step + max(1, steps(ev.for_s, dt_s))
        if ev.action == "fail":
            self.fail(ev.edge, until_step=until)
        elif ev.action == "heal":
            self.heal(ev.edge)
        elif ev.action == "partition":
            self.split(ev.groups, until_step=until)
        elif ev.action == "rejoin":
            self.rejoin()
        elif ev.action == "kill":
            self.kill(ev.agent)


@dataclass
class ScriptedSchedule(Schedule):
    """A base schedule with the scenario's scripted events (fail, heal, partition, rejoin, kill) applied."""

    base: Schedule
    events: tuple
    dt_s: float

    def __post_init__(self) -> None:
        self.n_agents = self.base.n_agents
        self._events = sorted(((step_of(ev.t_s, self.dt_s), i, ev) for i, ev in enumerate(self.events)),
                              key=lambda x: (x[0], x[1]))
        self._faults = LinkFaults()
        self._step = -1
        self._cache: dict[int, np.ndarray] = {}

    def faults_at(self, step: int) -> LinkFaults:
        """The fault state at `step` (replayed from the start if asked for an earlier step)."""
        if step < self._step:
            self._faults, self._step = LinkFaults(), -1
        while self._step < step:
            self._step += 1
            self._faults.expire(self._step)
            for s, _, ev in self._events:
                if s == self._step:
                    self._faults.apply_event(ev, step=s, dt_s=self.dt_s)
        return self._faults

    def edges_at(self, step, *, dt_s):
        edges = self.base.edges_at(step, dt_s=dt_s)
        return edges[self.faults_at(step).mask(edges)]

    def union(self):
        return self.base.union()

    def killed_at(self, step):
        return self.base.killed_at(step) | set(self.faults_at(step).killed)

    def scripted_kills(self):
        return self.base.scripted_kills() | {int(ev.agent) for ev in self.events if ev.action == "kill"}


@dataclass
class MarkovSchedule(Schedule):
    """Every link of the base schedule is up or down by a two-state chain per step (seeded, per link):
    P(up → down) = dt/mean_up, P(down → up) = dt/mean_down. Links start up."""

    base: Schedule
    mean_up_s: float
    mean_down_s: float
    dt_s: float
    seed: int

    def __post_init__(self) -> None:
        self.n_agents = self.base.n_agents
        self._links = [tuple(int(x) for x in e) for e in self.base.union()]
        self._index = {e: i for i, e in enumerate(self._links)}
        self._up: list[np.ndarray] = []

    def _state(self, step: int) -> np.ndarray:
        p_down, p_up = self.dt_s / self.mean_up_s, self.dt_s / self.mean_down_s
        while len(self._up) <= step:
            s = len(self._up)
            prev = self._up[-1] if self._up else np.ones(len(self._links), dtype=bool)
            u = np.array([uniform(self.seed, j, k, s, _STREAM_MARKOV) for j, k in self._links])
            self._up.append(np.where(prev, u >= p_down, u < p_up) if s else prev.copy())
        return self._up[step]

    def edges_at(self, step, *, dt_s):
        edges = self.base.edges_at(step, dt_s=dt_s)
        if len(edges) == 0:
            return edges
        up = self._state(step)
        return edges[np.array([up[self._index[(int(j), int(k))]] for j, k in edges], dtype=bool)]

    def union(self):
        return self.base.union()

    def killed_at(self, step):
        return self.base.killed_at(step)

    def scripted_kills(self):
        return self.base.scripted_kills()
