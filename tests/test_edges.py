"""The delivered graph as edges: DeliveredEdges against the dense adjacency it replaces, trajectory.npz in both
formats, and the collector's per-tick edges."""

from __future__ import annotations

import re

import numpy as np
import pytest

from swarm.trajectory import DeliveredEdges, Trajectory

SEED = 11


def _dense(rng, T=7, n=9, p=0.3):
    a = (rng.random((T, n, n)) < p).astype(np.uint8)
    a[2] = 0  # a sample without an edge
    return a


def test_edges_read_back_the_dense_adjacency_row_by_row():
    rng = np.random.default_rng(SEED)
    a = _dense(rng)
    e = DeliveredEdges.from_dense(a)
    np.testing.assert_array_equal(e.dense(), a)
    np.testing.assert_array_equal(e.counts(), a.sum(axis=(1, 2)))
    k, j = e.at(4)
    assert set(zip(k.tolist(), j.tolist(), strict=True)) == set(zip(*np.nonzero(a[4]), strict=True))
    for rows in (slice(1, 5), np.array([5, 0, 2]), np.array([True, False] * 3 + [True])):
        np.testing.assert_array_equal(e.take(rows).dense(), a[rows])
    keep = np.array([0, 3, 4, 8])
    np.testing.assert_array_equal(e.among(keep).dense(), a[:, keep][:, :, keep])
    no_loops = a & ~np.eye(a.shape[1], dtype=np.uint8)[None].astype(bool)
    np.testing.assert_array_equal(e.without_self_loops().dense(), no_loops)
    lk, lj = np.array([0, 3, 3, 8]), np.array([1, 2, 2, 0])  # a pair twice
    np.testing.assert_array_equal(e.has(lk, lj), a[:, lk, lj].astype(bool))
    coo = DeliveredEdges.from_coo(e.row()[::-1], e.receiver[::-1], e.sender[::-1], n_samples=len(a),
                                  n_agents=a.shape[1])
    assert coo.equals(e)
    both = DeliveredEdges.concat([e.take(slice(0, 3)), e.take(slice(3, 7))], n_agents=a.shape[1])
    assert both.equals(e)


def test_dense_refuses_a_swarm_too_large_and_says_what_to_read():
    e = DeliveredEdges.empty(1200, 10_000)
    with pytest.raises(ValueError, match=r"read the edge list \(Trajectory.edges\) instead"):
        e.dense()


def _traj(a, **kw):
    T, n = a.shape[:2]
    return Trajectory(t=np.arange(T) * 0.1, g=np.broadcast_to(np.eye(3), (T, n, 3, 3)).copy(),
                      xi=np.zeros((T, n, 3)), aux=np.zeros((T, n, 3)), group="SO3", law="tc_general", dt_s=0.1, **kw)


def test_trajectory_npz_holds_the_edge_list_and_reads_the_dense_format_too(tmp_path):
    rng = np.random.default_rng(SEED)
    a = _dense(rng)
    tr = _traj(a, adjacency=a)
    path = tr.save(tmp_path / "trajectory.npz")
    with np.load(path) as z:
        assert "adjacency" not in z.files and {"edge_sample", "edge_receiver", "edge_sender"} <= set(z.files)
        assert z["edge_sample"].dtype == np.int32 and len(z["edge_sample"]) == a.sum()
    back = Trajectory.load(path)
    assert back.edges.equals(tr.edges)
    np.testing.assert_array_equal(back.adjacency, a)
    old = tmp_path / "dense.npz"  # the dense (T, N, N) form
    np.savez_compressed(old, t=tr.t, g=tr.g, xi=tr.xi, aux=tr.aux, adjacency=a, group=np.array("SO3"),
                        law=np.array("tc_general"), dt_s=np.array(0.1))
    assert Trajectory.load(old).edges.equals(tr.edges)
    bad = tmp_path / "bad.npz"
    np.savez_compressed(bad, t=tr.t, g=tr.g, xi=tr.xi, aux=tr.aux, group=np.array("SO3"),
                        law=np.array("tc_general"), dt_s=np.array(0.1))
    with pytest.raises(ValueError, match=re.escape("not a lieswarm trajectory (missing edge_sample, edge_receiver, "
                                                   "edge_sender (or a dense adjacency))")):
        Trajectory.load(bad)
    with pytest.raises(ValueError, match="exactly one"):
        _traj(a)


@pytest.mark.parametrize("in_files", [False, True])
def test_the_collectors_edges_of_a_tick_are_each_agents_newest_admitted_command(tmp_path, in_files):
    """Commands for one tick in parts (blocks, repeats): an agent's row is the newest command naming it, as the
    dense a[t, k, :] = 0 then a[t, k, j] = 1 of each command had it; ticks settled into the spill file in between
    (then reopened by a late command) answer the same."""
    import numpy as np

    from coordinator._spill import SpillArrays, SpillEdges

    rng = np.random.default_rng(7)
    n, T = 12, 5
    store = SpillEdges(n, T, SpillArrays(tmp_path if in_files else None))
    dense = np.zeros((T, n, n), dtype=np.uint8)
    for _ in range(40):
        t = int(rng.integers(T))
        agents = np.unique(rng.choice(n, size=int(rng.integers(1, 5)), replace=False))
        edges = np.array([(k, j) for k in agents for j in rng.choice(n, size=int(rng.integers(0, 3)), replace=False)],
                         dtype=np.int64).reshape(-1, 2)
        store.add(t, agents, edges)
        dense[t, agents] = 0
        dense[t, edges[:, 0], edges[:, 1]] = 1
        if rng.random() < 0.3:  # read in between: a merged tick takes later commands as well
            np.testing.assert_array_equal(store.of(np.arange(T)).dense(), dense)
        if rng.random() < 0.2:  # settled into the file; a later command for such a tick reopens it
            store.settle(int(rng.integers(T + 1)))
    np.testing.assert_array_equal(store.of(np.arange(T)).dense(), dense)
    np.testing.assert_array_equal(store.of(np.array([3, 1])).dense(), dense[[3, 1]])


def test_a_trajectory_is_immutable_and_copies():
    import copy
    import pickle

    a = np.zeros((2, 3, 3), dtype=np.uint8)
    a[0, 1, 2] = 1
    tr = _traj(a, adjacency=a)
    with pytest.raises(AttributeError, match="immutable"):
        tr.t = np.zeros(2)
    assert pickle.loads(pickle.dumps(tr)).edges.equals(tr.edges)
    assert copy.deepcopy(tr).adjacency.sum() == 1
