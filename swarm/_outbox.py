"""Publishing off the control loop, without losing what zenoh was handed.

A realtime publisher with `DROP` congestion control loses a message whenever the link's TX queue (two batches
per priority; one message each when express) stays full for 1 ms, which a saturated host does now and then: the
10-minute soak lost 20 of 1,055,530 states that way, losses no channel model decided. With `BLOCK` nothing is
dropped, but `put` then waits for as long as the queue stays full — seconds if a subscriber's process is stopped
and the TCP buffers towards it fill (zenoh closes that link after `wait_before_close`, 5 s) — and a control loop
calling `put` would wait with it.

The `Outbox` keeps both properties. The control loop `offer`s a message and goes on; one sender thread per
process puts it with `BLOCK` (the put releases the GIL while it waits). If a slot's previous message is still
waiting when the next one comes, the thread is stuck in a put on a congested link: the newer message replaces the
older one, and the replaced one is counted as superseded — a decision made and counted here, the freshest state
wins, as realtime wants. Sequence numbers are assigned when a message is put, so a receiver's sequence gap can
only be a message zenoh lost (a link it closed), never one this side chose not to send.

The bound: `offer` holds a lock for a few dictionary operations and never waits on the network, so a slow or
stopped subscriber cannot stall the loop that offers; it can delay this process's messages to every subscriber
of the same publisher by at most zenoh's `wait_before_close`, after which zenoh drops the stuck link.
"""

from __future__ import annotations

import ctypes
import functools
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

__all__ = ["Outbox", "name_os_thread"]


def name_os_thread(name: str) -> None:
    """Give the calling thread its name in the operating system too (`top -H`, /proc/<pid>/task/<tid>/comm, the
    runtime benchmark's per-thread table): Python keeps its thread names to itself. Linux keeps 15 bytes; other
    systems keep the name in Python only."""
    if sys.platform.startswith("linux"):
        _libc().prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)


_PR_SET_NAME = 15


@functools.cache
def _libc():
    return ctypes.CDLL(None, use_errno=True)


class Outbox:
    """One sender thread for the publishers in `publishers` (slot name → zenoh publisher declared with BLOCK)."""

    def __init__(self, publishers: dict[str, Any], *, name: str = "outbox") -> None:
        self._pubs = dict(publishers)
        self._cond = threading.Condition()
        self._pending: dict[str, Callable[[int], bytes]] = {}  # slot → builder; the longest-waiting slot first
        self.seq = dict.fromkeys(self._pubs, 0)  # the sequence number the slot's next put will carry
        self.counts: Counter[str] = Counter()  # "<slot> sent", "<slot> superseded", "<slot> failed", ...
        self.put_s_max = 0.0  # the longest single put: how long a congested link held the thread
        self._put_since: float | None = None
        self._in_flight: str | None = None
        self._abandoned = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def offer(self, slot: str, build: Callable[[int], bytes]) -> None:
        """Queue `build(seq) -> payload` for `slot`, replacing a message of that slot not put yet. Never blocks on
        the network."""
        with self._cond:
            if self._closed:
                return
            if slot in self._pending:
                # replaced where it waits: moving it behind the other slots would starve it whenever the thread is
                # slower than the loop (each new state would go first, each command be replaced again)
                self.counts[f"{slot} superseded"] += 1
            self._pending[slot] = build
            self._cond.notify()

    def put_in_progress_s(self) -> float:
        """How long the current put has been waiting (0 when none is)."""
        since = self._put_since
        return 0.0 if since is None else time.monotonic() - since

    def _run(self) -> None:
        name_os_thread(self._thread.name)
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                slot = next(iter(self._pending))
                build = self._pending.pop(slot)
                seq = self.seq[slot]
                self.seq[slot] = seq + 1
                self._put_since = t0 = time.monotonic()
                self._in_flight = slot
            try:
                self._pubs[slot].put(build(seq))
                outcome = "sent"
            except Exception:  # the session is closing under us; the message never left, and is counted so
                outcome = "failed"
            with self._cond:
                self._put_since = self._in_flight = None
                self.put_s_max = max(self.put_s_max, time.monotonic() - t0)
                if self._abandoned:  # close() gave up waiting and counted it as in flight
                    return
                self.counts[f"{slot} {outcome}"] += 1

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the thread; what was offered and not put yet is counted as unsent. A put under way is waited for up
        to `timeout_s`, then counted as in flight (its thread is a daemon: it ends when the put does, or with the
        session)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            for slot in self._pending:
                self.counts[f"{slot} unsent at stop"] += 1
            self._pending.clear()
            self._cond.notify_all()
        self._thread.join(timeout=timeout_s)
        with self._cond:
            if self._thread.is_alive() and self._in_flight is not None:
                self.counts[f"{self._in_flight} in flight at stop"] += 1
                self._abandoned = True

    def close_into(self, counters: dict, *, names: dict[str, str]) -> None:
        """Close, then report every count under the sender's own word for each slot (`names`: slot → "states", ...)
        and the longest put, so a host's batches and an agent's messages read alike in summary.json."""
        self.close()
        for key, n in self.counts.items():
            slot, _, what = key.partition(" ")
            counters[f"{names[slot]} {what}"] = n
        counters["longest put (ms)"] = round(1e3 * self.put_s_max, 1)
