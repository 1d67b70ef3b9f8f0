"""Live fault injection: `swarm fail|heal|partition|rejoin|link|kill`, addressed to a running swarm by run id.

The command finds the run's zenoh endpoint in `runs/<run-id>/run.json` (or takes `-e ENDPOINT`), joins the
run's zenoh network, and queries the coordinator, which validates the fault, broadcasts it to the agents,
records it as an event and acknowledges it. Agents apply link faults at their receiving end and report
the tick they applied them from.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from swarm.wire import SECRET_ENV, Channel, Fault, Keys, parse_secret

__all__ = ["ask_coordinator", "find_run", "parse_duration_s", "parse_edge", "parse_groups", "send_fault"]


def parse_duration_s(text: str) -> float:
    """'5s', '40ms', '1.5' (seconds) → seconds."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(ms|s)?\s*", text)
    if not m:
        raise ValueError(f"{text!r}: a duration like 5s, 40ms or 1.5")
    value = float(m.group(1))
    return value / 1000.0 if m.group(2) == "ms" else value


def parse_edge(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*", text)
    if not m:
        raise ValueError(f"{text!r}: a link like 3-4 (agent 3 sends to agent 4)")
    return int(m.group(1)), int(m.group(2))


def parse_groups(tokens: list[str]) -> tuple[tuple[int, ...], ...]:
    """'0,1,2 / 3,4,5' (as one or several shell words) → ((0, 1, 2), (3, 4, 5))."""
    text = " ".join(tokens)
    groups = []
    for part in text.split("/"):
        ids = [t for t in re.split(r"[,\s]+", part.strip()) if t]
        if not ids or not all(t.isdigit() for t in ids):
            raise ValueError(f"{text!r}: groups like 0,1,2 / 3,4,5")
        groups.append(tuple(int(t) for t in ids))
    if len(groups) < 2:
        raise ValueError(f"{text!r}: a partition needs at least two groups separated by /")
    return tuple(groups)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (OSError, TypeError):
        return False
    return True


def find_run(run: str | None, *, runs_dir: Path = Path("runs")) -> dict:
    """The run.json of the named run, or of the most recent run whose coordinator is still alive."""
    if run:
        path = Path(run) / "run.json" if Path(run).is_dir() else runs_dir / run / "run.json"
        if not path.exists():
            raise LookupError(f"no running swarm {run!r} (no {path})")
        return json.loads(path.read_text())
    candidates = sorted(runs_dir.glob("*/run.json"), key=lambda p: p.stat().st_mtime, reverse=True)
    for path in candidates:
        info = json.loads(path.read_text())
        if _pid_alive(info.get("coordinator_pid", -1)):
            return info
    raise LookupError(f"no running swarm found under {runs_dir}/ (give --run RUN_ID or -e ENDPOINT)")


def send_fault(fault: Fault, *, run: str | None = None, endpoint: str | None = None, run_id: str | None = None,
               timeout_s: float = 5.0, zenoh_config: str | None = None) -> str:
    """Deliver a fault to the coordinator of a running swarm; returns its acknowledgement."""
    from swarm.transport import ZenohBus, ZenohOptions, config_file_path

    secret_hex = os.environ.get(SECRET_ENV)
    from_env = True
    if endpoint is None:
        info = find_run(run)
        endpoint, run_id = info["endpoint"], info["run_id"]
        from_env = "secret" not in info
        secret_hex = info.get("secret", secret_hex)
    if run_id is None:
        raise LookupError("with -e ENDPOINT, also give --run RUN_ID")
    if secret_hex is None:
        raise LookupError(f"the run secret: set ${SECRET_ENV} (runs/<run-id>/run.json, coordinator host)")
    if zenoh_config is not None:
        zenoh_config = str(config_file_path(zenoh_config))
    keys = Keys(run_id)
    key = keys.control("fault")
    secret = parse_secret(secret_hex, source=f"${SECRET_ENV}" if from_env else f"the secret in {run}'s run.json")
    payload = Channel(Fault, secret=secret).encode(fault, key=key)
    try:
        bus = ZenohBus.open(ZenohOptions(mode="client", connect=[endpoint], config_file=zenoh_config))
    except ConnectionError:  # nothing listens there: a run's run.json outlives it
        raise LookupError(f"nothing answers at {endpoint}: run {run_id} has ended, or is not reachable from here") \
            from None
    with bus:
        return ask_coordinator(bus, keys, payload, run_id=run_id, timeout_s=timeout_s)


def ask_coordinator(bus, keys: Keys, payload: bytes, *, run_id: str, timeout_s: float) -> str:
    """A signed Fault to the coordinator's queryable on `bus`, once its token is up; its answer."""
    with bus.watch(keys.alive_all("coordinator")) as watcher:
        watcher.wait_alive([keys.alive("coordinator")], timeout=timeout_s)
    for reply in bus.query(keys.control("fault"), payload, timeout_s=timeout_s):
        if reply.ok is not None:
            return reply.ok.decode()
        return "error: " + reply.err.decode()
    raise TimeoutError(f"the coordinator of run {run_id} did not acknowledge within {timeout_s:g} s")


