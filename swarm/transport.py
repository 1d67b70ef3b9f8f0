"""Thin zenoh transport layer shared by the world, agent and coordinator processes.

This is the only module in ``swarm`` that imports :mod:`zenoh`; everything else stays
transport-agnostic so it can be unit-tested without a network.

Process model (important)
-------------------------
A zenoh session owns a tokio runtime with background threads. ``fork()`` only copies the
calling thread, so a child forked after :func:`open_session` inherits a session whose
threads do not exist and deadlocks or silently drops traffic. Therefore:

* open sessions only in the process that uses them;
* start child processes with ``subprocess`` or ``multiprocessing`` using the ``"spawn"``
  (or ``"forkserver"``) start method, never ``"fork"``, once any session is open.

Lossy channels
--------------
Plain zenoh publishers expose no counter of messages dropped by ``CongestionControl.DROP``
(the adminspace metrics of this wheel carry only build info). Loss is measured at the
receiver from gaps in an application-level sequence number, see :class:`SequenceTracker`.
(The unstable ``zenoh.ext`` advanced publisher/subscriber can report ``Miss`` events too.)
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import socket
import sys
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Self, get_args

import zenoh

from swarm._bus import Reply, SequenceTracker, Watcher

__all__ = [
    "LivelinessWatcher",
    "Mode",
    "SequenceTracker",
    "ZenohBus",
    "ZenohOptions",
    "add_cli_args",
    "close_session",
    "config_file_path",
    "declare_publisher",
    "declare_token",
    "free_tcp_endpoint",
    "open_session",
    "query_alive",
    "to_config",
    "wait_alive",
]

Mode = Literal["peer", "client", "router"]
Congestion = Literal["block", "drop"]
ReliabilityName = Literal["reliable", "best_effort"]
PriorityName = Literal[
    "real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low", "background"
]

_MODES: tuple[str, ...] = get_args(Mode)


@dataclass(frozen=True, slots=True, kw_only=True)
class ZenohOptions:
    """How a process joins the zenoh network.

    ``connect``/``listen`` accept any sequence of endpoint strings (``"tcp/127.0.0.1:7447"``)
    and are normalised to tuples so the options stay hashable.
    """

    mode: Mode = "peer"
    connect: Sequence[str] = ()
    listen: Sequence[str] = ()
    # Off by default: multicast discovery makes tests and co-located experiments join each
    # other's networks, and it is frequently blocked in containers anyway.
    multicast_scouting: bool = False
    # Gossip is what lets peers that only know one seed endpoint discover each other and
    # form the full mesh that peer-to-peer routing needs (peers do not forward for others).
    gossip_scouting: bool = True
    # Attach an HLC timestamp to every sample published by peers/clients (routers always do).
    timestamping: bool = False
    # Raw config entries applied last, e.g. {"transport/link/tx/lease": 3000}; left out of
    # the hash (dicts are unhashable) but still compared.
    extra: dict[str, Any] = field(default_factory=dict, hash=False)
    config_file: str | None = None  # a zenoh JSON5 config file underneath (TLS, site settings)

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))

    @staticmethod
    def add_cli_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
        """Add zenoh's conventional flags (as used by the zenoh examples and ``zenohd``).

        Destinations are prefixed with ``zenoh_`` so they cannot clash with the host
        program's own options.
        """
        group = parser.add_argument_group("zenoh")
        group.add_argument(
            "-m", "--mode", dest="zenoh_mode", choices=_MODES, default="peer",
            help="zenoh session mode (default: peer)",
        )
        group.add_argument(
            "-e", "--connect", dest="zenoh_connect", action="append", default=[], metavar="ENDPOINT",
            help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
        )
        group.add_argument(
            "-l", "--listen", dest="zenoh_listen", action="append", default=[], metavar="ENDPOINT",
            help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
        )
        scouting = group.add_mutually_exclusive_group()
        scouting.add_argument(
            "--no-multicast-scouting", dest="zenoh_multicast_scouting", action="store_false",
            help="disable UDP multicast discovery (default)",
        )
        scouting.add_argument(
            "--multicast-scouting", dest="zenoh_multicast_scouting", action="store_true",
            help="enable UDP multicast discovery",
        )
        parser.set_defaults(zenoh_multicast_scouting=False)
        group.add_argument(
            "--zenoh-config", dest="zenoh_config", metavar="FILE",
            help="a zenoh JSON5 config file underneath these flags (TLS certificates, site settings)",
        )
        return parser

    @classmethod
    def from_cli_args(cls, ns: argparse.Namespace) -> Self:
        return cls(
            mode=ns.zenoh_mode,
            connect=ns.zenoh_connect,
            listen=ns.zenoh_listen,
            multicast_scouting=ns.zenoh_multicast_scouting,
            config_file=getattr(ns, "zenoh_config", None),
        )


add_cli_args = ZenohOptions.add_cli_args


_HANDSHAKE_TIMEOUT_MS = 60_000
_ACCEPT_PENDING = 1024
# zenoh's own values of the settings above: a config file that changed one keeps its choice
_ZENOH_DEFAULTS = {"transport/unicast/open_timeout": 10_000, "transport/unicast/accept_timeout": 10_000,
                   "transport/unicast/accept_pending": 100}


def to_config(opts: ZenohOptions) -> zenoh.Config:
    """Build a :class:`zenoh.Config`; zenoh validates keys strictly and raises ``ZError``."""
    conf: dict[str, Any] = {
        "mode": opts.mode,
        "connect": {"endpoints": list(opts.connect)},
        "scouting": {
            "multicast": {"enabled": opts.multicast_scouting},
            "gossip": {"enabled": opts.gossip_scouting},
        },
    }
    if opts.listen:
        # Leaving listen unset keeps zenoh's per-mode default (peer: tcp/[::]:0,
        # router: tcp/[::]:7447); an explicit empty list would make a router unreachable.
        conf["listen"] = {"endpoints": list(opts.listen)}
    if opts.mode == "peer" and opts.gossip_scouting:
        # zenoh 1.x wants a list here; the "router|peer" string form from older docs is rejected.
        conf["scouting"]["gossip"]["autoconnect"] = {"peer": ["router", "peer"]}
    # A handshake not done in zenoh's default 10 s is abandoned, and a peer gossip told about is not dialled again:
    # when a hundred processes start at once on a loaded host the mesh stayed incomplete for minutes (a bare
    # zenoh probe, 100 peers, load ~50: 87 of 101 saw every token after 120 s; with 60 s, all 101 within 20 s).
    # accept_pending: a hundred peers can dial one seed at the same moment (zenoh's default allows 100).
    conf["transport"] = {"unicast": {"open_timeout": _HANDSHAKE_TIMEOUT_MS, "accept_timeout": _HANDSHAKE_TIMEOUT_MS,
                                     "accept_pending": _ACCEPT_PENDING}}
    # zenoh's default back-off (1 s doubling to 4 s) turns a few ms of start-up skew
    # between a process and its seed/router into seconds of delay.
    conf["connect"]["retry"] = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
    if opts.timestamping:
        conf["timestamping"] = {"enabled": {"router": True, "peer": True, "client": True}}
    if opts.config_file is None:
        config = zenoh.Config.from_json5(json.dumps(conf))
    else:
        # A zenoh config file (TLS certificates, site settings) is the base; this process's own flags go on
        # top, and empty endpoint lists leave the file's endpoints alone.
        config = zenoh.Config.from_file(str(config_file_path(opts.config_file)))
        if not opts.connect:
            conf.pop("connect")
        for key, value in _flatten(conf):
            if key in _ZENOH_DEFAULTS and json.loads(config.get_json(key)) != _ZENOH_DEFAULTS[key]:
                continue  # the file set it on purpose
            config.insert_json5(key, json.dumps(value))
    for key, value in opts.extra.items():
        config.insert_json5(key, json.dumps(value))
    return config


def config_file_path(path: str | Path) -> Path:
    """`--zenoh-config FILE` as an absolute path (children may run elsewhere), or a one-line ValueError when there is
    no such file (zenoh's own error is a traceback from deep in its loader)."""
    p = Path(path).resolve()
    if not p.is_file():
        raise ValueError(f"--zenoh-config: no file {p}")
    return p


def _flatten(conf: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for key, value in conf.items():
        path = f"{prefix}/{key}" if prefix else key
        if isinstance(value, dict) and key not in ("autoconnect", "enabled", "retry"):
            out += _flatten(value, path)
        else:
            out.append((path, value))
    return out


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """Return ``"tcp/<host>:<port>"`` for a port that was free a moment ago.

    There is an unavoidable window between closing the probe socket and zenoh binding the
    port; on loopback in tests this is good enough.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/[{host}]:{port}" if family == socket.AF_INET6 else f"tcp/{host}:{port}"


_open_sessions: list[zenoh.Session] = []


def close_session(session: zenoh.Session) -> bool:
    """Close a session; False (and one line on stderr) when zenoh's close timed out.

    close() raises "close operation timed out" when RX is wedged on a full FIFO handler, or when a hundred
    processes of a swarm close at once on a loaded host; the process is ending either way, and a traceback there
    would turn a clean stop into a failed child.
    """
    if session.is_closed():
        return True
    try:
        session.close()
    except zenoh.ZError as exc:
        print(f"zenoh: closing the session: {exc}".split(" at /")[0], file=sys.stderr)
        return False
    return True


def _close_open_sessions() -> None:
    for session in _open_sessions:
        with contextlib.suppress(zenoh.ZError):  # keep going so the remaining sessions still get closed
            if not session.is_closed():
                session.close()
    _open_sessions.clear()


# Every callback subscriber (liveliness ones included) owns a non-daemon Python thread
# ("pyo3-closure") that only ends when the subscriber is undeclared or its session closed.
# Interpreter shutdown joins non-daemon threads *before* running atexit hooks, so a process
# that forgets to close its session hangs on exit. threading's private pre-join hook is the
# only place early enough to close sessions; fall back to atexit if it ever disappears.
_register_pre_join = getattr(threading, "_register_atexit", atexit.register)
_register_pre_join(_close_open_sessions)


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open a session. Never ``fork()`` this process afterwards (see the module docstring).

    Prefer ``with open_session(opts) as session:``. Sessions still open when the main
    thread finishes are closed by a shutdown hook, because exiting with a live callback
    subscriber otherwise hangs. Closing undeclares every entity, so remote liveliness
    watchers see the DELETE at once.
    """
    zenoh.try_init_log_from_env()
    session = zenoh.open(to_config(opts))
    # Sessions are not weak-referenceable; prune closed ones so long-lived processes that
    # open many sessions (tests) do not accumulate them.
    _open_sessions[:] = [s for s in _open_sessions if not s.is_closed()]
    _open_sessions.append(session)
    return session


_CONGESTION: dict[str, zenoh.CongestionControl] = {
    "block": zenoh.CongestionControl.BLOCK,
    "drop": zenoh.CongestionControl.DROP,
}
_RELIABILITY: dict[str, zenoh.Reliability] = {
    "reliable": zenoh.Reliability.RELIABLE,
    "best_effort": zenoh.Reliability.BEST_EFFORT,
}


def declare_publisher(
    session: zenoh.Session,
    key: str,
    *,
    congestion: Congestion,
    reliability: ReliabilityName = "reliable",
    express: bool = False,
    priority: zenoh.Priority | PriorityName = "data",
) -> zenoh.Publisher:
    """Declare a publisher whose QoS is chosen explicitly by the caller.

    ``congestion`` has no default on purpose: each channel must decide between

    * ``"block"``: ``put`` waits while the link's TX queue is full, so nothing is lost
      but a slow receiver back-pressures the sender (zenoh closes the link if it stays
      blocked for ``transport/link/tx/queue/congestion_control/block/wait_before_close``,
      5 s by default);
    * ``"drop"``: ``put`` waits at most ``.../congestion_control/drop/wait_before_drop``
      (1 ms) for queue space, then discards the message. zenoh does not count these drops;
      use :class:`SequenceTracker` at the receiver.

    ``express=True`` sends the message at once instead of batching it (lower latency, more
    packets). ``reliability`` is a hint for choosing among links of different reliability;
    over the single TCP link we use, nothing is lost except by congestion control.
    """
    prio = priority if isinstance(priority, zenoh.Priority) else getattr(zenoh.Priority, priority.upper())
    return session.declare_publisher(
        key,
        congestion_control=_CONGESTION[congestion],
        reliability=_RELIABILITY[reliability],
        express=express,
        priority=prio,
    )


# --------------------------------------------------------------------------- liveliness


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Announce that this process is alive under ``key`` until the token or session dies.

    Remote watchers see a PUT now and a DELETE when the token is undeclared, the session is
    closed, or (after a crash) the transport to this process is detected as closed.
    """
    return session.liveliness().declare_token(key)


def query_alive(session: zenoh.Session, key_expr: str, *, timeout: float = 1.0) -> set[str]:
    """One-shot snapshot of the liveliness tokens matching ``key_expr``."""
    replies = session.liveliness().get(key_expr, timeout=timeout)
    return {str(reply.ok.key_expr) for reply in replies if reply.ok is not None}


class LivelinessWatcher(Watcher):
    """Track which liveliness tokens under ``key_expr`` are alive (a zenoh liveliness subscriber with
    ``history=True``, so tokens that already exist are reported too). ``on_change(key, alive)`` runs on a zenoh
    callback thread: keep it short and non-blocking (hand work over to a queue/Event)."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        *,
        on_change: Callable[[str, bool], None] | None = None,
    ) -> None:
        super().__init__(on_change=on_change)
        subscriber = session.liveliness().declare_subscriber(key_expr, self._on_sample, history=True)
        self._undeclare = subscriber.undeclare

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.feed(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)


# --------------------------------------------------------------------------- the bus over zenoh


class _ZenohQuery:
    __slots__ = ("_query", "key", "payload")

    def __init__(self, query: zenoh.Query) -> None:
        self._query = query
        self.key = str(query.key_expr)
        self.payload = query.payload.to_bytes() if query.payload is not None else b""

    def reply(self, payload: bytes) -> None:
        # with the query's congestion control, BLOCK (ZenohBus.query): zenoh gives a reply its query's QoS
        self._query.reply(self.key, payload)


class ZenohBus:
    """The `swarm.bus.Bus` of a node over one zenoh session (opened here, closed with the bus: use ``with``)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    @classmethod
    def open(cls, opts: ZenohOptions) -> ZenohBus:
        """Raises ConnectionError (one line) when a client reaches none of its endpoints."""
        try:
            return cls(open_session(opts))
        except zenoh.ZError as exc:
            if not str(exc).startswith("Unable to connect"):
                raise
            raise ConnectionError(f"nothing answers at {', '.join(opts.connect) or 'no endpoint'}") from None

    def publisher(self, key: str, *, congestion: Congestion, express: bool = False,
                  priority: PriorityName = "data") -> zenoh.Publisher:
        return declare_publisher(self.session, key, congestion=congestion, express=express, priority=priority)

    def put(self, key: str, payload: bytes, *, congestion: Congestion = "block") -> None:
        self.session.put(key, payload, congestion_control=_CONGESTION[congestion])

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        return self.session.declare_subscriber(key_expr, on_sample)

    def token(self, key: str) -> zenoh.LivelinessToken:
        return declare_token(self.session, key)

    def watch(self, key_expr: str, *, on_change: Callable[[str, bool], None] | None = None) -> LivelinessWatcher:
        return LivelinessWatcher(self.session, key_expr, on_change=on_change)

    def serve(self, key: str, handler: Callable[[_ZenohQuery], None]) -> zenoh.Queryable:
        return self.session.declare_queryable(key, lambda query: handler(_ZenohQuery(query)))

    def query(self, key: str, payload: bytes, *, timeout_s: float) -> list[Reply]:
        out = []
        # BLOCK, and so is the reply (zenoh gives it the query's QoS): an acknowledgement is never dropped for a
        # full TX queue, where the CLI that asked would report a fault it requested as unanswered although the run
        # applied it
        replies = self.session.get(key, payload=payload, timeout=timeout_s,
                                   congestion_control=zenoh.CongestionControl.BLOCK)
        for reply in replies:
            if reply.ok is not None:
                out.append(Reply(ok=reply.ok.payload.to_bytes()))
            else:
                out.append(Reply(err=reply.err.payload.to_bytes()))
        return out

    def close(self) -> bool:
        return close_session(self.session)

    @property
    def closed(self) -> bool:
        return self.session.is_closed()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _covering_key_expr(keys: Sequence[str]) -> str:
    """Smallest ``prefix/**`` expression covering all ``keys`` (``**`` also matches zero chunks)."""
    split = [k.split("/") for k in keys]
    prefix: list[str] = []
    for chunks in zip(*split, strict=False):
        if len(set(chunks)) != 1 or any(c in ("*", "**") or "$*" in c for c in chunks):
            break
        prefix.append(chunks[0])
    return "/".join([*prefix, "**"])


def wait_alive(
    session: zenoh.Session,
    keys: Iterable[str],
    *,
    timeout: float,
    key_expr: str | None = None,
) -> None:
    """Block until all liveliness ``keys`` are alive, or raise ``TimeoutError``.

    ``key_expr`` is the subscription used to watch them; by default the common prefix of
    ``keys`` followed by ``/**``.
    """
    wanted = list(dict.fromkeys(keys))
    if not wanted:
        return
    with LivelinessWatcher(session, key_expr or _covering_key_expr(wanted)) as watcher:
        watcher.wait_alive(wanted, timeout=timeout)
