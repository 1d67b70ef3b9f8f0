"""Child-process roles for tests/test_transport.py (run as ``python tests/_zenoh_helpers.py ROLE``).

Each role opens its own zenoh session in a fresh interpreter, so no session is ever
inherited across fork(). Progress is reported as one JSON object per line on stdout;
the parent waits on those lines instead of sleeping.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

# Running as a script puts tests/ on sys.path, not the repo root.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh

from swarm.transport import (
    LivelinessWatcher,
    SequenceTracker,
    ZenohOptions,
    declare_publisher,
    declare_token,
    open_session,
)


def emit(**event: object) -> None:
    print(json.dumps(event), flush=True)


def run_exchange(ns: argparse.Namespace) -> int:
    """Publish ``n`` numbered messages on our key and receive everybody else's.

    Synchronisation is by liveliness only: ``alive/<name>`` is declared after the
    subscriber (so seeing it implies our subscriber is known), and ``done/<name>`` after
    we received everything, so nobody closes while a peer still waits for its data.
    """
    opts = ZenohOptions.from_cli_args(ns)
    others = [p for p in ns.peers if p != ns.name]
    prefix = ns.prefix
    tracker = SequenceTracker()
    counts = dict.fromkeys(others, 0)
    lock = threading.Lock()
    all_in = threading.Event()

    def on_data(sample: zenoh.Sample) -> None:
        src, seq = sample.payload.to_string().split(" ")
        with lock:
            counts[src] += 1
            tracker.observe(src, int(seq))
            if all(c >= ns.n for c in counts.values()):
                all_in.set()

    t0 = time.monotonic()
    with open_session(opts) as session:
        emit(event="open", name=ns.name, zid=str(session.zid()), open_s=time.monotonic() - t0)
        # Watch the barrier before anyone can pass it, so no done token goes unseen.
        done_watcher = LivelinessWatcher(session, f"{prefix}/done/*")
        # A subscriber also receives its own session's puts unless told otherwise.
        sub = session.declare_subscriber(f"{prefix}/data/*", on_data, allowed_origin=zenoh.Locality.REMOTE)
        alive = declare_token(session, f"{prefix}/alive/{ns.name}")
        pub = declare_publisher(session, f"{prefix}/data/{ns.name}", congestion="block")
        t_wait = time.monotonic()
        with LivelinessWatcher(session, f"{prefix}/alive/*") as watcher:
            try:
                watcher.wait_alive([f"{prefix}/alive/{o}" for o in others], timeout=ns.timeout)
            except TimeoutError as exc:
                # Report what the network looked like, so a failing test says why.
                emit(event="error", name=ns.name, error=str(exc), seen=sorted(watcher.alive()),
                     peers=sorted(str(z) for z in session.info.peers_zid()),
                     routers=sorted(str(z) for z in session.info.routers_zid()))
                return 1
        emit(event="mesh", name=ns.name, zid=str(session.zid()), wait_s=time.monotonic() - t_wait,
             peers=sorted(str(z) for z in session.info.peers_zid()),
             routers=sorted(str(z) for z in session.info.routers_zid()))
        for seq in range(ns.n):
            pub.put(f"{ns.name} {seq}")
        ok = all_in.wait(ns.timeout)
        with lock:
            emit(event="received", name=ns.name, ok=ok, counts=dict(counts),
                 lost=tracker.lost, stale=tracker.stale)
        done = declare_token(session, f"{prefix}/done/{ns.name}")
        done_watcher.wait_seen([f"{prefix}/done/{o}" for o in others], timeout=ns.timeout)
        done_watcher.close()
        for entity in (done, alive, pub, sub):
            entity.undeclare()
        t_close = time.monotonic()
    emit(event="closed", name=ns.name, close_s=time.monotonic() - t_close)
    return 0 if ok else 1


def run_token(ns: argparse.Namespace) -> int:
    """Declare a liveliness token, report, then block until killed or stdin closes."""
    with open_session(ZenohOptions.from_cli_args(ns)) as session:
        _token = declare_token(session, ns.key)
        emit(event="token", key=ns.key, zid=str(session.zid()))
        sys.stdin.read()  # parent closes stdin (or SIGKILLs us) to end the role
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="role", required=True)
    ex = sub.add_parser("exchange")
    ZenohOptions.add_cli_args(ex)
    ex.add_argument("--name", required=True)
    ex.add_argument("--peers", nargs="+", required=True)
    ex.add_argument("--prefix", required=True)
    ex.add_argument("-n", type=int, default=200)
    ex.add_argument("--timeout", type=float, default=10.0)
    tok = sub.add_parser("token")
    ZenohOptions.add_cli_args(tok)
    tok.add_argument("--key", required=True)
    ns = parser.parse_args(argv)
    return run_exchange(ns) if ns.role == "exchange" else run_token(ns)


if __name__ == "__main__":
    sys.exit(main())
