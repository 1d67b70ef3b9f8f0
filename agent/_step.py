"""What a block's law step gives: the agents' commands (`Step`), or the error that says where a state overflowed.

`BlockController.step` returns a `Step`: each agent's left velocity over the next tick, the increment exp(dt ξ) the
law took (when asked for) and the edges whose states went into the commands. A step that would give an agent a
non-finite command or auxiliary state is not taken: `NonFiniteStateError` names the tick, the agent and the
variable, in one line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.laws import Law

__all__ = ["NonFiniteStateError", "Step"]


@dataclass(frozen=True, eq=False)
class Step:
    """What a block computed at a tick, for the agents it was given (row i: agents[i])."""

    xi: np.ndarray  # (K, n) the left velocity to apply over [tick, tick + 1)
    h: np.ndarray | None  # (K, d, d) exp(dt ξ), as the law took it (when asked for)
    used: np.ndarray  # (E, 2) the edges (j, k) whose state went into k's command, by k then j


class NonFiniteStateError(ArithmeticError):
    """A law step gave an agent a non-finite (NaN, ±inf) command or auxiliary state: its state has overflowed
    (gains beyond the step bound, run anyway by gains.allow_unstable, or a non-finite input). The step is not
    taken; `tick`, `agent` and `variable` say where, the message in one line."""

    def __init__(self, tick: int, agent: int, variable: str, n_agents: int) -> None:
        others = f" (and {n_agents - 1} other agent{'s' if n_agents > 2 else ''} of the block)" if n_agents > 1 else ""
        super().__init__(f"tick {tick}: agent {agent}: {variable} not finite{others}")
        self.tick, self.agent, self.variable = tick, agent, variable

    @classmethod
    def check(cls, tick: int, agents: np.ndarray, xi: np.ndarray, aux: np.ndarray, law: Law) -> None:
        """Raise for the first of `agents` whose row of `xi` or `aux` is not finite; nothing when all are."""
        if np.isfinite(xi).all() and np.isfinite(aux).all():
            return
        bad_aux, bad_xi = ~np.isfinite(aux), ~np.isfinite(xi)
        rows = np.flatnonzero(bad_aux.any(axis=-1) | bad_xi.any(axis=-1))
        i = int(rows[0])
        parts = []
        if bad_aux[i].any():
            parts.append("auxiliary state (" + ", ".join(
                f"{law.aux_labels[c]} = {aux[i, c]}" for c in np.flatnonzero(bad_aux[i]).tolist()) + ")")
        if bad_xi[i].any():
            parts.append("command ξ (" + ", ".join(
                f"ξ{c} = {xi[i, c]}" for c in np.flatnonzero(bad_xi[i]).tolist()) + ")")
        raise cls(tick, int(agents[i]), " and ".join(parts), len(rows))
