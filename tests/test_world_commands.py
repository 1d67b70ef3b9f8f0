"""The world's table of each agent's latest command (sim_world/_commands.py)."""

from __future__ import annotations

import numpy as np

from sim_world._commands import CommandTable


def test_the_worlds_command_table_keeps_each_agents_latest_command_and_its_sources():
    """sim_world's per-agent command rows: a block's message taken in at once, a later command of an agent
    replacing its row and sources, the delivered edges gathered per agent in the order its command gave them."""
    t = CommandTable(6, 3)
    # block 0–2: agent 0 used 5, 4; agent 1 nothing; agent 2 used 1
    t.put(np.array([0, 1, 2]), np.ones((3, 3)), np.array([0, 2, 2]), np.array([2, 0, 1]), np.array([5, 4, 1]),
          tick=7, seq=7, at_s=1.0)
    # block 3–5, then agent 0 again (a later command replaces its row)
    t.put(np.array([3, 5]), 2 * np.ones((2, 3)), np.array([0, 1]), np.array([1, 2]), np.array([0, 3, 4]),
          tick=7, seq=7, at_s=2.0)
    t.put(np.array([0]), 3 * np.ones((1, 3)), np.array([0]), np.array([1]), np.array([3]), tick=8, seq=8, at_s=3.0)
    assert t.edges(np.arange(6)).tolist() == [[0, 3], [2, 1], [3, 0], [5, 3], [5, 4]]
    assert t.edges(np.array([1, 4])).tolist() == [] and t.edges(np.array([2, 5])).tolist() == [[2, 1], [5, 3], [5, 4]]
    assert t.have.tolist() == [True, True, True, True, False, True]
    assert t.seq.tolist() == [8, 7, 7, 7, -1, 7] and t.xi[:, 0].tolist() == [3, 1, 1, 2, 0, 2]
    t.clear()
    assert not t.have.any()
