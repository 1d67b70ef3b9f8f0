"""The collector's per-tick arrays in files (coordinator/_spill.py): same values as in memory, rows released from
residency stay in the file, a late write to a released row is kept."""

from __future__ import annotations

import os

import numpy as np
import pytest

from coordinator._spill import SpillArrays, SpillEdges


def _mapping_rss_kb(arr: np.ndarray) -> int:
    """Resident kB of the mapping that holds `arr` (from /proc/self/smaps)."""
    addr = arr.ctypes.data
    inside = False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = lo <= addr < hi
            elif inside and line.startswith("Rss:"):
                return int(line.split()[1])
    raise AssertionError("no mapping holds the array")


def test_spilled_arrays_hold_what_was_written_and_release_keeps_it(tmp_path):
    sp = SpillArrays(tmp_path)
    T = 4000
    g = sp.zeros((T, 5, 3, 3), np.float64)
    aux = sp.full((T, 5, 2), np.nan, np.float64)
    have = sp.zeros((T,), bool)
    assert not have.any() and not g.any() and np.isnan(aux).all()
    ref_g, ref_aux = np.zeros_like(g), np.full_like(aux, np.nan)
    rng = np.random.default_rng(0)
    for t in range(T):
        g[t] = ref_g[t] = rng.normal(size=(5, 3, 3))
        if t % 3:
            aux[t] = ref_aux[t] = rng.normal(size=(5, 2))
        have[t] = True
        if t % 500 == 499:
            sp.release(t - 100)
    g[7] = ref_g[7] = 42.0  # a late write to a released row
    np.testing.assert_array_equal(g, ref_g)
    np.testing.assert_array_equal(aux, ref_aux)  # NaN where never written
    assert have.all()
    assert os.listdir(tmp_path) == []  # the files are unlinked: nothing is left behind, however the process ends


def test_released_rows_leave_resident_memory(tmp_path):
    sp = SpillArrays(tmp_path)
    a = sp.zeros((2000, 4096), np.uint8)  # one page per row
    a[:] = 1
    before = _mapping_rss_kb(a)
    sp.release(1900)
    after = _mapping_rss_kb(a)
    assert before >= 2000 * 4 * 0.9
    assert after <= 200 * 4 + 8, (before, after)
    assert int(a.sum()) == 2000 * 4096  # and reading them brings them back from the file
    assert _mapping_rss_kb(a) >= 2000 * 4 * 0.9


def test_without_a_directory_the_arrays_are_ordinary(tmp_path):
    sp = SpillArrays(None)
    a = sp.full((10, 3), np.nan, np.float64)
    assert isinstance(a, np.ndarray) and a.base is None and np.isnan(a).all()
    sp.release(5)  # nothing to release: a no-op


@pytest.mark.parametrize("in_files", [True, False])
def test_spilled_edges_keep_the_newest_command_of_each_agent_and_leave_memory_once_settled(tmp_path, in_files):
    """The collector's delivered edges (SpillEdges): per tick, a later command of an agent replaces its row;
    ticks the run moved past are merged into the file and leave the in-memory table; a late command for a settled
    tick still replaces its agent's row there; the answer is the same wherever a tick is held."""
    n, T = 5, 400
    sp = SpillArrays(tmp_path if in_files else None)
    edges = SpillEdges(n, T, sp)
    for t in range(T):
        # block 0–2 with agent 0 using 1 and 2, agent 2 using 1; block 3–4 with agent 3 using t % 5 unless 3
        edges.add(t, np.array([0, 1, 2]), np.array([[0, 1], [0, 2], [2, 1]]))
        edges.add(t, np.array([3, 4]), np.array([[3, t % 5]]) if t % 5 != 3 else np.zeros((0, 2)))
        if t % 2:  # agent 0 again, a newer command: it used 4 only
            edges.add(t, np.array([0]), np.array([[0, 4]]))
        if t % 50 == 49:
            edges.settle(t - 10)
    assert edges.open_ticks <= 11 and edges.settled_before == T - 11
    edges.add(5, np.array([2]), np.array([[2, 3]]))  # late, onto a settled tick
    got = edges.of(np.arange(T))

    def expected(t):
        rows = [[0, 4]] if t % 2 else [[0, 1], [0, 2]]
        rows += [[2, 3]] if t == 5 else [[2, 1]]
        rows += [[3, t % 5]] if t % 5 != 3 else []
        return sorted(rows)

    for t in range(T):
        i = slice(got.ptr[t], got.ptr[t + 1])
        assert sorted(np.stack([got.receiver[i], got.sender[i]], axis=1).tolist()) == expected(t), t
    edges.settle(T)
    assert edges.open_ticks == 0
    again = edges.of(np.arange(T))
    assert np.array_equal(again.ptr, got.ptr) and np.array_equal(again.sender, got.sender)
