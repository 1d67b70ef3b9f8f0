"""Per-tick arrays of a whole run held in files, so the coordinator's resident memory does not grow with the run.

The collector preallocates every tick of the run (g, ξ, aux, alive: about 140 kB per second of a
20-agent run at 50 Hz). In anonymous memory those pages become resident as the run writes them, so RSS climbs
for as long as the run lasts. Here each array is a shared mapping of an unlinked temporary file in the run
directory: rows the run has moved past are dropped from this process's page tables (`MADV_DONTNEED`) and live
on in the file. Dropping is only a residency hint: a late write to a dropped row faults the page back in from
the file with its data intact, so correctness never depends on which rows were dropped.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap
import os
import tempfile
from pathlib import Path

import numpy as np

from swarm.trajectory import DeliveredEdges

__all__ = ["SpillArrays", "SpillEdges", "trim_heap"]

_PAGE = mmap.PAGESIZE
_FILL_CHUNK_BYTES = 4 << 20


class SpillArrays:
    """Allocates (T, ...) arrays in files under `directory` (anonymous memory when it is None). A mapping lives as
    long as the arrays made from it."""

    def __init__(self, directory: str | Path | None) -> None:
        self.directory = None if directory is None else Path(directory)
        self._maps: list[tuple[mmap.mmap, int]] = []  # (mapping, bytes per row)
        self._released = 0  # rows before this one are released in every array

    def full(self, shape: tuple[int, ...], fill, dtype) -> np.ndarray:
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape)) * dtype.itemsize
        if self.directory is None or nbytes == 0 or not hasattr(mmap.mmap, "madvise"):
            return np.full(shape, fill, dtype=dtype)
        self.directory.mkdir(parents=True, exist_ok=True)
        # unlinked at once: the file goes with the process however it ends, and only the mapping names it
        with tempfile.TemporaryFile(dir=self.directory, prefix=".collector-") as f:
            if fill == 0:
                f.truncate(nbytes)  # sparse: blocks are allocated as rows are written
            else:  # written through the file, not the mapping, so nothing becomes resident here
                pattern = np.full(max(1, _FILL_CHUNK_BYTES // dtype.itemsize), fill, dtype=dtype).tobytes()
                left = nbytes
                while left > 0:
                    left -= f.write(pattern[:left])
                f.flush()
            mm = mmap.mmap(f.fileno(), nbytes, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        row = nbytes // shape[0] if shape and shape[0] else nbytes
        self._maps.append((mm, row))
        return np.ndarray(shape, dtype=dtype, buffer=mm)

    def zeros(self, shape: tuple[int, ...], dtype) -> np.ndarray:
        return self.full(shape, 0, dtype)

    def release(self, before_row: int) -> None:
        """Drop rows [.., before_row) of every array from resident memory (they stay in the files)."""
        if before_row <= self._released:
            return
        for mm, row in self._maps:
            start = (self._released * row) // _PAGE * _PAGE
            end = (before_row * row) // _PAGE * _PAGE  # a page still shared with a live row stays
            if end > start:
                mm.madvise(mmap.MADV_DONTNEED, start, end - start)
        self._released = before_row


class SpillEdges:
    """The delivered edges of each tick of a run, as the commands bring them: (agents, edges k ⇐ j) per command; a
    later command of an agent for a tick replaces that agent's row (`of`). Under the caller's lock.

    Ticks the run has moved past are settled (`settle`): their commands merged once into one edge list, appended
    to a file under `directory` (unlinked; in memory without one) with the tick's (start, count) in spilled
    per-tick arrays, so resident memory holds only the ticks still open. A command for a settled tick (a late one)
    merges it again, onto the end of the file."""

    def __init__(self, n_agents: int, n_ticks: int, spill: SpillArrays) -> None:
        self.n = n_agents
        self._parts: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}  # open tick → [(agents, edges (E, 2))]
        self._start = spill.zeros((n_ticks,), np.int64)  # a settled tick's first edge in the file
        self._count = spill.full((n_ticks,), -1, np.int64)  # its edges (-1: not settled)
        self._file = tempfile.TemporaryFile(dir=spill.directory, prefix=".collector-edges-") \
            if spill.directory is not None else None
        self._memory = bytearray()
        self._end = 0  # edges in the file
        self.settled_before = 0  # every tick before this one is settled

    def add(self, tick: int, agents: np.ndarray, edges: np.ndarray) -> None:
        if not len(agents):
            return
        parts = self._parts.get(tick)
        if parts is None:
            parts = self._parts[tick] = []
            if self._count[tick] >= 0:  # a late command for a settled tick: it reopens with what it had
                parts.append((np.arange(self.n, dtype=np.int32), self._read(tick)))
                self._count[tick] = -1
        parts.append((np.asarray(agents, dtype=np.int32), np.asarray(edges, dtype=np.int32).reshape(-1, 2)))

    def _merged(self, tick: int) -> np.ndarray:
        parts = self._parts.get(tick)
        if not parts:
            return self._read(tick)
        if len(parts) > 1:  # newest first: an agent's row is the newest command's that names it; merged once
            taken = np.zeros(self.n, dtype=bool)
            keep = []
            for agents, e in reversed(parts):
                keep.append(e[~taken[e[:, 0]]])
                taken[agents] = True
            parts[:] = [(np.flatnonzero(taken).astype(np.int32), np.concatenate(keep[::-1]))]
        return parts[0][1]

    def _read(self, tick: int) -> np.ndarray:
        count = int(self._count[tick])
        if count <= 0:
            return np.zeros((0, 2), dtype=np.int32)
        offset, nbytes = int(self._start[tick]) * 8, count * 8
        raw = os.pread(self._file.fileno(), nbytes, offset) if self._file is not None else \
            bytes(self._memory[offset:offset + nbytes])
        return np.frombuffer(raw, dtype=np.int32).reshape(-1, 2)

    def settle(self, before_tick: int) -> None:
        """Ticks before `before_tick` go to the file (and a late command reopens its tick, see the class)."""
        for tick in sorted(t for t in self._parts if t < before_tick):
            e = np.ascontiguousarray(self._merged(tick), dtype=np.int32)
            del self._parts[tick]
            self._start[tick], self._count[tick] = self._end, len(e)
            if self._file is not None:
                os.pwrite(self._file.fileno(), e.tobytes(), self._end * 8)
            else:
                self._memory += e.tobytes()
            self._end += len(e)
        self.settled_before = max(self.settled_before, before_tick)

    @property
    def open_ticks(self) -> int:
        return len(self._parts)

    def of(self, ticks: np.ndarray) -> DeliveredEdges:
        ticks = np.asarray(ticks, dtype=np.int64)
        per = [self._merged(int(t)) for t in ticks.tolist()]
        e = np.concatenate(per) if per else np.zeros((0, 2), dtype=np.int32)
        rows = np.repeat(np.arange(len(ticks)), [len(p) for p in per])
        return DeliveredEdges.from_coo(rows, e[:, 0], e[:, 1], n_samples=len(ticks), n_agents=self.n)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


_libc = None


def trim_heap() -> bool:
    """Hand the C heap's free pages back to the system (glibc `malloc_trim`); False where there is no such call.

    glibc keeps what was freed for reuse, so a process's RSS is the high-water mark of its heap, not what it uses:
    in a 4-minute run of 20 agents at 50 Hz on a saturated host the coordinator's heaps grew from 61 to 78 MB while
    20–44 MB of them were in use (mallinfo2): each larger burst (a backlog of callbacks, the ghost run's arrays)
    raised the high-water mark for good. Trimming now and then makes resident memory follow what is in use."""
    global _libc
    if _libc is None:
        name = ctypes.util.find_library("c")
        try:
            _libc = ctypes.CDLL(name) if name else False
        except OSError:
            _libc = False
        if _libc is not False and not hasattr(_libc, "malloc_trim"):
            _libc = False
    if _libc is False:
        return False
    _libc.malloc_trim(0)
    return True
