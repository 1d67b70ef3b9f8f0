"""The loop's wait for its in-neighbours' states of a tick (lockstep's tick, realtime's same-tick wait,
docs/reliability.md#clocks): the bus's thread strikes off each awaited sender it hears of that tick and wakes the
loop once, when the last is in — not for every state. Node logic on the memory bus, no zenoh."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from agent import AgentNode
from swarm.bus import MemoryNetwork
from swarm.wire import StateRows
from tests import _runs as R

SEED = 20261218
print(f"test_state_wait seed {SEED}")


class _CountingCondition(threading.Condition):
    def __init__(self) -> None:
        super().__init__()
        self.notified = 0

    def notify_all(self) -> None:
        self.notified += 1
        super().notify_all()


@pytest.fixture
def node():
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=6, duration_s=1.0, seed=SEED)
    n = AgentNode(sc, ids=range(3, 4), run_id="wait", bus=MemoryNetwork().open("agent-3"), clock="realtime",
                  single=True, secret=None)
    assert n.ctrl.sources == [2, 4], n.ctrl.sources
    n._cond = _CountingCondition()
    yield n
    n.close()


def _state(node: AgentNode, j: int, tick: int) -> StateRows:
    G, m = node.group, node.law.aux_dim
    rng = np.random.default_rng(SEED + 7 * j + tick)
    return StateRows(tick, tick * node.scenario.dt_s, 0, np.array([j]), np.array([tick], dtype=np.int64),
                     G.exp(0.3 * rng.standard_normal(G.dim))[None], rng.standard_normal((1, m)), np.zeros((1, G.dim)))


def _until(pred, timeout_s: float = 10.0) -> bool:
    """Wait for `pred` (read under the node's lock) with a deadline, polling an Event with timeouts."""
    done = threading.Event()
    for _ in range(int(timeout_s / 0.005)):
        if pred():
            return True
        done.wait(0.005)
    return pred()


def test_the_loop_is_woken_once_when_the_last_awaited_state_of_the_tick_is_heard(node):
    agents, tick = np.array([3]), 5
    checks = []
    missing = node.ctrl.missing
    node.ctrl.missing = lambda *a, **kw: checks.append(1) or missing(*a, **kw)
    result = []
    loop = threading.Thread(target=lambda: result.append(node._await_states(tick, agents, timeout_s=30.0)))
    loop.start()
    assert _until(lambda: node._awaiting == {2, 4}), node._awaiting
    node._heard(_state(node, 2, tick))
    node._heard(_state(node, 4, tick - 1))  # an older tick's state: 4 is still awaited
    with node._cond:
        assert node._awaiting == {4} and node._cond.notified == 0
    assert loop.is_alive() and len(checks) == 1  # not woken: it has not looked again
    node._heard(_state(node, 4, tick))
    loop.join(timeout=10.0)
    assert not loop.is_alive() and result == [[]]
    assert node._cond.notified == 1 and len(checks) == 2  # one wake-up, one more look: all in
    assert node._awaiting is None


def test_a_wait_with_nothing_awaited_wakes_no_one_and_the_deadline_still_ends_it(node):
    # nobody waits: states are queued, nobody is woken
    node._heard(_state(node, 2, 0))
    assert node._cond.notified == 0 and len(node._inbox) == 1
    # a sender never heard: the wait ends at its deadline and names it
    node._heard(_state(node, 4, 0))
    assert node._await_states(1, np.array([3]), timeout_s=0.05) == [2, 4]
    assert node._await_states(0, np.array([3]), timeout_s=0.05) == []


def test_a_stop_ends_the_wait(node):
    result = []
    loop = threading.Thread(target=lambda: result.append(node._await_states(5, np.array([3]), timeout_s=30.0)))
    loop.start()
    assert _until(lambda: node._awaiting is not None)
    node.stop()
    loop.join(timeout=10.0)
    assert not loop.is_alive() and result == [None]
