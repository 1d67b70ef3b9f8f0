"""The `swarm` command line.

Subcommands import their process shells lazily: `swarm reference` runs on the pure numpy core (the parser
itself only borrows zenoh's flag definitions).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

__all__ = ["main"]


def _progress_bar(label: str):
    if not sys.stderr.isatty():
        return None

    def show(done: int, total: int) -> None:
        width = 30
        filled = int(width * done / max(total, 1))
        sys.stderr.write(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from swarm.scenario import builtin_scenarios, load_scenario

    rows = []
    for name in builtin_scenarios():
        sc = load_scenario(name)
        rows.append((name, sc.group, sc.law, str(sc.n_agents), sc.graph.kind, sc.description))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:5], widths, strict=True)) + "  " + r[5])
    return 0


def _cmd_reference(args: argparse.Namespace) -> int:
    from agent import NonFiniteStateError
    from sim_world import run_reference
    from swarm.report import convergence_report
    from swarm.scenario import load_scenario

    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("runs") / f"reference-{sc.name}"
    try:
        traj = run_reference(sc, progress=_progress_bar(f"reference {sc.name}"))
    except NonFiniteStateError as exc:
        print(f"swarm reference: FAILED: {exc}", file=sys.stderr)
        return 3
    path = traj.save(out / "trajectory.npz")
    if args.trajectory_only:  # the ghost of a live recording: its poses are all it reads
        print(f"wrote {path}")
        return 0
    report = convergence_report(sc, traj)
    print(report.text)
    from topology import survivor_connectivity

    uc = survivor_connectivity(traj)
    print(f"delivered graph: {uc['verdict']}")
    from topology import build_schedule, gain_warnings

    warnings = gain_warnings(sc, build_schedule(sc))
    for text in warnings:
        print(f"WARNING: {text}")
    summary = {"scenario": sc.name, "source": "reference", "convergence": report.to_dict(),
               "uniform_connectivity": uc, "warnings": warnings}
    if args.rrd is not None:  # recording: the same per-tick logging as a live run's recorder
        from coordinator.recording import log_trajectory

        rrd = Path(args.rrd) if args.rrd else out / "recording.rrd"
        log_trajectory(traj, sc, rrd, source="reference", run_id=f"reference-{sc.name}",
                       verdict=f"{report.text.splitlines()[-1]}; delivered graph: {uc['verdict']}")
        summary["recording"] = str(rrd)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {path} and {out / 'summary.json'}" + (f" and {summary['recording']}" if args.rrd is not None else ""))
    return 0 if report.coordinated else 1


def _positive_seconds(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return x


def _cmd_topology_check(args: argparse.Namespace) -> int:
    import json

    from swarm.scenario import load_scenario
    from swarm.ticks import steps
    from topology import check_connectivity, format_check, pose_dependent_note, schedule_edges

    sc = load_scenario(args.scenario)
    if args.horizon is not None and steps(args.horizon, sc.dt_s) < 1:
        print(f"swarm topology check: --horizon {args.horizon:g} is shorter than one step ({sc.dt_s:g} s)",
              file=sys.stderr)
        return 2
    edges = schedule_edges(sc, horizon_s=args.horizon)
    check = check_connectivity(edges, dt_s=sc.dt_s, deltas_s=args.delta, contiguous=args.contiguous)
    note = pose_dependent_note(sc)
    if args.json:
        extra = {} if note is None else {"upper_bound_only": True, "note": note}
        print(json.dumps({"scenario": sc.name, "graph": sc.graph.kind, **extra, **check.to_dict()}, indent=2))
    else:
        print(f"topology check: {sc.name} ({sc.graph.kind} graph)")
        if note is not None:
            print(f"note: {note}\n")
        print(format_check(check))
        verdict = 'uniformly connected' if check.uniformly_connected else 'NOT uniformly connected'
        if note is not None and sc.graph.kind == "range":  # the last line is the verdict people read: it must not
            # pass for the range graph's
            print(f"upper bound only ({sc.graph.kind} graph): with every pair in range the schedule is {verdict}; "
                  "the range graph itself depends on the poses and is checked on the delivered graph after the run")
        elif note is not None:
            print(f"upper bound only (relative sensing): with every link sensed the schedule is {verdict}; the "
                  "sensed links depend on the poses and are checked on the delivered graph after the run")
    return 0 if check.uniformly_connected else 1


def _child_signals(node, command: str) -> None:
    """SIGTERM/SIGINT stop a world or agent cleanly: counters reported, session closed, exit 0. Stopped before the
    run started, it says in its log how far its start-up got (what it was still waiting for)."""
    import signal
    import threading

    def stop(_signum, _frame):
        if not node.started.is_set():  # os.write: a print here could re-enter one the main thread is in
            os.write(2, f"swarm {command}: stopped before the run started, {node.startup_text()}\n".encode())
        # node.stop() takes locks a zenoh thread may hold: call it from a thread, not the handler itself.
        threading.Thread(target=node.stop, daemon=True).start()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def _serve(node, *, command: str, input_errors: tuple[type[Exception], ...] = ()) -> int:
    """Run one child node to its end: 3 if it stalled (a lockstep timeout) or an agent's state became non-finite,
    2 for bad input found while running."""
    with node:
        _child_signals(node, command)
        try:
            node.run()
        except input_errors as exc:
            print(f"swarm {command}: {exc}", file=sys.stderr)
            return 2
        except TimeoutError as exc:  # start-up: a peer or an in-neighbour's block never came
            print(f"swarm {command}: not ready: {exc}", file=sys.stderr)
            return 3
        return 3 if node.counters["stalls"] or node.counters["non-finite states"] else 0


def _node_of(args: argparse.Namespace, make):
    """`make(bus)` on a zenoh bus opened from the command's flags; the bus is closed again if `make` fails."""
    from swarm.transport import ZenohBus, ZenohOptions

    bus = ZenohBus.open(ZenohOptions.from_cli_args(args))
    try:
        return make(bus)
    except BaseException:
        bus.close()
        raise


def _cmd_world(args: argparse.Namespace) -> int:
    from sim_world import WorldProcess
    from swarm.scenario import load_scenario

    sc = load_scenario(args.scenario)
    try:
        world = _node_of(args, lambda bus: WorldProcess(
            sc, run_id=args.run_id, bus=bus, clock=args.clock or sc.runtime.clock,
            checkpoint=Path(args.checkpoint) if args.checkpoint else None, resume=args.resume))
    except ValueError as exc:
        print(f"swarm world: {exc}", file=sys.stderr)
        return 2
    return _serve(world, command="world")


def _cmd_agent(args: argparse.Namespace) -> int:
    from agent import AgentNode
    from swarm.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.ids is not None:
        return _cmd_hosted(args, sc)
    if args.id is None:
        print("swarm agent: give --id K (one agent) or --ids LO-HI (a block of agents in this process)",
              file=sys.stderr)
        return 2
    if not 0 <= args.id < sc.n_agents:
        print(f"swarm agent: --id {args.id}: the scenario has agents 0..{sc.n_agents - 1}", file=sys.stderr)
        return 2
    try:
        agent = _node_of(args, lambda bus: AgentNode(sc, ids=range(args.id, args.id + 1), run_id=args.run_id,
                                                     bus=bus, clock=args.clock or sc.runtime.clock, single=True,
                                                     rejoin=args.rejoin))
    except ValueError as exc:  # as the world's and a host's: e.g. a --zenoh-config file that is not there
        print(f"swarm agent: {exc}", file=sys.stderr)
        return 2
    # a rejoining agent learns only while running whether the run can take it back
    return _serve(agent, command="agent", input_errors=(ValueError,))


def _cmd_hosted(args: argparse.Namespace, sc) -> int:
    from agent import AgentNode, parse_ids

    try:
        ids = parse_ids(args.ids, sc.n_agents)
        if args.rejoin:
            raise ValueError("--rejoin: a hosted block cannot rejoin; restart its agents one by one with --id")
        host = _node_of(args, lambda bus: AgentNode(sc, ids=ids, run_id=args.run_id, bus=bus,
                                                    clock=args.clock or sc.runtime.clock))
    except ValueError as exc:
        print(f"swarm agent: {exc}", file=sys.stderr)
        return 2
    return _serve(host, command="agent")


def _cmd_run(args: argparse.Namespace) -> int:
    from coordinator._plan import RecordingOptions, TopologyOptions
    from coordinator._run import run_swarm
    from swarm.scenario import load_scenario

    sc = load_scenario(args.scenario)
    topology = TopologyOptions(zenoh_topology=args.zenoh_topology, listen=args.listen,
                               connect=tuple(args.connect or ()), zenoh_config=args.zenoh_config,
                               multicast_scouting=args.multicast_scouting, external=args.external,
                               agents_per_process=args.agents_per_process)
    recording = RecordingOptions(record=not args.no_record, view=args.view, view_url=args.view_url,
                                 ghost=not args.no_ghost)
    try:
        result = run_swarm(sc, clock=args.clock, out_dir=Path(args.out) if args.out else None, run_id=args.run_id,
                           topology=topology, recording=recording)
    except ValueError as exc:
        print(f"swarm run: {exc}", file=sys.stderr)
        return 2
    return result.exit_code


# -- recordings: swarm check, swarm view (coordinator/recording/) -------------------------------------------
def _cmd_check(args: argparse.Namespace) -> int:
    from coordinator.recording import check_recording

    return check_recording(_recording_path(args.recording), as_json=args.json)


def _recording_path(text: str) -> Path:
    """A .rrd file, a run directory holding recording.rrd, or a run id under runs/."""
    p = Path(text)
    if p.is_dir():
        return p / "recording.rrd"
    if p.exists() or p.suffix == ".rrd":
        return p
    return Path("runs") / text / "recording.rrd"


def _cmd_view(args: argparse.Namespace) -> int:
    import subprocess

    from coordinator._display import has_display
    from coordinator.recording import RecordingError, check_rerun_version, render_png, rerun_executable

    path = _recording_path(args.run)
    if not path.is_file():
        print(f"swarm view: no recording at {path}", file=sys.stderr)
        return 2
    try:
        check_rerun_version(path)  # not an .rrd at all, or one another Rerun series wrote
    except RecordingError as exc:
        print(f"swarm view: {exc}", file=sys.stderr)
        return 2
    if args.screenshot:
        try:
            print(f"wrote {render_png(path, args.screenshot, time_s=args.at)}")
        except RuntimeError as exc:
            print(f"swarm view: cannot render headless ({exc}); it needs a Vulkan driver, e.g. "
                  "apt-get install mesa-vulkan-drivers libvulkan1", file=sys.stderr)
            return 2
        return 0
    exe = rerun_executable()
    if exe is None:
        print("swarm view: the `rerun` viewer is not installed (it comes with rerun-sdk)", file=sys.stderr)
        return 2
    if not has_display():
        print(f"swarm view: no display (DISPLAY / WAYLAND_DISPLAY unset). Open {path} on a machine with one "
              f"(`rerun {path}`), or render it headless: swarm view {args.run} --screenshot out.png", file=sys.stderr)
        return 2
    return subprocess.call([exe, str(path)])
# -- end recordings


def _cmd_fault(args: argparse.Namespace) -> int:
    from coordinator._faults import parse_duration_s, parse_edge, parse_groups, send_fault
    from swarm.wire import SCHEMA_VERSION, Fault

    try:
        edge = parse_edge(args.edge) if getattr(args, "edge", None) else None
        for_s = parse_duration_s(args.for_) if getattr(args, "for_", None) else None
        kw: dict = {}
        if args.command == "partition":
            kw["groups"] = parse_groups(args.groups)
        if args.command == "kill":
            kw["agent"] = args.agent
        if args.command == "link":
            kw |= {"loss": args.loss, "delay_ms": None if args.delay is None else 1e3 * parse_duration_s(args.delay),
                   "jitter_ms": None if args.jitter is None else 1e3 * parse_duration_s(args.jitter)}
    except ValueError as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 2
    fault = Fault(v=SCHEMA_VERSION, action=args.command, edge=edge, for_s=for_s, **kw)
    try:
        ack = send_fault(fault, run=args.run, endpoint=args.connect, run_id=args.run, zenoh_config=args.zenoh_config)
    except ValueError as exc:  # bad input: like a bad edge above
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 2
    except (LookupError, TimeoutError) as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 3
    print(ack)
    return 0 if ack.startswith("ok") else 2


def _cmd_router(args: argparse.Namespace) -> int:
    """A zenoh router for multi-host runs and compose: the rendezvous every client connects to."""
    import signal

    # SIGTERM/SIGINT blocked before zenoh starts its threads (they inherit the mask) and taken by `sigwait`: a
    # handler waiting on an Event would run only once the main thread woke, and the kernel may hand a
    # process-wide signal to one of zenoh's threads instead, leaving the main thread asleep.
    stop_signals = {signal.SIGTERM, signal.SIGINT}
    signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)

    from swarm.transport import ZenohOptions, open_session

    opts = ZenohOptions.from_cli_args(args)
    listen = list(opts.listen)
    if not listen:
        # no -l: the config file's listen endpoints (a tls/ router), else zenoh's router port on every interface
        listen = [] if opts.config_file and _file_listens(opts.config_file) else ["tcp/0.0.0.0:7447"]
    opts = ZenohOptions(mode="router", connect=opts.connect, listen=listen,
                        multicast_scouting=opts.multicast_scouting, config_file=opts.config_file)
    with open_session(opts):
        where = ", ".join(listen) if listen else f"the endpoints of {opts.config_file}"
        print(f"swarm router: listening on {where}", flush=True)
        signal.sigwait(stop_signals)
    return 0


def _file_listens(path: str) -> bool:
    import zenoh

    endpoints = zenoh.Config.from_file(path).get_json("listen/endpoints")
    return endpoints != zenoh.Config().get_json("listen/endpoints")  # zenoh's own default: the file set none


DEFAULT_SCENARIO = "se2-steering-switch"


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm", description="lieswarm: coordinated motion on Lie groups")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("reference", help="run the in-process reference swarm and write trajectory.npz")
    s.add_argument("scenario", help="a TOML file or a built-in scenario name (see `swarm scenarios`)")
    s.add_argument("--out", help="output directory (default runs/reference-<name>/)")
    only = s.add_mutually_exclusive_group()
    only.add_argument("--rrd", nargs="?", const="", metavar="PATH",
                      help="also write a Rerun recording (default <out>/recording.rrd)")
    only.add_argument("--trajectory-only", action="store_true",
                      help="write trajectory.npz only: no report, summary.json or recording (exit 0 once written)")
    s.set_defaults(func=_cmd_reference)

    s = sub.add_parser("topology", help="inspect a scenario's communication schedule")
    tsub = s.add_subparsers(dest="topology_command", required=True)
    t = tsub.add_parser("check", help="uniform connectivity of the schedule (docs/math.md#uniform-connectivity): "
                                      "tightest T for each δ",
                        description="Exit 0 if the schedule is uniformly connected over the horizon, 1 if not, "
                                    "2 on a scenario error. A range graph depends on the poses of the run: only "
                                    "its upper bound (every pair in range) is checked, and exit 0 certifies "
                                    "nothing about it.")
    t.add_argument("scenario", help="a TOML file or a built-in scenario name")
    t.add_argument("--horizon", type=_positive_seconds, metavar="S",
                   help="seconds of schedule to check (default: the scenario's duration_s)")
    t.add_argument("--delta", type=_positive_seconds, nargs="+", action="extend", metavar="S",
                   help="δ values to test, in seconds (default: dt, 0.1, 0.5, 1 and the schedule's dwell)")
    t.add_argument("--contiguous", action="store_true", help="δ must be one unbroken stretch, not a total")
    t.add_argument("--json", action="store_true", help="print the result as JSON")
    t.set_defaults(func=_cmd_topology_check)

    from swarm.transport import ZenohOptions

    s = sub.add_parser("run", help="run the distributed swarm: world + N agent processes over zenoh")
    s.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                   help=f"a TOML file or a built-in name (default {DEFAULT_SCENARIO})")
    s.add_argument("--clock", choices=["lockstep", "realtime"], help="default: the scenario's runtime.clock")
    s.add_argument("--out", help="run directory (default runs/<run-id>/)")
    s.add_argument("--run-id", help="default: <scenario>-<date>-<time>-<random>")
    s.add_argument("--zenoh-topology", choices=["peer", "router"], default="peer",
                   help="peer: meshed peers (default); router: the coordinator hosts a router, children are clients")
    s.add_argument("-l", "--listen", metavar="ENDPOINT",
                   help="the coordinator's zenoh endpoint that children (and remote agents) connect to "
                        "(default: a free tcp port on 127.0.0.1); the zenoh mode of each process follows "
                        "--zenoh-topology")
    s.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                   help="join an existing zenoh network as well (another run, a site router); repeatable")
    s.add_argument("--external", action="store_true",
                   help="do not spawn: coordinate a world and N agents started elsewhere (other hosts, compose); "
                        "they must share $LIESWARM_SECRET and the run id")
    s.add_argument("--agents-per-process", type=int, default=1, metavar="M",
                   help="host M agents in each agent process (`swarm agent --ids`; default 1: one process each)")
    s.add_argument("--zenoh-config", metavar="FILE",
                   help="a zenoh JSON5 config file (TLS certificates, access control) under the coordinator's and "
                        "every child's own flags; passed on to each child")
    scouting = s.add_mutually_exclusive_group()
    scouting.add_argument("--no-multicast-scouting", dest="multicast_scouting", action="store_false",
                          help="no UDP multicast discovery, for this process and every child (default)")
    scouting.add_argument("--multicast-scouting", dest="multicast_scouting", action="store_true",
                          help="UDP multicast discovery for this process and every child (LAN deployments)")
    s.set_defaults(multicast_scouting=False)
    s.add_argument("--view", action="store_true", help="open the Rerun viewer on the live run (it is recorded anyway)")
    s.add_argument("--view-url", metavar="URL",
                   help="stream the live run to a Rerun viewer or gRPC server already listening there instead, e.g. "
                        "rerun+http://127.0.0.1:9876/proxy (`rerun --serve-grpc` on a host without a display)")
    s.add_argument("--no-ghost", action="store_true",
                   help="do not draw the reference run of the same scenario as a faint ghost")
    s.add_argument("--no-record", action="store_true",
                   help="run without a recording.rrd (by default every run records, and a recording that cannot "
                        "be written fails the run with exit 4)")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("check", help="verify coordination and uniform connectivity from a recording alone",
                       description="Exit 0 if the recorded run coordinated and its delivered graph was uniformly "
                                   "connected, 1 if not, 2 if the file is unreadable or not a lieswarm recording.")
    s.add_argument("recording", metavar="RRD", help="a recording.rrd, a run directory or a run id under runs/")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=_cmd_check)

    s = sub.add_parser("view", help="open a run's recording in the Rerun viewer")
    s.add_argument("run", metavar="RUN", help="a run id under runs/, a run directory or a .rrd file")
    s.add_argument("--screenshot", metavar="PNG", help="render it headless to this PNG instead (no display needed)")
    s.add_argument("--at", type=float, metavar="S", help="with --screenshot: the sim time to show (default: the end)")
    s.set_defaults(func=_cmd_view)

    faults = {
        "fail": "take a link down: swarm fail J-K [--for 5s]",
        "heal": "bring a failed link back (all of them without J-K)",
        "partition": "cut the swarm into groups: swarm partition 0,1,2 / 3,4,5 [--for 5s]",
        "rejoin": "undo a partition",
        "link": "change a link's impairments: swarm link J-K --loss 0.3 --delay 40ms --jitter 10ms",
        "kill": "SIGKILL an agent process: swarm kill K",
    }
    for name, text in faults.items():
        s = sub.add_parser(name, help=text, description=text)
        if name in ("fail", "link"):
            s.add_argument("edge", metavar="J-K")
        if name == "heal":
            s.add_argument("edge", metavar="J-K", nargs="?")
        if name == "partition":
            s.add_argument("groups", nargs="+", metavar="GROUPS")
        if name == "kill":
            s.add_argument("agent", type=int, metavar="K")
        if name in ("fail", "partition"):
            s.add_argument("--for", dest="for_", metavar="DURATION", help="heal automatically after, e.g. 5s")
        if name == "link":
            s.add_argument("--loss", type=float)
            s.add_argument("--delay", metavar="DURATION")
            s.add_argument("--jitter", metavar="DURATION")
        s.add_argument("--run", help="run id (default: the most recent running swarm under runs/)")
        s.add_argument("-e", "--connect", metavar="ENDPOINT", help="the run's zenoh endpoint (with --run)")
        s.add_argument("--zenoh-config", metavar="FILE",
                       help="a zenoh JSON5 config file to join the run with (e.g. the CA of a tls/ run)")
        s.set_defaults(func=_cmd_fault)

    s = sub.add_parser("router", help="a zenoh router for multi-host runs (default listen tcp/0.0.0.0:7447)")
    ZenohOptions.add_cli_args(s)
    s.set_defaults(func=_cmd_router)

    for name, func, text in (("world", _cmd_world, "the world process (spawned by `swarm run`)"),
                             ("agent", _cmd_agent, "one agent process (spawned by `swarm run`)")):
        s = sub.add_parser(name, help=text)
        s.add_argument("scenario")
        if name == "agent":
            who = s.add_mutually_exclusive_group(required=True)
            who.add_argument("--id", type=int, help="agent index, 0..N-1")
            who.add_argument("--ids", metavar="LO-HI",
                             help="host agents LO..HI (inclusive) in this one process, batched per tick")
            s.add_argument("--rejoin", action="store_true",
                           help="join a run under way (realtime): no start signal; aux re-initialised "
                                "(docs/reliability.md)")
        else:
            s.add_argument("--checkpoint", metavar="PATH", help="write the world's state here a few times a second")
            s.add_argument("--resume", action="store_true", help="resume a realtime run from --checkpoint")
        s.add_argument("--run-id", required=True)
        s.add_argument("--clock", choices=["lockstep", "realtime"])
        ZenohOptions.add_cli_args(s)
        s.set_defaults(func=func)
    return p


def main(argv: list[str] | None = None) -> int:
    from swarm.scenario import ScenarioError
    from swarm.wire import SecretError

    args = _build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"swarm: scenario error: {exc}", file=sys.stderr)
        return 2
    except SecretError as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:  # a client whose endpoints all refuse: the run cannot be reached
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
