"""A run, composed once for both ways of running it: `run_swarm` (`swarm run`: the world and N agents as OS
processes over zenoh) and `run_in_process` (the same nodes as threads on one in-memory bus, in seconds).

The rooms: the plan (coordinator/_plan.py: options checked, children and directory laid out), the supervisor over
a launcher (_supervisor.py, _launch.py: start, readiness, restarts, stop, exit codes), the fault desk
(_fault_desk.py: the `control/fault` queryable), the collector (_collector.py: the run's ticks and events), the
recorder (recording/: recording.rrd) and the report (_run_report.py: trajectory.npz, summary.json, exit code).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from coordinator._collector import Collector
from coordinator._fault_desk import FaultDesk
from coordinator._launch import Launcher, ProcessLauncher, ThreadLauncher
from coordinator._plan import RecordingOptions, RunPlan, TopologyOptions, check_viewer_url, make_run_id, plan_run
from coordinator._run_report import RunResult, counted_line, failed_children, finish_run, recording_failed
from coordinator._status import Status
from coordinator._supervisor import Interrupt, Supervisor
from swarm.node import Node
from swarm.scenario import Scenario
from swarm.wire import SECRET_ENV

__all__ = ["RunResult", "check_viewer_url", "counted_line", "failed_children", "make_run_id", "run_in_process",
           "run_plan", "run_swarm"]


def run_swarm(sc: Scenario, *, clock: str | None = None, out_dir: Path | None = None, run_id: str | None = None,
              topology: TopologyOptions = TopologyOptions(), recording: RecordingOptions = RecordingOptions(),
              show_status: bool = True, extra_env: dict | None = None) -> RunResult:
    """`swarm run`: spawn the world and the agents (unless `topology.external`), start them together, watch them,
    stop them cleanly, and write runs/<run-id>/ (or `out_dir`). ValueError (one line) for bad options, before
    anything is written or started."""
    plan = plan_run(sc, clock=clock, run_id=run_id, out_dir=out_dir, topology=topology, recording=recording,
                    extra_env=extra_env)
    return run_plan(plan, ProcessLauncher(), status=Status(enabled=show_status), signals=True)


def run_in_process(sc: Scenario, *, clock: str | None = None, agents_per_process: int | Sequence[int] = 1,
                   run_id: str | None = None, out_dir: Path | None = None, recording: RecordingOptions | None = None,
                   launcher: ThreadLauncher | None = None, secret_hex: str | None = None,
                   quiet: bool = False) -> RunResult:
    """The run `swarm run` makes, world + agents + coordinator in this process on one MemoryNetwork, through the same
    plan, supervisor, fault desk, collector and report; returns the same RunResult, with its trajectory.

    `agents_per_process`: M agents per hosted block, or a sequence of block sizes summing to N (a size of 1 is a
    single agent), to mix blocks and single agents. `out_dir`: where trajectory.npz and summary.json go (default:
    nothing is written). `recording`: off unless asked for (it needs `out_dir`). `launcher`: give a
    ThreadLauncher to reach the run from outside (its `network`, `kill(name)`). `secret_hex`: the run secret (default
    $LIESWARM_SECRET, or a new one). `quiet`: no event or report lines. No zenoh is imported."""
    environ = {SECRET_ENV: secret_hex} if secret_hex is not None else None
    per_process = agents_per_process if isinstance(agents_per_process, int) else tuple(agents_per_process)
    plan = plan_run(sc, clock=clock, run_id=run_id, out_dir=out_dir, network="memory",
                    topology=TopologyOptions(agents_per_process=per_process),
                    recording=recording or RecordingOptions(record=False), environ=environ)
    say: Callable[[str], None] = (lambda _text: None) if quiet else print
    return run_plan(plan, launcher or ThreadLauncher(), status=Status(enabled=False, quiet=quiet), signals=False,
                    say=say)


def run_plan(plan: RunPlan, launcher: Launcher, *, status: Status, signals: bool,
             say: Callable[[str], None] = print) -> RunResult:
    """Run a plan through a launcher. `signals`: SIGINT and SIGTERM stop the run in order (a CLI's main thread)."""
    sc, layout = plan.scenario, plan.layout
    if layout is not None:
        layout.logs.mkdir(parents=True, exist_ok=True)
        layout.scenario.write_text(sc.to_toml())
    t_wall0 = time.monotonic()
    interrupt = Interrupt()
    restore = _catch_signals(interrupt) if signals else (lambda: None)
    node = Node(sc, role="coordinator", index=0, run_id=plan.run_id, bus=launcher.open_bus(plan), secret=plan.secret)
    collector = Collector(node, sc, echo=status.echo, realtime=plan.clock == "realtime",
                          spill_dir=layout.root if layout is not None else None)
    node.on_liveliness = collector.on_liveliness  # type: ignore[method-assign]
    node.on_agents = collector.on_agents  # type: ignore[method-assign]
    recorder = None
    if plan.recording.record:  # its own subscribers on this bus, from before any child starts
        recorder, why = _attach_recorder(plan, node, collector, status)
        if recorder is None:
            collector.close()
            node.close()
            launcher.close()
            restore()
            return recording_failed(plan, why, say=say)
    failure = ""
    try:
        with FaultDesk(node, collector, launcher, hosted_by=plan.hosted_by), \
                Supervisor(plan, launcher, node=node, collector=collector, status=status, interrupt=interrupt) as sup:
            try:
                node.announce(peers=[], timeout_s=1.0)
                _write_run_json(plan)
                sup.spawn()
                sup.wait_ready()
                sup.start()
                failure = sup.supervise()
            except KeyboardInterrupt:
                failure = "interrupted"
            except RuntimeError as exc:
                failure = str(exc)
        failure = failure or sup.stop_failure
    finally:
        if recorder is not None:  # recording: stop listening while the bus is still open
            recorder.stop()
        collector.close()
        node.close()
        launcher.close()
    result = finish_run(plan, collector, node, codes=sup.codes, failure=failure, wall_s=time.monotonic() - t_wall0,
                        recorder=recorder, say=say)
    restore()  # only now: a SIGTERM while summary.json was being written would have cut it short
    return result


def _catch_signals(interrupt: Interrupt) -> Callable[[], None]:
    """SIGINT and SIGTERM set `interrupt` (the run then stops its children in order); returns the undo."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda _signum, _frame: interrupt.set())

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore


def _attach_recorder(plan: RunPlan, node: Node, collector: Collector, status: Status):
    """(the recorder, "") or (None, why it could not start)."""
    # The live recording has no footer (see Recorder), and Rerun's logger — set up from RUST_LOG when rerun is
    # first imported — would warn about that on every run. Only that line is silenced, and only by default.
    quiet = "RUST_LOG" not in os.environ and "rerun" not in sys.modules
    if quiet:
        os.environ["RUST_LOG"] = "warn,re_log_encoding::rrd::file_sink=error"
    try:
        from coordinator.recording import RecordingFailedError, attach_recorder
    finally:
        if quiet:
            del os.environ["RUST_LOG"]
    rec, layout = plan.recording, plan.layout
    assert layout is not None
    try:
        return attach_recorder(node, plan.scenario, layout.recording, run_id=plan.run_id, collector=collector,
                               view=rec.view, ghost=rec.ghost, echo=status.echo, view_url=rec.view_url), ""
    except RecordingFailedError as exc:
        return None, str(exc)


def _write_run_json(plan: RunPlan) -> None:
    """runs/<run-id>/run.json: where `swarm fail` and other hosts find the run (endpoint, run id, secret)."""
    if plan.network != "zenoh" or plan.layout is None:
        return
    run_json = plan.layout.run_json
    run_json.touch(mode=0o600)  # it holds the run secret: readable by this user only
    run_json.write_text(json.dumps({"run_id": plan.run_id, "endpoint": plan.seed_endpoint,
                                    "topology": plan.topology.zenoh_topology, "coordinator_pid": os.getpid(),
                                    "secret": plan.secret_hex}))
