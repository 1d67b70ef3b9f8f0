"""Liveness by process: the agent tokens that name agents (`alive/agent/K`, a hosted block's `alive/agent/LO-HI`
and the runs still there once some left), mapped back to agents by one pure helper (swarm/_liveness.py)."""

from __future__ import annotations

import numpy as np

from swarm.wire import AgentTokens, Keys, agent_token_ids, agents_of_token

PREFIX = Keys("live").alive("agent", "")


def ids(a) -> list[int]:
    return np.asarray(a).tolist()


def test_a_token_names_one_agent_or_a_block_and_nothing_else():
    assert agents_of_token(PREFIX + "7", PREFIX) == range(7, 8)
    assert agents_of_token(PREFIX + "0-2499", PREFIX) == range(0, 2500)
    assert agents_of_token(PREFIX + "5-5", PREFIX) == range(5, 6)
    for bad in ("x", "3-1", "-4", "4-", "1-2-3", "", " 4", "4 "):
        assert agents_of_token(PREFIX + bad, PREFIX) is None, bad
    assert agents_of_token(Keys("live").alive("block-ready", "0-9"), PREFIX) is None  # another role
    assert agents_of_token(Keys("other").alive("agent", 3), PREFIX) is None  # another run
    assert agents_of_token(PREFIX + "10-20", PREFIX, n_agents=20) is None  # beyond the run's agents
    assert agents_of_token(PREFIX + "10-19", PREFIX, n_agents=20) == range(10, 20)


def test_the_tokens_of_the_agents_still_there_are_their_runs():
    assert agent_token_ids(np.arange(0, 2500), single=False) == ["0-2499"]
    assert agent_token_ids(np.r_[0:7, 8:2500], single=False) == ["0-6", "8-2499"]
    assert agent_token_ids(np.array([3]), single=False) == ["3-3"]
    assert agent_token_ids(np.array([3]), single=True) == ["3"]
    assert agent_token_ids(np.zeros(0, dtype=np.int64), single=False) == []


def test_agents_join_and_leave_with_the_tokens_that_name_them():
    t = AgentTokens(PREFIX, 10_000)
    blocks = [f"{lo}-{lo + 2499}" for lo in range(0, 10_000, 2500)]
    joined = [t.update(PREFIX + b, True)[0] for b in blocks]
    assert [(j[0], j[-1], len(j)) for j in map(ids, joined)] == [(lo, lo + 2499, 2500) for lo in range(0, 10_000, 2500)]
    assert t.count() == 10_000 and not len(t.missing(range(10_000)))
    # announced twice (history and live), withdrawn when not live: nothing moves
    assert [ids(x) for x in t.update(PREFIX + blocks[0], True)] == [[], []]
    assert [ids(x) for x in t.update(PREFIX + "3", False)] == [[], []]
    # agent 7 of the first block leaves: the host names the runs still there, then withdraws the whole block's token
    assert [ids(x) for x in t.update(PREFIX + "0-6", True)] == [[], []]
    assert [ids(x) for x in t.update(PREFIX + "8-2499", True)] == [[], []]
    assert [ids(x) for x in t.update(PREFIX + "0-2499", False)] == [[], [7]]
    assert ids(t.missing([5, 7, 9])) == [7] and not t.alive_mask()[7] and t.count() == 9_999
    # agent 7 rejoins as a single agent; then the host of 0–2499 dies: its agents go, 7 stays
    assert [ids(x) for x in t.update(PREFIX + "7", True)] == [[7], []]
    t.update(PREFIX + "0-6", False)
    joined, left = t.update(PREFIX + "8-2499", False)
    assert ids(joined) == [] and ids(left) == list(range(8, 2500))
    assert t.count() == 7_501
    # not an agent token of this run: None, so that a consumer can tell it apart from "nothing moved"
    assert t.update(Keys("live").alive("world"), False) is None
    assert t.update(PREFIX + "9999-10000", True) is None

