"""The rejoin rule of a block controller: the auxiliary state an agent that comes back into a run starts from.

A restarted agent (`swarm agent --rejoin`) takes the first in-neighbour state its block holds, expressed in its own
frame, so it starts from what the swarm agrees on instead of a stale or initial value; with none, the scenario's
initialisation at its pose (relative sensing: by a sensed neighbour's λ̃_jk, else in its own frame). `Rejoin` is a
base of `BlockController` (agent/_block.py): it reads the controller's tables of the states heard.
"""

from __future__ import annotations

import numpy as np

from swarm.laws import Neighbourhood
from topology import SensedEdges, relative_poses

__all__ = ["Rejoin"]


class Rejoin:
    """`BlockController.adopt`: the rejoin rule, over the controller's tables (agent/_block.py)."""

    def adopt(self, k: int, g_k: np.ndarray | None, *, now_ns: int, now_s: float,
              sensed: SensedEdges | None = None) -> str:
        """Rejoin rule for agent k at pose g_k: take the first in-neighbour state held, expressed in k's own frame
        (T(λ_jk) aux_j, the consensus's own transform), so k starts from what the swarm agrees on instead of a
        stale or initial value; with none, the scenario's initialisation at k's current pose. Returns how.
        Relative sensing: the first held in-neighbour that k senses, by its sensed λ̃_jk; with none, the
        initialisation at the identity (k's own frame: it knows no other)."""
        G = self.group
        if self.relative:
            return self._adopt_sensed(k, now_ns=now_ns, now_s=now_s, sensed=sensed)
        if not self.perfect and self.clock == "realtime":
            self._release(now_ns, now_s)
        held = []
        for j in self.in_neighbours[k]:
            if not self.perfect and self.clock == "realtime":
                got = self._latest_link.get((j, k))
                if got is not None:
                    held.append((j, got[0][0], got[0][1]))
            elif self._tick_j[j] >= 0:
                held.append((j, self._g[j], self._aux_j[j]))
        # only the evolving columns are rebuilt: the constants k's state carries (a formation's offset h_k, a
        # splay's phase offset) are its own, whatever the neighbour's are
        s, own = self.law.state_dim, self.aux[k].copy()
        if held:
            j, g_j, aux_j = held[0]
            lam, _ = relative_poses(G, g_k[None], [0], np.asarray(g_j)[None], [0])
            nb = Neighbourhood(1, np.zeros(1, dtype=np.intp), lam, np.asarray(aux_j)[None])
            self.aux[k] = self.law.consensus(np.zeros((1, self.law.aux_dim)), nb)[0]
            self.aux[k][s:] = own[s:]
            return f"adopted agent {j}'s auxiliary state"
        # the law initialises whole swarms (a formation checks it has a pose per offset): every agent at g_k, row k
        g_all = np.broadcast_to(np.asarray(g_k, dtype=float), (self.n, *np.shape(g_k)))
        self.aux[k] = self.law.init_aux(g_all, self.scenario.rng("aux"))[k]
        self.aux[k][s:] = own[s:]
        return "no neighbour heard: initialised at its current pose"

    def _adopt_sensed(self, k: int, *, now_ns: int, now_s: float, sensed: SensedEdges | None) -> str:
        held = []
        if not self.perfect and self.clock == "realtime":
            self._release(now_ns, now_s)
        for j in self.in_neighbours[k]:
            if not self.perfect and self.clock == "realtime":
                got = self._latest_link.get((j, k))
                if got is not None:
                    held.append((j, got[0][1]))
            elif self._tick_j[j] >= 0:
                held.append((j, self._aux_j[j]))
        # only the evolving columns are rebuilt: the constants k's state carries (a formation's offset) are its own
        s, own = self.law.state_dim, self.aux[k].copy()
        if held and sensed is not None:
            found, lam = self._sensed_lam(sensed, [j for j, _ in held], [k] * len(held))
            if found.any():
                i = int(np.flatnonzero(found)[0])
                j, aux_j = held[i]
                nb = Neighbourhood(1, np.zeros(1, dtype=np.intp), lam[:1], np.asarray(aux_j)[None])
                self.aux[k] = self.law.consensus(np.zeros((1, self.law.aux_dim)), nb)[0]
                self.aux[k][s:] = own[s:]
                return f"adopted agent {j}'s auxiliary state (sensed)"
        # the law initialises whole swarms: every agent at the identity, row k
        self.aux[k] = self.law.init_aux(self.group.identity((self.n,)), self.scenario.rng("aux"))[k]
        self.aux[k][s:] = own[s:]
        return "no sensed neighbour heard: initialised in its own frame"
