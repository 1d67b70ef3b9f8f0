"""The live recorder of a run: `runs/<run-id>/recording.rrd`, and optionally a live viewer.

What it writes of each tick (the truth, the agents' aux, their states' latency, the delivered edges) it reads
from the coordinator's collector, the run's one tick store (`Collector.ticks_after`, `rows`): the recorder holds
no tick of its own. It subscribes itself, on the coordinator's bus, only to what the collector does not keep: the
events, live faults, liveliness and links/* (each agent's or host's per-in-link latency report, about once a
second). A writer thread writes, every `_FLUSH_PERIOD_S`, the ticks that are ready, in order:

* a tick is written once every agent the world integrated at it has its state and command in, or `_WAIT_S`
  after it came without them (realtime: an agent may skip a tick); what arrives for a tick already written is
  counted (`late_messages`);
* at the end of the run the truth rows are reconciled with trajectory.npz (a row written again carries revision
  1, and a reader keeps the highest revision), so a finished recording equals it exactly.

A recorder that cannot start fails the run before any child starts (RecordingFailedError, exit 4); one that breaks
mid-run writes nothing more and fails the run at its end; both say so in one line with the rerun-sdk version.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from coordinator._collector import Collector
from coordinator.recording._format import whole_messages
from coordinator.recording._ghost import Ghost
from coordinator.recording._rerun import (
    REWRITE_ROWS,
    RecordingFailedError,
    RunLogger,
    blueprint,
    failure_text,
    open_stream,
)
from coordinator.recording._scene import TickBatch, error_stride
from coordinator.recording._texts import event_level, fault_text, summary_verdict
from coordinator.recording._viewer import spawn_for_view
from swarm.scenario import Scenario
from swarm.text import agents_text
from swarm.trajectory import Trajectory
from swarm.wire import AgentTokens, channels_for

__all__ = ["Recorder", "attach_recorder"]

# A tick is written as soon as every live agent's state and command for it are in (they come from other publishers
# than the world's tick and may trail it), or after this long without them (realtime: an agent may skip a tick).
_WAIT_S = 1.5
# Each send_columns call has a fixed cost; half a second of ticks per call keeps it a small share per tick.
_FLUSH_PERIOD_S = 0.5


def _digest(*arrays: np.ndarray) -> int:
    """64 bits of SHA-1 over the arrays' bytes: whether a row written changed (no adversary here; SHA-1 is the
    fastest of hashlib's well-mixed hashes, ~2× blake2b, and a tick's rows of 10,000 agents are ~3 MB)."""
    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(a).reshape(-1).view(np.uint8))  # the buffer itself, not a copy of it
    return int.from_bytes(h.digest()[:8], "little") or 1  # 0 marks a tick not written


def _row_digest(b: TickBatch, i: int) -> int:
    k, j = b.edges.at(i)
    return _digest(b.g[i], b.xi[i], b.aux[i], b.alive[i], k, j)


class Recorder:
    """The live recorder of one run (see the module docstring). `stop()` before the session closes,
    `close()` once the summary is known."""

    def __init__(self, node, sc: Scenario, path: str | Path, *, run_id: str, collector: Collector,
                 view: bool = False, ghost: bool = True, echo: Callable[[str], None] | None = None,
                 view_url: str | None = None) -> None:
        self.node, self.sc, self.path, self.run_id = node, sc, Path(path), run_id
        self.collector = collector
        self.echo = echo or (lambda _text: None)
        self.n = sc.n_agents
        # decoders of our own: the same acceptance as the coordinator's, without counting its rejects twice
        self.channels = channels_for(sc.lie_group(), n_agents=self.n, aux_dim=sc.build_law().aux_dim,
                                     secret=getattr(node, "secret", None), n_steps=sc.n_steps,
                                     relative=sc.sensing.mode == "relative")
        # No footer: the file sink would keep a manifest entry per chunk in memory until the end of the run (measured:
        # ~2 MB per 1,000 ticks of 20 agents, a third of the coordinator's growth at 50 Hz). Without it the file is
        # still a complete .rrd, read by `swarm check` and the viewer; `rerun rrd optimize` adds one afterwards.
        self.rec = open_stream(self.path, recording_id=run_id, bp=blueprint(sc, ghost=ghost), footer=False,
                               view_url=view_url, spawn=spawn_for_view if view else None)
        self.log = RunLogger(self.rec, sc)
        self.log.log_static(source="run", run_id=run_id)
        stride = error_stride(self.n)
        if stride > 1:
            self.log.text(0.0, "INFO", f"coordination errors plotted every {stride} ticks: N = {self.n} agents make "
                                       f"{self.n * self.n:,} pairs a tick (the truth is logged every tick)")
        self.lock = threading.Lock()
        self.queue: list[tuple] = []  # (t_s | None, level, text, tick heard at) and ("fault", Fault, None, tick)
        self.link_reports: list = []  # LinkStats heard, not logged yet
        self.link_reports_heard = 0
        self.link_entries_unknown = 0  # entries of a report on no link of the schedule: not drawn
        self.written = np.zeros(sc.n_steps, dtype=np.uint64)  # tick → digest of the truth row written (0: none)
        # aux of the last written tick before the dead are masked; before the first, the scenario's initial aux
        self._carry: np.ndarray | None = collector.initial_aux()
        self._last_written = -1
        self._ticks_written = 0
        self._states_written = 0  # state rows the written ticks held when they were written
        self.late_messages = 0  # ticks and states that came after their tick was written (reconciled at the end)
        self.callback_s = 0.0
        self.flush_cpu_s = 0.0
        self.reconciled = 0
        self.failure: str | None = None  # the first thing that broke the recording (see _fail)
        # joins or losses heard at one tick (all of start-up's before the first): said in one line once it has passed
        self._alive_group: tuple[tuple[bool, int], dict[str, list[int]]] | None = None
        self._stop = threading.Event()
        self._stopped = False
        bus, keys = node.bus, node.keys
        self.subs = [
            bus.subscribe(keys.events, self._on_event),
            bus.subscribe(keys.control("fault"), self._on_fault),
            bus.subscribe(keys.link_stats("*"), self._on_links),
        ]
        self._agents = AgentTokens(keys.alive("agent", ""), sc.n_agents)
        self.watcher = bus.watch(keys.alive_all(), on_change=self._on_liveliness)
        self.thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self.thread.start()
        self.ghost: Ghost | None = None
        self.ghost_state = "off (--no-ghost)"
        if ghost:
            self.ghost = Ghost(self.rec, sc, on_failure=self._fail, echo=self.echo)
            self.ghost.start()

    @property
    def n_ticks(self) -> int:
        return self.collector.n_ticks

    # -- bus callbacks: queue and return ----------------------------------------------------------------------
    def _queue(self, entry: tuple) -> None:
        with self.lock:
            self.queue.append(entry)

    def _on_event(self, key: str, payload: bytes) -> None:
        t0 = time.thread_time()
        msg = self.channels["event"].decode(payload, key=key)
        if msg is not None and msg.kind != "counters":
            self._queue((msg.t_s if msg.t_s > 0 else None, event_level(msg.kind),
                         f"{msg.source}: {msg.kind}: {msg.text}", self.collector.latest_tick))
        self.callback_s += time.thread_time() - t0

    def _on_links(self, key: str, payload: bytes) -> None:
        t0 = time.thread_time()
        msg = self.channels["links"].decode(payload, key=key)
        if msg is not None:
            with self.lock:
                self.link_reports.append(msg)
        self.callback_s += time.thread_time() - t0

    def _on_fault(self, key: str, payload: bytes) -> None:
        msg = self.channels["fault"].decode(payload, key=key)
        if msg is not None:
            self._queue(("fault", msg, None, self.collector.latest_tick))

    def _on_liveliness(self, key: str, alive: bool) -> None:
        # an agent token names the agents of its process (swarm/_liveness.py); joins and losses heard together
        # are said in one line a role (_say_alive)
        moved = self._agents.update(key, alive)
        if moved is not None:
            changes = [("agent", ids, joined) for ids, joined in ((moved[0], True), (moved[1], False)) if len(ids)]
        elif key == self.node.keys.alive("world"):
            changes = [("world", [0], alive)]
        else:
            return
        for role, ids, joined in changes:
            if joined or not self.node.stopped.is_set():  # at the end everyone leaves: "world: done" says so
                self._queue(("alive", role, ([int(k) for k in ids], joined), self.collector.latest_tick))

    # -- the writer thread ------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(_FLUSH_PERIOD_S) and self.failure is None:
            try:
                self._flush(final=False)
            except Exception as exc:  # the run goes on (its trajectory.npz is whole) and fails at its end
                self._fail("writing ticks", exc)

    def _fail(self, where: str, exc: BaseException) -> None:
        """The first failure of the recording: said once, here, and again at the end of the run (exit 4). The
        recorder writes nothing more after it: a file with a hole in it would pass for a whole recording."""
        with self.lock:
            if self.failure is not None:
                return
            self.failure = failure_text(where, exc)
        self.echo(f"recorder: {self.failure}")

    def _latest_t(self) -> float:
        return max(0, self.collector.latest_tick) * self.sc.dt_s

    def _drain(self, *, final: bool = False) -> None:
        """Events, with the tick that was the newest when they were heard (not when they are written)."""
        with self.lock:
            items, self.queue = self.queue, []
            reports, self.link_reports = self.link_reports, []
        if reports:
            self.link_reports_heard += len(reports)
            self.link_entries_unknown += self.log.log_link_latency(reports)
        dt = self.sc.dt_s
        for first, second, third, heard_at in items:
            if first == "alive":
                self._group_alive(second, *third, heard_at)
            elif first == "fault":
                step = max(0, heard_at) + 1  # agents apply a fault from their next tick
                self.log.scene.links.queue_fault(second, from_tick=step)
                self.log.text(step * dt, "WARN", f"live fault requested: {fault_text(second)}")
            else:
                self.log.text(max(0, heard_at) * dt if first is None else first, second, third)
        group = self._alive_group
        if group is not None and (final or self.collector.latest_tick > group[0][1]):
            self._say_alive()

    def _group_alive(self, role: str, who: list[int], joined: bool, heard_at: int) -> None:
        key = (joined, heard_at)
        if self._alive_group is not None and self._alive_group[0] != key:
            self._say_alive()
        if self._alive_group is None:
            self._alive_group = (key, {})
        self._alive_group[1].setdefault(role, []).extend(who)

    def _say_alive(self) -> None:
        """A line per role for a group of joins or losses: "world joined", "agents 0–999 joined",
        "agent 4 lost: …"."""
        (joined, heard_at), by_role = self._alive_group
        self._alive_group = None
        for role in sorted(by_role, key=lambda r: r != "world"):
            name = agents_text(by_role[role]) if role == "agent" else "world"
            text = f"{name} joined" if joined else f"{name} lost: liveliness token gone (process died or disconnected)"
            self.log.text(max(0, heard_at) * self.sc.dt_s, "INFO" if joined else "ERROR", text)

    def _flush(self, *, final: bool) -> None:
        cpu0 = time.thread_time()
        try:
            self._write_ready(final=final)
        finally:
            self.flush_cpu_s += time.thread_time() - cpu0

    def _write_ready(self, *, final: bool) -> None:
        """The ticks after the last one written that are ready, in order: the aux carried forward runs through
        them, so the first one that is not ready holds back those after it."""
        self._drain(final=final)
        held = self.collector.ticks_after(self._last_written)
        if not len(held.ticks):
            return
        ready = held.complete | (time.monotonic() - held.arrived_s >= _WAIT_S) | final
        n = len(ready) if ready.all() else int(np.argmin(ready))
        if n == 0:
            return
        batch, states, self._carry = self.collector.rows(held.ticks[:n], aux_before=self._carry)
        self._last_written = int(batch.ticks[-1])
        self._ticks_written += n
        self._states_written += int(states.sum())
        self.log.log_batch(batch)
        for i, t in enumerate(batch.ticks.tolist()):
            self.written[t] = _row_digest(batch, i)

    def _rewrite(self, b: TickBatch, *, revision: int) -> list[int]:
        """Write again the truth rows of `b` that differ from what was written; a reader keeps the highest revision."""
        rows = []
        for i, t in enumerate(b.ticks.tolist()):
            digest = _row_digest(b, i)
            if self.written[t] != digest:
                rows.append(i)
                self.written[t] = digest
        # a few hundred rows per call: a whole run's rows at once would copy all of them, twice, at the end of the run
        for s in range(0, len(rows), REWRITE_ROWS):
            idx = np.asarray(rows[s:s + REWRITE_ROWS])
            self.log.log_batch(TickBatch(b.ticks[idx], b.g[idx], b.xi[idx], b.aux[idx], b.alive[idx],
                                         b.edges.take(idx)), revision=revision)
        return rows

    def reconcile(self, traj: Trajectory) -> int:
        """Make the recorded truth the coordinator's trajectory (trajectory.npz) row for row: a row differs when
        what the collector held of its tick changed after it was written (a late state or command, a tick
        repeated by a restarted world), or when the tick came only after a later one had been written."""
        b = TickBatch.of(traj)
        rows = self._rewrite(b, revision=1)
        self.reconciled = len(rows)
        if rows:
            self.log.relog_graph(b, rows)  # the graph view then shows trajectory.npz's delivered graph
        return self.reconciled

    # -- end --------------------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop listening (before the bus closes) and write every tick held."""
        if self._stopped:
            return
        self._stopped = True
        for s in self.subs:
            s.undeclare()
        self.watcher.close()
        self._stop.set()
        self.thread.join()
        if self.failure is None:
            try:
                self._flush(final=True)
            except Exception as exc:
                self._fail("writing the last ticks", exc)
        ticks, states = self.collector.heard_through(self._last_written)
        self.late_messages = (ticks - self._ticks_written) + (states - self._states_written)

    def close(self, summary: dict | None = None, traj: Trajectory | None = None) -> dict:
        """Write the end marker and the verdicts, close the file; returns the recorder's own figures. With the
        run's trajectory, the recorded truth is reconciled with it first (see `reconcile`)."""
        self.stop()
        if traj is not None and len(traj.t) and self.failure is None:
            try:
                self.reconcile(traj)
            except Exception as exc:
                self._fail("reconciling with trajectory.npz", exc)
        if self.ghost is not None:
            self.ghost.finish(interrupted=(summary or {}).get("failure") == "interrupted")
            self.ghost_state = self.ghost.state
        try:
            if self.failure is None:
                verdict = summary_verdict(summary or {})
                if verdict:
                    self.log.text(self._latest_t(), "INFO", verdict)
                self.log.log_end(n_ticks=self.n_ticks, verdict=verdict)
            self.log.close()
        except Exception as exc:
            self._fail("closing the file", exc)
        if self.failure is None:  # the file sink writes on a thread of its own: what reached the disk is checked
            whole, size = whole_messages(self.path) if self.path.exists() else (0, 0)
            if size == 0 or whole != size:
                self._fail("on disk", RuntimeError(f"{self.path} holds {whole} of {size} bytes in whole messages "
                                                   "(disk full, or the file removed under the run?)"))
        n_ticks = max(1, self.n_ticks)
        cpu_s = self.callback_s + self.flush_cpu_s
        size = self.path.stat().st_size if self.path.exists() else 0
        agent_min = max(1e-9, self.n * self.n_ticks * self.sc.dt_s / 60.0)
        return {"ticks": self.n_ticks, "bytes": size, "bytes_per_agent_minute": round(size / agent_min),
                "cpu_s": round(cpu_s, 4), "callback_s": round(self.callback_s, 4),
                "writer_cpu_s": round(self.flush_cpu_s, 4), "cpu_per_tick_us": round(1e6 * cpu_s / n_ticks, 1),
                "ghost_wall_s": round(self.ghost.wall_s if self.ghost is not None else 0.0, 3),
                "ghost": self.ghost_state, "failure": self.failure,
                "late_messages": self.late_messages, "reconciled_ticks": self.reconciled,
                "link_reports": self.link_reports_heard, "link_entries_unknown": self.link_entries_unknown,
                # only the recorder hears links/*: its decoder's rejections are reported here, per key and reason
                "link_reports_rejected": {f"{key} [{why}]": c
                                          for (key, why), c in self.channels["links"].rejected.items()}}


def attach_recorder(node, sc: Scenario, path: str | Path, *, run_id: str, collector: Collector, view: bool = False,
                    ghost: bool = True, echo: Callable[[str], None] | None = None,
                    view_url: str | None = None) -> Recorder:
    """A Recorder on the coordinator's bus, reading ticks from its collector, or RecordingFailedError (one line:
    the cause, rerun-sdk's version)."""
    try:
        return Recorder(node, sc, path, run_id=run_id, collector=collector, view=view, ghost=ghost, echo=echo,
                        view_url=view_url)
    except RecordingFailedError:
        raise
    except Exception as exc:
        raise RecordingFailedError(failure_text("starting", exc)) from exc
