"""The in-process reference swarm: N agents, one law, one schedule, the exact world integration.

It calls the very `Law.step` the agent processes call, on the same discretisation, so a lockstep run of
the distributed system reproduces it to round-off."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim_world._dynamics import apply_increment
from swarm.laws import Law, Neighbourhood
from swarm.scenario import Scenario, initial_state
from swarm.trajectory import Trajectory
from topology import InLink, Schedule, build_in_links, build_schedule, needs_channel, receive

__all__ = ["ReferenceSwarm", "run_reference"]


@dataclass
class ReferenceSwarm:
    scenario: Scenario
    law: Law
    schedule: Schedule
    g: np.ndarray
    aux: np.ndarray
    step_index: int = 0
    # With a channel model (loss, delay, range, compensation) every link has its receiving end, as in the agents.
    links: dict[tuple[int, int], InLink] | None = None
    xi_prev: np.ndarray | None = None

    @classmethod
    def from_scenario(cls, sc: Scenario) -> ReferenceSwarm:
        law = sc.build_law()
        g0, aux0 = initial_state(sc, law)
        swarm = cls(sc, law, build_schedule(sc), g0, aux0)
        if needs_channel(sc):
            swarm.links = {(j, k): link for k in range(sc.n_agents)
                           for j, link in build_in_links(sc, k).items()}
            swarm.xi_prev = np.zeros((sc.n_agents, law.group.dim))
        return swarm

    def neighbourhood(self, edges: np.ndarray) -> Neighbourhood:
        G = self.law.group
        src, dst = edges[:, 0], edges[:, 1]
        lam = G.relative_at(self.g, dst, src)
        return Neighbourhood(self.scenario.n_agents, dst, lam, np.take(self.aux, src, axis=0))

    def _delivered(self, edges: np.ndarray, killed: set[int]) -> tuple[Neighbourhood, np.ndarray]:
        """The channel path: every message offered to its link's receiving end, as an agent does."""
        sc, G, i = self.scenario, self.law.group, self.step_index
        active = {(int(j), int(k)) for j, k in edges}
        assert self.links is not None and self.xi_prev is not None
        for (j, k), link in self.links.items():
            if j not in killed:  # a dead agent sends nothing
                link.offer(i, (self.g[j].copy(), self.aux[j].copy(), self.xi_prev[j].copy()), up=(j, k) in active)
        radius = sc.graph.radius_m if sc.graph.kind == "range" else None
        dst, lams, auxs, used = [], [], [], []
        by_dst: dict[int, list[InLink]] = {}
        for (_, k), link in sorted(self.links.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            by_dst.setdefault(k, []).append(link)
        for k, links in by_dst.items():
            sources, lam, aux = receive(G, links, i, self.g[k], dt_s=sc.dt_s, radius_m=radius,
                                        compensate_delay=sc.channel.compensate_delay)
            if sources:
                dst += [k] * len(sources)
                lams.append(lam)
                auxs.append(aux)
                used += [(j, k) for j in sources]
        d = G.matrix_dim
        nb = Neighbourhood(sc.n_agents, np.asarray(dst, dtype=np.intp),
                           np.concatenate(lams) if lams else np.zeros((0, d, d)),
                           np.concatenate(auxs) if auxs else np.zeros((0, self.law.aux_dim)))
        return nb, np.asarray(used, dtype=np.intp).reshape(-1, 2)

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one tick; returns (applied ξ, delivered edges) of the tick just taken."""
        sc = self.scenario
        edges = self.schedule.edges_at(self.step_index, dt_s=sc.dt_s)
        killed = self.schedule.killed_at(self.step_index)
        if self.links is None:
            nb = self.neighbourhood(edges)
        else:
            nb, edges = self._delivered(edges, killed)
        # h = exp(dt ξ) as the law took it: integrate(g, ξ) would take the same exponential a second time.
        xi, aux_next, h = self.law.step_with_increment(self.aux, nb, dt_s=sc.dt_s)
        if killed:
            # as in the world: a dead agent neither moves nor updates
            dead = sorted(killed)
            xi[dead] = 0.0
            aux_next[dead] = self.aux[dead]
        g_next = apply_increment(self.law.group, self.g, h)  # dead agents' h is stale; they are reset below
        if killed:
            g_next[dead] = self.g[dead]
        self.g = g_next
        self.aux = aux_next
        if self.xi_prev is not None:
            self.xi_prev = xi
        self.step_index += 1
        return xi, edges


def run_reference(sc: Scenario, *, record: bool = True, progress=None) -> Trajectory:
    swarm = ReferenceSwarm.from_scenario(sc)
    n, every = sc.n_agents, sc.record_every
    n_rec = (sc.n_steps + every - 1) // every if record else 0
    G = swarm.law.group
    t = np.zeros(n_rec)
    g = np.zeros((n_rec, n, G.matrix_dim, G.matrix_dim))
    xi_rec = np.zeros((n_rec, n, G.dim))
    aux_rec = np.zeros((n_rec, n, swarm.law.aux_dim))
    adj = np.zeros((n_rec, n, n), dtype=np.uint8)
    alive = np.ones((n_rec, n), dtype=bool)
    last = time.monotonic()
    for i in range(sc.n_steps):
        g_before, aux_before = swarm.g, swarm.aux
        xi, edges = swarm.step()
        if record and i % every == 0:
            r = i // every
            t[r] = i * sc.dt_s
            g[r], xi_rec[r], aux_rec[r] = g_before, xi, aux_before
            adj[r, edges[:, 1], edges[:, 0]] = 1
            dead = sorted(swarm.schedule.killed_at(i))
            if dead:
                alive[r, dead] = False
                aux_rec[r, dead] = np.nan
        if progress is not None and time.monotonic() - last > 0.2:
            progress(i + 1, sc.n_steps)
            last = time.monotonic()
    if progress is not None:
        progress(sc.n_steps, sc.n_steps)
    return Trajectory(t=t, g=g, xi=xi_rec, aux=aux_rec, adjacency=adj, group=G.name, law=swarm.law.name,
                      dt_s=sc.dt_s, aux_labels=tuple(swarm.law.aux_labels), scenario_toml=sc.to_toml(),
                      alive=alive)
