"""The collector's per-tick arrays in files (coordinator/_spill.py): same values as in memory, rows released from
residency stay in the file, a late write to a released row is kept."""

from __future__ import annotations

import os

import numpy as np

from coordinator._spill import SpillArrays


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
