"""Tests for swarm.transport: pure option/config logic, then real zenoh processes on loopback.

Integration tests start children with ``subprocess`` (fork+exec, so no zenoh session is
ever duplicated into a running child) and synchronise only on events: JSON lines from
children, liveliness tokens and threading.Events with timeouts, never on sleeps.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from swarm.transport import (
    LivelinessWatcher,
    SequenceTracker,
    ZenohOptions,
    _covering_key_expr,
    declare_publisher,
    declare_token,
    free_tcp_endpoint,
    open_session,
    query_alive,
    to_config,
    wait_alive,
)

HELPER = Path(__file__).with_name("_zenoh_helpers.py")
EVENT_TIMEOUT = 15.0


# --------------------------------------------------------------------------- options/config


def _parse(argv: list[str]) -> ZenohOptions:
    parser = argparse.ArgumentParser()
    parser.add_argument("--other")
    ZenohOptions.add_cli_args(parser)
    return ZenohOptions.from_cli_args(parser.parse_args(argv))


def test_cli_defaults() -> None:
    assert _parse([]) == ZenohOptions(mode="peer", connect=(), listen=(), multicast_scouting=False)


def test_cli_flags_are_repeatable_and_toggle_scouting() -> None:
    opts = _parse(["-m", "client", "-e", "tcp/a:1", "--connect", "tcp/b:2", "-l", "tcp/c:3",
                   "--multicast-scouting", "--other", "x"])
    assert opts.mode == "client"
    assert opts.connect == ("tcp/a:1", "tcp/b:2")
    assert opts.listen == ("tcp/c:3",)
    assert opts.multicast_scouting is True
    assert _parse(["--no-multicast-scouting"]).multicast_scouting is False


def test_cli_rejects_unknown_mode() -> None:
    with pytest.raises(SystemExit):
        _parse(["-m", "broker"])


def test_options_validate_and_normalise() -> None:
    opts = ZenohOptions(connect=["tcp/127.0.0.1:1"])
    assert opts.connect == ("tcp/127.0.0.1:1",)
    hash(opts)  # frozen and hashable: usable as a dict key / in sets
    with pytest.raises(ValueError, match="mode"):
        ZenohOptions(mode="broker")  # type: ignore[arg-type]


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def test_to_config_sets_the_zenoh_keys() -> None:
    conf = to_config(ZenohOptions(mode="peer", connect=["tcp/127.0.0.1:7000"], listen=["tcp/127.0.0.1:7001"]))
    assert _get(conf, "mode") == "peer"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7001"]
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is True
    assert _get(conf, "scouting/gossip/autoconnect") == {"peer": ["router", "peer"]}


def test_to_config_defaults_extra_and_timestamping() -> None:
    conf = to_config(ZenohOptions(mode="router", multicast_scouting=True, timestamping=True,
                                  extra={"transport/link/tx/lease": 3000}))
    assert _get(conf, "mode") == "router"
    assert _get(conf, "scouting/multicast/enabled") is True
    # No explicit listen: zenoh's per-mode default (router: tcp/[::]:7447) is kept.
    assert _get(conf, "listen/endpoints")["router"] == ["tcp/[::]:7447"]
    assert _get(conf, "timestamping/enabled") == {"router": True, "peer": True, "client": True}
    assert _get(conf, "transport/link/tx/lease") == 3000


def test_handshakes_wait_for_a_loaded_host_unless_a_config_file_chose_otherwise(tmp_path: Path) -> None:
    # zenoh's 10 s handshake timeout left a 100-peer mesh incomplete for minutes on a loaded 2-core host
    conf = to_config(ZenohOptions(connect=["tcp/127.0.0.1:7000"]))
    assert _get(conf, "transport/unicast/open_timeout") == 60_000
    assert _get(conf, "transport/unicast/accept_timeout") == 60_000
    assert _get(conf, "transport/unicast/accept_pending") == 1024
    site = tmp_path / "site.json5"
    site.write_text('{mode: "peer", transport: {unicast: {open_timeout: 5000}}}')
    conf = to_config(ZenohOptions(config_file=str(site)))
    assert _get(conf, "transport/unicast/open_timeout") == 5000  # the site's choice stays
    assert _get(conf, "transport/unicast/accept_timeout") == 60_000


def test_to_config_rejects_bad_extra_keys() -> None:
    with pytest.raises(zenoh.ZError):
        to_config(ZenohOptions(extra={"scouting/gossipx": {}}))


def test_free_tcp_endpoint_is_bindable() -> None:
    import socket

    ep = free_tcp_endpoint()
    proto, addr = ep.split("/", 1)
    host, port = addr.rsplit(":", 1)
    assert proto == "tcp" and host == "127.0.0.1"
    with socket.socket() as sock:
        sock.bind((host, int(port)))


def test_sequence_tracker_counts_gaps_not_reordering() -> None:
    tr = SequenceTracker()
    assert tr.observe("a", 5) == 0  # first message is the baseline
    assert tr.observe("a", 6) == 0
    assert tr.observe("a", 9) == 2
    assert tr.observe("a", 8) == 0  # late/duplicate: stale, not a loss
    assert tr.observe("b", 0) == 0
    assert (tr.received, tr.lost, tr.stale) == (5, 2, 1)
    assert tr.loss_ratio() == pytest.approx(2 / 7)


def test_sequence_tracker_heartbeat_reveals_tail_loss() -> None:
    tr = SequenceTracker()
    for seq in range(3):
        tr.observe("a", seq)
    assert tr.observe_heartbeat("a", 2) == 0  # nothing missing
    assert tr.observe_heartbeat("a", 5) == 3  # 3, 4, 5 never arrived
    assert tr.observe("a", 6) == 0  # no double counting afterwards
    assert tr.observe_heartbeat("b", 9) == 0  # no baseline yet: heartbeat becomes it
    assert tr.observe("b", 11) == 1
    assert tr.lost == 4


def test_covering_key_expr() -> None:
    assert _covering_key_expr(["s/alive/a", "s/alive/b"]) == "s/alive/**"
    assert _covering_key_expr(["s/alive/a"]) == "s/alive/a/**"
    assert _covering_key_expr(["x/a", "y/b"]) == "**"
    assert _covering_key_expr(["s/*/a", "s/*/b"]) == "s/**"


# --------------------------------------------------------------------------- process helpers


class Child:
    """A helper-script subprocess whose JSON stdout lines are queued for waiting on."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(HELPER), *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=env,
        )
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.events.put(json.loads(line))

    def expect(self, event: str, timeout: float = EVENT_TIMEOUT) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                ev = self.events.get(timeout=max(remaining, 0.0))
            except queue.Empty:
                self.kill()  # so that its stderr can be read in full
                raise AssertionError(f"no {event!r} within {timeout}s; stderr:\n{self.stderr()}") from None
            if ev["event"] == "error":
                raise AssertionError(f"child reported {ev}")
            if ev["event"] == event:
                return ev

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()

    def wait(self, timeout: float = EVENT_TIMEOUT) -> int:
        return self.proc.wait(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(5)


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Any]:
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "xdg")}
    env.pop("ZENOH_CONFIG", None)
    children: list[Child] = []

    def _spawn(*args: str) -> Child:
        child = Child(list(args), env)
        children.append(child)
        return child

    yield _spawn
    for child in children:
        child.kill()


def _prefix() -> str:
    return f"test/{uuid.uuid4().hex[:8]}"


def _run_exchange(spawn: Any, roles: dict[str, list[str]], n: int) -> dict[str, dict[str, Any]]:
    """Run one ``exchange`` child per role; the first role is started first (the seed)."""
    prefix, names = _prefix(), list(roles)
    common = ["--prefix", prefix, "-n", str(n), "--peers", *names]
    children: dict[str, Child] = {}
    for i, (name, zargs) in enumerate(roles.items()):
        children[name] = spawn("exchange", "--name", name, *zargs, *common)
        if i == 0:
            # Start the rest only once the seed listens: a failed first connect backs off.
            children[name].expect("open")
    results = {}
    for name, child in children.items():
        results[name] = {ev: child.expect(ev) for ev in ("mesh", "received", "closed")}
        assert child.wait() == 0, child.stderr()
    return results


# --------------------------------------------------------------------------- integration


@pytest.mark.integration
def test_peer_mesh_full_delivery_via_one_seed(spawn: Any) -> None:
    n = 200
    a, b, c = (free_tcp_endpoint() for _ in range(3))
    t0 = time.monotonic()
    results = _run_exchange(spawn, {
        "a": ["-l", a],
        "b": ["-l", b, "-e", a],
        "c": ["-l", c, "-e", a],
    }, n)
    zids = {name: res["mesh"]["zid"] for name, res in results.items()}
    for name, res in results.items():
        # Gossip turned "everyone knows the seed" into a full mesh of direct sessions;
        # peer-to-peer routing needs that, as peers do not forward for each other.
        assert res["mesh"]["peers"] == sorted(z for o, z in zids.items() if o != name)
        got = res["received"]
        assert got["ok"], got
        assert got["counts"] == {o: n for o in results if o != name}
        assert got["lost"] == 0 and got["stale"] == 0
    waits = ", ".join(f"{k}={r['mesh']['wait_s']:.2f}s" for k, r in results.items())
    print(f"3-peer mesh exchange took {time.monotonic() - t0:.2f}s (liveliness waits: {waits})")


@pytest.mark.integration
def test_router_with_two_clients(spawn: Any) -> None:
    n = 200
    ep = free_tcp_endpoint()
    with open_session(ZenohOptions(mode="router", listen=[ep])) as router:
        router_zid = str(router.zid())
        prefix, names = _prefix(), ["c1", "c2"]
        common = ["--prefix", prefix, "-n", str(n), "--peers", *names]
        clients = [spawn("exchange", "--name", nm, "-m", "client", "-e", ep, *common) for nm in names]
        for nm, child in zip(names, clients, strict=True):
            mesh = child.expect("mesh")
            # Clients talk to the router only; it forwards between them.
            assert mesh["routers"] == [router_zid] and mesh["peers"] == []
            res = child.expect("received")
            assert res["ok"] and res["counts"] == {o: n for o in names if o != nm} and res["lost"] == 0
        for child in clients:
            child.expect("closed")
            assert child.wait() == 0, child.stderr()


@pytest.mark.realtime
@pytest.mark.integration
def test_liveliness_delete_seen_quickly_after_sigkill(spawn: Any) -> None:
    ep = free_tcp_endpoint()
    key = f"{_prefix()}/alive/victim"
    deleted = threading.Event()
    deleted_at: list[float] = []

    def on_change(k: str, alive: bool) -> None:
        if k == key and not alive:
            deleted_at.append(time.monotonic())
            deleted.set()

    with open_session(ZenohOptions(listen=[ep])) as session:
        watcher = LivelinessWatcher(session, key.rsplit("/", 1)[0] + "/*", on_change=on_change)
        victim = spawn("token", "--key", key, "-e", ep)
        victim.expect("token")
        watcher.wait_alive([key], timeout=EVENT_TIMEOUT)
        assert key in query_alive(session, key, timeout=2.0)

        killed_at = time.monotonic()
        os.kill(victim.proc.pid, signal.SIGKILL)
        assert deleted.wait(5.0), "token DELETE never observed"
        latency = deleted_at[0] - killed_at
        print(f"liveliness DELETE observed {latency * 1000:.1f} ms after SIGKILL")
        assert latency < 1.0
        assert key not in watcher.alive()
        watcher.wait_gone([key], timeout=0.1)
        watcher.close()


@pytest.mark.integration
def test_liveliness_delete_on_graceful_exit(spawn: Any) -> None:
    ep = free_tcp_endpoint()
    key = f"{_prefix()}/alive/polite"
    with open_session(ZenohOptions(listen=[ep])) as session, LivelinessWatcher(session, key) as watcher:
        child = spawn("token", "--key", key, "-e", ep)
        child.expect("token")
        watcher.wait_alive([key], timeout=EVENT_TIMEOUT)
        assert child.proc.stdin is not None
        child.proc.stdin.close()  # the role's cue to close its session and exit
        assert child.wait() == 0
        watcher.wait_gone([key], timeout=2.0)


# --------------------------------------------------------------------------- in-process


@pytest.fixture
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    ep = free_tcp_endpoint()
    with open_session(ZenohOptions(listen=[ep])) as a, open_session(ZenohOptions(connect=[ep])) as b:
        yield a, b


@pytest.mark.integration
def test_declare_publisher_qos_reaches_subscriber(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    key = f"{_prefix()}/qos"
    got: queue.Queue[zenoh.Sample] = queue.Queue()
    sub = b.declare_subscriber(key, got.put)
    # b's token is declared after its subscriber: once a sees it, a knows the subscriber.
    token = declare_token(b, f"{key}/ready")
    wait_alive(a, [f"{key}/ready"], timeout=EVENT_TIMEOUT)
    pub = declare_publisher(a, key, congestion="drop", express=True, priority="interactive_high",
                            reliability="best_effort")
    assert pub.congestion_control == zenoh.CongestionControl.DROP
    assert pub.priority == zenoh.Priority.INTERACTIVE_HIGH
    pub.put(b"hello")
    sample = got.get(timeout=EVENT_TIMEOUT)
    assert sample.payload.to_bytes() == b"hello"
    assert sample.express is True
    assert sample.priority == zenoh.Priority.INTERACTIVE_HIGH
    assert sample.congestion_control == zenoh.CongestionControl.DROP
    for entity in (pub, token, sub):
        entity.undeclare()


@pytest.mark.integration
def test_wait_alive_times_out_and_wait_seen_is_sticky(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    prefix = _prefix()
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="missing"):
        wait_alive(a, [f"{prefix}/missing"], timeout=0.3)
    assert time.monotonic() - t0 < 5.0  # generous: the box may be loaded

    with LivelinessWatcher(a, f"{prefix}/**") as watcher:
        token = declare_token(b, f"{prefix}/blip")
        watcher.wait_alive([f"{prefix}/blip"], timeout=EVENT_TIMEOUT)
        token.undeclare()
        watcher.wait_gone([f"{prefix}/blip"], timeout=EVENT_TIMEOUT)
        # Gone now, but it did arrive: a barrier built on wait_seen must pass.
        watcher.wait_seen([f"{prefix}/blip"], timeout=0.1)
        with pytest.raises(TimeoutError):
            watcher.wait_alive([f"{prefix}/blip"], timeout=0.1)


@pytest.mark.integration
def test_swarm_router_listens_where_its_config_file_says(tmp_path: Path) -> None:
    # a tls/-only router is configured by its file: a default tcp listener on top of it would not even start
    ep = free_tcp_endpoint()
    conf = tmp_path / "router.json5"
    conf.write_text(json.dumps({"mode": "router", "listen": {"endpoints": [ep]},
                                "scouting": {"multicast": {"enabled": False}}}))
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "coordinator.cli", "router", "--zenoh-config", str(conf)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=root)
    try:
        line = proc.stdout.readline()
        assert line.startswith("swarm router: listening on the endpoints of"), line + proc.stderr.read()
        # a client fails at once when nothing listens there: opening is the check
        with open_session(ZenohOptions(mode="client", connect=[ep])) as client:
            assert str(client.zid())
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
