"""What a block controller reports per agent: its counters and what each of its in-links did (`summary.json`).

Read when a process reports, not on a tick. The perfect path keeps its counts per link, per sender and, for a whole
swarm's states handed over at once, per tick; the per-link path in each link's receiving end: a report adds them up
into one count per outcome, beside the counters the shell and the controller added per agent. `Reports` is a base
of `BlockController` (agent/_block.py): it reads the controller's tables.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["Reports"]


class Reports:
    """`BlockController.counters_of`, `link_channel_counts` and `agent_report`, over the controller's tables
    (agent/_block.py)."""

    def counters_of(self, k: int) -> dict[str, int]:
        """Agent k's counters (the ones `count` added and the block's own per-agent ones)."""
        out = dict(self.agent_counters[k])
        for name, (counts, counted) in self._bulk.items():
            if counted[k - self.lo]:
                out[name] = out.get(name, 0) + int(counts[k - self.lo])
        return out

    def link_channel_counts(self, j: int, k: int) -> dict[str, int]:
        """What the channel did to link j ⇝ k's messages, by outcome (both paths' counts added up)."""
        self._flush_used()
        e = self._link_at(j, k)
        used = self._used[e] if self._p_used is None else self._p_used[e]
        counts: Counter = Counter()
        if self.clock == "lockstep":
            arrived = int(self._p_full_ticks[k] + self._p_arrived[e]) + self._everyone_full
            if arrived:
                not_sensed = int(self._not_sensed[e])
                delivered = int(used) + not_sensed
                counts["arrived"] += arrived
                counts["delivered"] += delivered
                counts["used"] += int(used)
                counts["not used: not sensed"] += not_sensed
                if arrived > delivered:
                    counts["dropped: link down"] += arrived - delivered
        elif self._p_out_of_order[j] and not self.mine[j]:
            counts["dropped: out of order"] += int(self._p_out_of_order[j])
        link = self.in_links.get((j, k))
        if link is not None:
            counts.update(link.counts)
        return {why: int(c) for why, c in counts.items() if c}

    def agent_report(self, k: int) -> dict:
        """Agent k's counters and its in-links' (what `summary.json` lists per link)."""
        self._flush_used()
        links = {}
        for j in self.in_neighbours[k]:
            e = self._link_at(j, k)
            links[str(j)] = {"received": int(self._received[j]) + self._everyone_ticks, "used": int(self._used[e]),
                             "zenoh_dropped": int(self._zenoh_dropped[j]), "channel": self.link_channel_counts(j, k)}
            if self.relative:
                links[str(j)]["sensed"] = int(self._sensed[e])
        return {"counters": self.counters_of(k), "links": links}
