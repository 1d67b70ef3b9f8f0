"""The bus: what a node of a run needs of its network, and an in-memory network for the node logic.

World, agents and coordinator speak to the run through a `Bus`: put bytes on a key (with a publisher declared
once per key, its QoS chosen by the caller), subscribe to a key expression with a `(key, payload)` callback,
declare a liveliness token, watch tokens come and go, serve and send queries. `swarm.transport.ZenohBus` is the
real one, over a zenoh session. `MemoryNetwork` is a zenoh network inside one process: each `MemoryBus` opened on
it is one node's session, with its own callback thread, so that the processes' logic (their threads, locks and
waits included) runs unchanged, in seconds, without a daemon or a socket.

What the memory bus keeps of zenoh's semantics, because the nodes rely on it:

* key expressions: chunks separated by `/`, `*` one chunk, `**` zero or more;
* per subscriber, the messages of one sender arrive in the order they were put, and so do that sender's token
  changes relative to its messages (a token declared after a subscriber is declared is seen after it);
* callbacks run on the receiving session's own thread, never in the sender's call: a node that puts while
  holding a lock cannot deadlock on a receiver taking its own;
* a node's own puts reach its own subscribers; a watcher created after a token sees it (history);
* closing a session withdraws its tokens (watchers see them go) and its subscriptions and queryables.

What it does not emulate: congestion (nothing is ever dropped or blocked) and network delay. Those stay the
channel model's job, in both, and the claims that depend on zenoh itself keep their real-zenoh tests.
"""

from __future__ import annotations

import functools
import itertools
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, Protocol, Self

from swarm._text import alive_text

__all__ = ["Bus", "MemoryBus", "MemoryNetwork", "Publisher", "Query", "Reply", "SequenceTracker", "Watcher",
           "key_matches"]

Congestion = Literal["block", "drop"]
Callback = Callable[[str, bytes], None]


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...

    def undeclare(self) -> None: ...


class Declared(Protocol):
    def undeclare(self) -> None: ...


class Query(Protocol):
    """A query a queryable received: the key it was sent to, its payload, and the one way to answer it."""

    key: str
    payload: bytes

    def reply(self, payload: bytes) -> None: ...


@dataclass(frozen=True, slots=True)
class Reply:
    """One answer to a query: `ok` the payload of a reply, `err` that of an error reply."""

    ok: bytes | None = None
    err: bytes | None = None


class Bus(Protocol):
    """A node's network session (see the module docstring). Every method may be called from any thread."""

    def publisher(self, key: str, *, congestion: Congestion, express: bool = False,
                  priority: str = "data") -> Publisher: ...

    def put(self, key: str, payload: bytes, *, congestion: Congestion = "block") -> None: ...

    def subscribe(self, key_expr: str, callback: Callback) -> Declared: ...

    def token(self, key: str) -> Declared: ...

    def watch(self, key_expr: str, *, on_change: Callable[[str, bool], None] | None = None) -> Watcher: ...

    def serve(self, key: str, handler: Callable[[Query], None]) -> Declared: ...

    def query(self, key: str, payload: bytes, *, timeout_s: float) -> list[Reply]: ...

    def close(self) -> bool: ...

    @property
    def closed(self) -> bool: ...


@functools.lru_cache(maxsize=1 << 16)
def key_matches(expr: str, key: str) -> bool:
    """Whether the concrete `key` belongs to the key expression `expr` (`*`: one chunk, `**`: any number).
    Cached: every put is matched against every subscription on the network, and a run has few distinct keys."""
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    head = e[0]
    if head == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (head == "*" or head == k[0]) and _match(e[1:], k[1:])


class Watcher:
    """The liveliness tokens alive under a key expression, fed by the bus (`feed`), with waits on them.
    `on_change(key, alive)` runs on the bus's callback thread: keep it short."""

    def __init__(self, *, on_change: Callable[[str, bool], None] | None = None) -> None:
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._seen: set[str] = set()
        self._on_change = on_change
        self._undeclare: Callable[[], None] = lambda: None

    def feed(self, key: str, alive: bool) -> None:
        with self._cond:
            if alive:
                self._alive.add(key)
                self._seen.add(key)
            else:
                self._alive.discard(key)
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(key, alive)

    def alive(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._alive)

    def _wait(self, pred: Callable[[], bool], timeout: float, what: Callable[[], str]) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(what())
                self._cond.wait(remaining)

    def wait_alive(self, keys: Iterable[str], *, timeout: float) -> None:
        """Block until every key in `keys` is alive; raise TimeoutError otherwise."""
        wanted = set(keys)
        self._wait(lambda: wanted <= self._alive, timeout,
                   lambda: f"not alive after {timeout:.1f}s: {alive_text(wanted - self._alive)}")

    def wait_seen(self, keys: Iterable[str], *, timeout: float) -> None:
        """Block until every key has been alive at some point since this watcher was created (a barrier: a
        participant may pass it and withdraw its token before we look)."""
        wanted = set(keys)
        self._wait(lambda: wanted <= self._seen, timeout,
                   lambda: f"never seen alive within {timeout:.1f}s: {alive_text(wanted - self._seen)}")

    def wait_gone(self, keys: Iterable[str], *, timeout: float) -> None:
        """Block until none of `keys` is alive; raise TimeoutError otherwise."""
        wanted = set(keys)
        self._wait(lambda: not (wanted & self._alive), timeout,
                   lambda: f"still alive after {timeout:.1f}s: {alive_text(wanted & self._alive)}")

    def close(self) -> None:
        self._undeclare()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class SequenceTracker:
    """Count messages lost on a lossy channel from per-source sequence numbers.

    Senders stamp each message with a per-source counter incremented by one; the receiver
    feeds ``(source, seq)`` pairs here. Out-of-order or duplicate numbers are counted as
    ``stale`` rather than as losses (zenoh preserves per-publisher order, so they should
    not happen in practice).
    """

    __slots__ = ("_last", "lost", "received", "stale")

    def __init__(self) -> None:
        self._last: dict[Any, int] = {}
        self.received = 0
        self.lost = 0
        self.stale = 0

    def observe(self, source: Any, seq: int) -> int:
        """Record one message; return how many messages from ``source`` it shows were lost."""
        self.received += 1
        last = self._last.get(source)
        if last is None:
            # The first message seen defines the baseline: earlier messages were sent
            # before we subscribed and are not losses.
            self._last[source] = seq
            return 0
        if seq <= last:
            self.stale += 1
            return 0
        gap = seq - last - 1
        self._last[source] = seq
        self.lost += gap
        return gap

    def observe_heartbeat(self, source: Any, last_sent: int) -> int:
        """Record the sender's latest sequence number (final message or periodic heartbeat).

        Gaps only show up when a later message arrives, so losses at the tail of a burst
        stay invisible without this. Sent on a ``"block"`` channel, it is never dropped.
        """
        last = self._last.get(source)
        if last is None or last_sent <= last:
            self._last.setdefault(source, last_sent)
            return 0
        gap = last_sent - last
        self._last[source] = last_sent
        self.lost += gap
        return gap

    def loss_ratio(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


# -- the in-memory network --------------------------------------------------------------------------------


class _Handle:
    """A declared subscription, token, queryable or publisher of a MemoryBus: `undeclare` withdraws it."""

    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare = undeclare
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._undeclare()


class _MemoryPublisher(_Handle):
    def __init__(self, bus: MemoryBus, key: str) -> None:
        super().__init__(lambda: None)
        self._bus, self._key = bus, key

    def put(self, payload: bytes) -> None:
        self._bus.put(self._key, payload)


class _MemoryQuery:
    def __init__(self, key: str, payload: bytes, answers: list[Reply], cond: threading.Condition) -> None:
        self.key, self.payload = key, payload
        self._answers, self._cond = answers, cond

    def reply(self, payload: bytes) -> None:
        with self._cond:
            self._answers.append(Reply(ok=bytes(payload)))
            self._cond.notify_all()


class MemoryNetwork:
    """A zenoh network inside one process. `open()` a bus per node; everything one bus puts, declares or
    withdraws, every bus on the network sees (module docstring: the semantics kept)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._buses: list[MemoryBus] = []
        self._tokens: dict[int, tuple[str, MemoryBus]] = {}  # token id → (key, owner)
        self._ids = itertools.count()
        self.puts = 0  # messages put on the network (each counted once, however many receive it)

    def open(self, name: str = "node") -> MemoryBus:
        bus = MemoryBus(self, name)
        with self._lock:
            self._buses.append(bus)
        return bus

    def _deliver(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.puts += 1
            targets = [(bus, cb) for bus in self._buses for expr, cb in bus._subs.values() if key_matches(expr, key)]
        for bus, cb in targets:
            bus._enqueue(cb, key, payload)

    def _token(self, owner: MemoryBus, key: str) -> int:
        with self._lock:
            tid = next(self._ids)
            self._tokens[tid] = (key, owner)
            watchers = [(bus, w) for bus in self._buses for expr, w in bus._watches.values() if key_matches(expr, key)]
        for bus, w in watchers:
            bus._enqueue(w.feed, key, True)
        return tid

    def _untoken(self, tid: int) -> None:
        with self._lock:
            got = self._tokens.pop(tid, None)
            if got is None:
                return
            key = got[0]
            still = any(k == key for k, _ in self._tokens.values())  # another holder keeps the key alive
            watchers = [] if still else [(bus, w) for bus in self._buses for expr, w in bus._watches.values()
                                         if key_matches(expr, key)]
        for bus, w in watchers:
            bus._enqueue(w.feed, key, False)

    def _queryables(self, key: str) -> list[tuple[MemoryBus, Callable]]:
        with self._lock:
            return [(bus, h) for bus in self._buses for expr, h in bus._serves.values() if key_matches(expr, key)]

    def _remove(self, bus: MemoryBus) -> None:
        with self._lock:
            if bus in self._buses:
                self._buses.remove(bus)


class MemoryBus:
    """One node's session on a MemoryNetwork (see `Bus`). Its callbacks run on its own thread, in arrival order."""

    def __init__(self, network: MemoryNetwork, name: str) -> None:
        self.network, self.name = network, name
        self._subs: dict[int, tuple[str, Callback]] = {}
        self._watches: dict[int, tuple[str, Watcher]] = {}
        self._serves: dict[int, tuple[str, Callable]] = {}
        self._tokens: set[int] = set()
        self._ids = itertools.count()
        self._inbox: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.errors: list[Exception] = []  # what callbacks raised (printed as they happened): tests assert none
        self._thread = threading.Thread(target=self._dispatch, name=f"bus-{name}", daemon=True)
        self._thread.start()

    # -- delivery: one thread per session, in order ------------------------------------------------------
    def _enqueue(self, fn: Callable, *args) -> None:
        with self._cond:
            if self._closed:
                return
            self._inbox.append((fn, args))
            self._cond.notify()

    def _dispatch(self) -> None:
        while True:
            with self._cond:
                while not self._inbox and not self._closed:
                    self._cond.wait()
                if not self._inbox:
                    return
                fn, args = self._inbox.popleft()
            try:
                fn(*args)
            except Exception as exc:  # as zenoh does with a callback that raises: say so, keep delivering
                self.errors.append(exc)
                traceback.print_exc()

    # -- the Bus interface ---------------------------------------------------------------------------------
    def publisher(self, key: str, *, congestion: Congestion, express: bool = False,
                  priority: str = "data") -> _MemoryPublisher:
        del congestion, express, priority  # no congestion in memory: every put arrives
        return _MemoryPublisher(self, key)

    def put(self, key: str, payload: bytes, *, congestion: Congestion = "block") -> None:
        if self._closed:
            raise RuntimeError(f"bus {self.name}: closed")
        self.network._deliver(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: Callback) -> _Handle:
        sid = next(self._ids)
        self._subs[sid] = (key_expr, callback)
        return _Handle(lambda: self._subs.pop(sid, None))

    def token(self, key: str) -> _Handle:
        tid = self.network._token(self, key)
        self._tokens.add(tid)

        def undeclare() -> None:
            self._tokens.discard(tid)
            self.network._untoken(tid)

        return _Handle(undeclare)

    def watch(self, key_expr: str, *, on_change: Callable[[str, bool], None] | None = None) -> Watcher:
        w = Watcher(on_change=on_change)
        wid = next(self._ids)
        # history first, through the callback thread like every later change: nothing overtakes it
        with self.network._lock:
            self._watches[wid] = (key_expr, w)
            existing = sorted({k for k, _ in self.network._tokens.values() if key_matches(key_expr, k)})
            for key in existing:
                self._enqueue(w.feed, key, True)
        w._undeclare = lambda: self._watches.pop(wid, None)
        return w

    def serve(self, key: str, handler: Callable[[Query], None]) -> _Handle:
        qid = next(self._ids)
        self._serves[qid] = (key, handler)
        return _Handle(lambda: self._serves.pop(qid, None))

    def query(self, key: str, payload: bytes, *, timeout_s: float) -> list[Reply]:
        targets = self.network._queryables(key)
        answers: list[Reply] = []
        cond = threading.Condition()
        for bus, handler in targets:
            bus._enqueue(handler, _MemoryQuery(key, bytes(payload), answers, cond))
        with cond:
            cond.wait_for(lambda: len(answers) >= len(targets), timeout=timeout_s)
            return list(answers)

    def close(self) -> bool:
        if self._closed:
            return True
        for tid in list(self._tokens):
            self.network._untoken(tid)
        self._tokens.clear()
        self._subs.clear()
        self._watches.clear()
        self._serves.clear()
        self.network._remove(self)
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
        return True

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
