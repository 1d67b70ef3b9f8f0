"""The ghost: the reference run of the run's scenario (`swarm reference`, in a process of its own), drawn faint
under `/ghost/world/...` of the live recording, its poses streamed in batches."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from coordinator.recording._rerun import RunLogger
from coordinator.recording._scene import TickBatch
from swarm.scenario import Scenario
from swarm.ticks import steps
from swarm.trajectory import DeliveredEdges

__all__ = ["Ghost", "poses_of"]

_NOTICE_S = 5.0  # how long the end of a run waits for the ghost before it says it is waiting
_PAUSE_S = 0.005  # between batches: the zenoh callbacks of the collector and of the recorder run meanwhile
_BATCH = 256


class Ghost:
    """The ghost of one recording, computed and written on a thread of its own from `start()`. `state` says what
    became of it (summary.json recorder.ghost); a failure goes to `on_failure(where, exc)`."""

    def __init__(self, rec, sc: Scenario, *, on_failure: Callable[[str, BaseException], None],
                 echo: Callable[[str], None]) -> None:
        self.rec, self.sc = rec, sc
        self.on_failure, self.echo = on_failure, echo
        self.state = "pending"
        self.wall_s = 0.0
        self._proc: subprocess.Popen | None = None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-ghost", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def finish(self, *, interrupted: bool) -> None:
        """Wait for the ghost: it is part of the recording. Only an interrupted run goes without the rest of it,
        and says so."""
        self._thread.join(timeout=0.0 if interrupted else _NOTICE_S)
        if self._thread.is_alive() and not interrupted:
            self.echo("recorder: waiting for the ghost (the reference run of the scenario; --no-ghost skips it)")
            self._thread.join()
        if self._thread.is_alive():
            self._closing.set()
            proc = self._proc
            if proc is not None and proc.poll() is None:
                proc.kill()  # our own child
            self._thread.join()
            self.state = "cut short: the run was interrupted"

    def _run(self) -> None:
        """In a process of its own: in this one the reference would hold the GIL for seconds and starve the zenoh
        callbacks of the collector and of the recorder."""
        t0 = time.monotonic()
        try:
            with tempfile.TemporaryDirectory(prefix="lieswarm-ghost-") as tmp:
                scenario = Path(tmp) / "scenario.toml"
                scenario.write_text(self.sc.to_toml())
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "coordinator.cli", "reference", str(scenario), "--out", tmp,
                     "--trajectory-only"],  # the ghost reads the poses; the report is the run's own
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    start_new_session=True)
                code = self._proc.wait()
                if self._closing.is_set():
                    return
                # `swarm reference --trajectory-only` exits 0 once the trajectory is written, whether it coordinated
                if code != 0 or not (Path(tmp) / "trajectory.npz").exists():
                    raise RuntimeError(f"`swarm reference` of the scenario exited with {code} and wrote no trajectory")
                ghost = RunLogger(self.rec, self.sc, prefix="/ghost", ghost=True)
                ghost.log_static()
                # The ghost draws poses only: read them a batch at a time, and let the zenoh callbacks run between
                # batches. Loading a 10-minute run's trajectory whole took +38 MB at once, streamed +22 MB (measured
                # in isolation); in a live soak the coordinator still steps up ~28 MB around the ghost, once.
                for ticks, g in poses_of(Path(tmp) / "trajectory.npz", self.sc.dt_s, batch=_BATCH):
                    if self._closing.is_set():
                        return
                    empty = np.zeros((len(ticks), 0))
                    ghost.log_batch(TickBatch(ticks, g, empty, empty, empty,
                                              DeliveredEdges.empty(len(ticks), g.shape[1])))
                    time.sleep(_PAUSE_S)
            self.wall_s = time.monotonic() - t0
            self.state = "recorded"
        except Exception as exc:  # the ghost is part of the recording; --no-ghost is the way to go without it
            self.on_failure("ghost (the reference run; --no-ghost records without it)", exc)


def poses_of(npz: Path, dt_s: float, *, batch: int):
    """(ticks, g) of a saved Trajectory, `batch` rows at a time, decompressed as they are read (never all of g)."""
    with np.load(npz, allow_pickle=False) as z:
        ticks = steps(np.asarray(z["t"], dtype=float), dt_s)
    with zipfile.ZipFile(npz) as zf, zf.open("g.npy") as f:
        version = np.lib.format.read_magic(f)
        shape, fortran, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                                 else np.lib.format.read_array_header_2_0(f))
        if fortran or len(shape) != 4 or shape[0] != len(ticks):
            raise ValueError(f"{npz}: g is not a (T, N, d, d) C-ordered array")
        row = int(np.prod(shape[1:]))
        for s in range(0, shape[0], batch):
            rows = min(batch, shape[0] - s)
            buf = f.read(rows * row * dtype.itemsize)
            yield ticks[s:s + rows], np.frombuffer(buf, dtype=dtype).reshape(rows, *shape[1:])
