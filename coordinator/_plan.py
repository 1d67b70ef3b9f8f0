"""The run plan: what `swarm run` decides before anything starts.

The options are checked (one-line ValueErrors, in the order a user meets them), the run id and secret chosen, and
the network laid out: the coordinator's zenoh options, each child's command line (scenario file, run id, clock, its
agents, the zenoh flags, `--zenoh-config`, scouting) and environment, and the run directory's paths. Nothing here
opens a bus, starts a process or writes a file; the one thing asked of the machine is a free port for the
coordinator's endpoint, through `endpoint` (swarm.transport.free_tcp_endpoint unless given).

A plan on the `memory` network (coordinator.run_in_process) has the same children without command lines: its nodes
are built in this process on one MemoryNetwork.
"""

from __future__ import annotations

import os
import secrets
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from swarm.scenario import Scenario
from swarm.wire import SECRET_ENV, Keys, new_secret, parse_secret
from topology import build_schedule

__all__ = ["Child", "RecordingOptions", "RunLayout", "RunPlan", "TopologyOptions", "ZenohSpec", "agent_blocks",
           "check_viewer_url", "make_run_id", "plan_run"]

Network = Literal["zenoh", "memory"]


@dataclass(frozen=True, kw_only=True, slots=True)
class TopologyOptions:
    """Where the run's processes are and how they meet (`swarm run`'s zenoh and placement flags)."""

    zenoh_topology: str = "peer"  # peer: meshed peers; router: the coordinator hosts a router, children are clients
    listen: str | None = None  # the coordinator's endpoint (default: a free tcp port on 127.0.0.1)
    connect: tuple[str, ...] = ()  # existing zenoh networks this run joins as well
    zenoh_config: str | Path | None = None  # a zenoh JSON5 file under every process's own flags
    multicast_scouting: bool = False
    external: bool = False  # the world and agents were started elsewhere: spawn nothing
    # M agents per agent process; a sequence of block sizes (summing to N) mixes blocks and single agents
    agents_per_process: int | tuple[int, ...] = 1


@dataclass(frozen=True, kw_only=True, slots=True)
class RecordingOptions:
    """The run's recording.rrd and its viewers."""

    record: bool = True
    view: bool = False
    view_url: str | None = None
    ghost: bool = True


@dataclass(frozen=True, kw_only=True, slots=True)
class ZenohSpec:
    """A process's zenoh options as plain data (swarm.transport.ZenohOptions takes them as they are)."""

    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: bool = False

    def as_kwargs(self) -> dict:
        return {"mode": self.mode, "listen": list(self.listen), "connect": list(self.connect),
                "config_file": self.config_file, "multicast_scouting": self.multicast_scouting}


@dataclass(frozen=True, slots=True)
class Child:
    """One process of the run: the world, a single agent (`agent-K`) or a hosted block (`agents-LO-HI`)."""

    name: str
    role: Literal["world", "agent", "agents"]
    ids: range  # the agents it runs (empty for the world)
    argv: tuple[str, ...] = ()  # its command line (zenoh runs); a resumed world appends --resume
    log: Path | None = None


@dataclass(frozen=True, slots=True)
class RunLayout:
    """runs/<run-id>/ and what goes in it."""

    root: Path

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def scenario(self) -> Path:
        return self.root / "scenario.toml"

    @property
    def run_json(self) -> Path:
        return self.root / "run.json"

    @property
    def checkpoint(self) -> Path:
        return self.root / "world.ckpt.npz"

    @property
    def trajectory(self) -> Path:
        return self.root / "trajectory.npz"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def recording(self) -> Path:
        return self.root / "recording.rrd"


@dataclass(frozen=True, kw_only=True)
class RunPlan:
    scenario: Scenario
    run_id: str
    clock: str
    network: Network
    topology: TopologyOptions
    recording: RecordingOptions
    layout: RunLayout | None  # None: an in-process run that writes nothing
    secret_hex: str
    secret: bytes | None  # None: authentication off (an empty secret, deliberately)
    seed_endpoint: str | None  # where the children (and `swarm fail`) reach the coordinator
    coordinator_zenoh: ZenohSpec | None
    children: tuple[Child, ...]
    env: Mapping[str, str] = field(default_factory=dict)  # the children's environment
    hosted_by: Mapping[int, str] = field(default_factory=dict)  # agent → the process hosting it with others

    @property
    def spawn(self) -> bool:
        return not self.topology.external

    @property
    def network_text(self) -> str:
        """How the run's processes meet, as the start event and summary.json's zenoh_topology say it."""
        return self.topology.zenoh_topology if self.network == "zenoh" else "memory"

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)


def make_run_id(sc: Scenario) -> str:
    return f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"


def check_viewer_url(url: str) -> str:
    """A Rerun gRPC URL (`rerun+http://HOST:PORT/proxy`, `rerun+https://…`, `rerun://…`), or a one-line ValueError.
    Here, not in the recorder: importing rerun before the run sets RUST_LOG would let its file-sink warning out."""
    from urllib.parse import urlparse

    u = urlparse(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.netloc or u.path != "/proxy":
        raise ValueError(f"--view-url {url!r}: a Rerun gRPC URL like rerun+http://127.0.0.1:9876/proxy")
    return url


def agent_blocks(n_agents: int, per_process: int | Sequence[int]) -> list[tuple[range, bool]]:
    """The agent processes: (agents, hosted) in id order. An int M: blocks of M (the last may be shorter), each a
    hosted block unless M = 1. A sequence of sizes (summing to N): a size of 1 is a single agent, more a block."""
    if isinstance(per_process, int):
        if per_process < 1:
            raise ValueError(f"--agents-per-process: at least 1, got {per_process}")
        return [(range(lo, min(n_agents, lo + per_process)), per_process != 1)
                for lo in range(0, n_agents, per_process)]
    sizes = list(per_process)
    if not sizes or any(not isinstance(s, int) or s < 1 for s in sizes) or sum(sizes) != n_agents:
        raise ValueError(f"agents_per_process: block sizes of at least 1 summing to {n_agents}, got {sizes}")
    out, lo = [], 0
    for s in sizes:
        out.append((range(lo, lo + s), s != 1))
        lo += s
    return out


def plan_run(sc: Scenario, *, clock: str | None = None, run_id: str | None = None, out_dir: Path | None = None,
             topology: TopologyOptions = TopologyOptions(), recording: RecordingOptions = RecordingOptions(),
             network: Network = "zenoh", environ: Mapping[str, str] | None = None, extra_env: dict | None = None,
             endpoint: Callable[[], str] | None = None) -> RunPlan:
    """Check the options and lay the run out (module docstring). `environ`: the environment the secret is read from
    and the children inherit (default os.environ). `out_dir`: default runs/<run-id>/ on zenoh, nothing on memory."""
    environ = os.environ if environ is None else environ
    clock = clock or sc.runtime.clock
    blocks, zenoh_config, secret_hex = _check(sc, clock=clock, run_id=run_id, topology=topology,
                                              recording=recording, environ=environ)
    run_id = run_id or make_run_id(sc)
    Keys(run_id)  # a run id no key can carry: said now, not by the first process that tries
    if out_dir is None and network == "zenoh":
        out_dir = Path("runs") / run_id
    layout = RunLayout(Path(out_dir)) if out_dir is not None else None
    if recording.record and layout is None:
        raise ValueError("recording: give the run an out_dir for its recording.rrd (or record=False)")
    common = dict(scenario=sc, run_id=run_id, clock=clock, network=network, topology=topology, recording=recording,
                  layout=layout, secret_hex=secret_hex, secret=parse_secret(secret_hex, source=f"${SECRET_ENV}"),
                  hosted_by=_hosted_by(blocks))
    if network == "memory":
        children = [Child("world", "world", range(0))]
        children += [Child(_agent_name(ids, hosted), "agents" if hosted else "agent", ids) for ids, hosted in blocks]
        return RunPlan(**common, seed_endpoint=None, coordinator_zenoh=None, children=tuple(children))
    assert layout is not None
    join = list(topology.connect)  # an existing zenoh network this run joins (other runs, a site router)
    seed = topology.listen or (join[0] if topology.external else (endpoint or _free_endpoint)())
    own, child_z = _zenoh_layout(topology, seed=seed, join=join, config_file=zenoh_config)
    base = (sys.executable, "-m", "coordinator.cli")
    args = (str(layout.scenario), "--run-id", run_id, "--clock", clock, *child_z)
    children = [Child("world", "world", range(0), (*base, "world", *args, "--checkpoint", str(layout.checkpoint)),
                      layout.logs / "world.log")]
    for ids, hosted in blocks:
        name = _agent_name(ids, hosted)
        who = ("--ids", f"{ids.start}-{ids.stop - 1}") if hosted else ("--id", str(ids.start))
        children.append(Child(name, "agents" if hosted else "agent", ids, (*base, "agent", *who, *args),
                              layout.logs / f"{name}.log"))
    env = {**_one_blas_thread(environ), **environ, **(extra_env or {}), SECRET_ENV: secret_hex}
    return RunPlan(**common, seed_endpoint=seed, coordinator_zenoh=own, children=tuple(children), env=env)


def _check(sc: Scenario, *, clock: str, run_id: str | None, topology: TopologyOptions, recording: RecordingOptions,
           environ: Mapping[str, str]) -> tuple[list[tuple[range, bool]], str | None, str]:
    """Every check of the options, in the order a user meets them; returns the agent blocks, the zenoh config file
    (absolute) and the run secret (hex: the environment's, or a new one)."""
    if clock not in ("lockstep", "realtime"):
        raise ValueError(f"--clock: lockstep or realtime, not {clock!r}")
    if topology.zenoh_topology not in ("peer", "router"):
        raise ValueError(f"--topology: peer or router, not {topology.zenoh_topology!r}")
    blocks = agent_blocks(sc.n_agents, topology.agents_per_process)
    # the checks that need the graph (swarm/ cannot: a scripted `link` on a link the graph lacks), once, here:
    # every child would otherwise fail on it at start-up
    build_schedule(sc)
    rec = recording
    if rec.view_url is not None:
        check_viewer_url(rec.view_url)
    zenoh_config = None
    if topology.zenoh_config is not None:
        from swarm.transport import config_file_path

        zenoh_config = str(config_file_path(topology.zenoh_config))  # absolute: the children may run elsewhere
    if topology.external and run_id is None:
        raise ValueError("--external: give the --run-id the world and agents were started with")
    if rec.view and rec.view_url is None and rec.record:
        from coordinator._display import has_display

        if not has_display():
            raise ValueError("--view: no display (DISPLAY / WAYLAND_DISPLAY unset); stream to a viewer elsewhere "
                             "with --view-url URL, or drop --view (the run records to recording.rrd either way)")
    if (rec.view or rec.view_url) and not rec.record:
        raise ValueError("--view and --view-url show the recording: they cannot be combined with --no-record")
    # the run secret: one given in the environment (every host of a multi-host run shares it) must be valid hex
    secret_hex = environ[SECRET_ENV] if SECRET_ENV in environ else new_secret()  # "" turns auth off
    parse_secret(secret_hex, source=f"${SECRET_ENV}")
    if topology.external and not (topology.connect or topology.listen):
        raise ValueError("--external: give the zenoh endpoint the world and agents use (-e or --listen)")
    if topology.external and SECRET_ENV not in environ:
        raise ValueError(f"--external: set ${SECRET_ENV} to the secret the world and agents were given")
    return blocks, zenoh_config, secret_hex


# The thread-count variables numpy's OpenBLAS reads, in its order: a child gets one BLAS thread unless one is set.
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _one_blas_thread(environ: Mapping[str, str]) -> dict[str, str]:
    """OPENBLAS_NUM_THREADS=1 for the world and the agents, unless the environment sets a BLAS thread count. At
    import, OpenBLAS starts a worker thread per further core, which spins for about 0.1 s of CPU before it sleeps
    (measured: 0.22 → 0.16 CPU-s for `import numpy` on two cores); those processes multiply 3×3 to 4×4 matrices,
    which OpenBLAS never splits across threads. The coordinator keeps them: its connectivity check multiplies
    N × N matrices."""
    return {} if any(v in environ for v in _BLAS_THREAD_VARS) else {"OPENBLAS_NUM_THREADS": "1"}


def _free_endpoint() -> str:
    from swarm.transport import free_tcp_endpoint

    return free_tcp_endpoint()


def _agent_name(ids: range, hosted: bool) -> str:
    return f"agents-{ids.start}-{ids.stop - 1}" if hosted else f"agent-{ids.start}"


def _hosted_by(blocks: list[tuple[range, bool]]) -> dict[int, str]:
    return {k: _agent_name(ids, True) for ids, hosted in blocks if hosted for k in ids}


def _zenoh_layout(topology: TopologyOptions, *, seed: str, join: list[str],
                  config_file: str | None) -> tuple[ZenohSpec, tuple[str, ...]]:
    """The coordinator's zenoh options and the children's zenoh flags."""
    # a zenoh config file (TLS, access control) is every process's base: this one's and each child's
    child_conf = ["--zenoh-config", config_file] if config_file else []
    # multicast scouting: off unless asked for, and then for every process of the run alike
    child_conf += ["--multicast-scouting"] if topology.multicast_scouting else []
    z = {"config_file": config_file, "multicast_scouting": topology.multicast_scouting}
    if topology.external and not topology.listen:
        mode = "peer" if topology.zenoh_topology == "peer" else "client"
        return ZenohSpec(mode=mode, connect=tuple(join), **z), ()
    if topology.zenoh_topology == "router":
        return (ZenohSpec(mode="router", listen=(seed,), connect=tuple(join), **z),
                ("-m", "client", "-e", seed, *child_conf))
    # the peers' own links speak the seed's protocol: a tls/ run must not mesh its children over plain tcp/
    proto = seed.split("/", 1)[0]
    return (ZenohSpec(mode="peer", listen=(seed,), connect=tuple(join), **z),
            ("-m", "peer", "-e", seed, "-l", f"{proto}/127.0.0.1:0", *child_conf))
