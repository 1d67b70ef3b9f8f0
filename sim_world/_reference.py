"""The in-process reference swarm: N agents, one law, one schedule, the exact world integration.

It calls the very `Law.step` the agent processes call, on the same discretisation, so a lockstep run of
the distributed system reproduces it to round-off."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim_world._dynamics import integrate
from swarm.laws import Law, Neighbourhood
from swarm.scenario import Scenario, initial_state
from swarm.trajectory import Trajectory
from topology import Schedule, build_schedule

__all__ = ["ReferenceSwarm", "run_reference"]


@dataclass
class ReferenceSwarm:
    scenario: Scenario
    law: Law
    schedule: Schedule
    g: np.ndarray
    aux: np.ndarray
    step_index: int = 0

    @classmethod
    def from_scenario(cls, sc: Scenario) -> ReferenceSwarm:
        law = sc.build_law()
        g0, aux0 = initial_state(sc, law)
        return cls(sc, law, build_schedule(sc), g0, aux0)

    def neighbourhood(self, edges: np.ndarray) -> Neighbourhood:
        G = self.law.group
        src, dst = edges[:, 0], edges[:, 1]
        lam = G.inverse(self.g[dst]) @ self.g[src]
        return Neighbourhood(self.scenario.n_agents, dst, lam, self.aux[src])

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one tick; returns (applied ξ, active edges) of the tick just taken."""
        sc = self.scenario
        edges = self.schedule.edges_at(self.step_index, dt_s=sc.dt_s)
        xi, aux_next = self.law.step(self.aux, self.neighbourhood(edges), dt_s=sc.dt_s)
        self.g = integrate(self.law.group, self.g, xi, dt_s=sc.dt_s)
        self.aux = aux_next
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
    last = time.monotonic()
    for i in range(sc.n_steps):
        g_before, aux_before = swarm.g, swarm.aux
        xi, edges = swarm.step()
        if record and i % every == 0:
            r = i // every
            t[r] = i * sc.dt_s
            g[r], xi_rec[r], aux_rec[r] = g_before, xi, aux_before
            adj[r, edges[:, 1], edges[:, 0]] = 1
        if progress is not None and time.monotonic() - last > 0.2:
            progress(i + 1, sc.n_steps)
            last = time.monotonic()
    if progress is not None:
        progress(sc.n_steps, sc.n_steps)
    return Trajectory(t=t, g=g, xi=xi_rec, aux=aux_rec, adjacency=adj, group=G.name, law=swarm.law.name,
                      dt_s=sc.dt_s, aux_labels=tuple(swarm.law.aux_labels), scenario_toml=sc.to_toml())
