"""The Rerun viewer: finding it, spawning a window for `swarm run --view`, a headless one of our own, and
`swarm view RUN --screenshot PNG` (render_png). Rerun itself is reached through coordinator/recording/_rerun.py."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from coordinator._display import has_display
from coordinator.recording import _rerun

__all__ = ["headless_viewer", "render_png", "rerun_binary", "rerun_executable", "spawn_for_view"]


def rerun_executable() -> str | None:
    """The `rerun` viewer that came with rerun-sdk (next to this Python), or one on PATH."""
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else shutil.which("rerun")


def rerun_binary() -> str | None:
    """The viewer binary itself (not the Python launcher in front of it), so that its process is ours to end."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.exists():
            return str(exe)
    return rerun_executable()


def spawn_for_view() -> None:
    """`swarm run --view`: a viewer window of its own, or RecordingFailedError (one line). A run that asks for one
    checks the display before anything starts; this is the last word if it went in between."""
    if not has_display():
        no_display = RuntimeError("no display (DISPLAY / WAYLAND_DISPLAY unset)")
        raise _rerun.RecordingFailedError(_rerun.failure_text("--view", no_display))
    try:
        _rerun.spawn_viewer(executable=rerun_executable())
    except Exception as exc:
        raise _rerun.RecordingFailedError(_rerun.failure_text("--view: starting the viewer", exc)) from exc


@contextlib.contextmanager
def headless_viewer(*, size: tuple[int, int] = (1600, 900), timeout_s: float = 60.0):
    """A headless Rerun viewer of our own (`rerun --headless`, on a free port; needs a Vulkan driver, Mesa's lavapipe
    will do), yielding (a `rerun.Viewer` connected to it, the gRPC URL SDKs stream to). Ended with its process
    group on exit."""
    exe = rerun_binary()
    if exe is None:
        raise RuntimeError("the rerun viewer is not installed")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([exe, "--headless", "--port", str(port), "--window-size", f"{size[0]}x{size[1]}",
                                 "--hide-welcome-screen", "--memory-limit", "25%"], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
        try:
            deadline = time.monotonic() + timeout_s
            client = None
            while client is None:
                if proc.poll() is not None:
                    err.seek(0)
                    tail = err.read().decode(errors="replace").strip().splitlines()[-3:]
                    raise RuntimeError(f"the headless viewer exited with {proc.returncode}: {' / '.join(tail)}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the headless viewer did not answer within {timeout_s:g} s")
                try:
                    client = _rerun.connect_viewer(url)
                except Exception:
                    client = None
                    time.sleep(0.2)  # polling a starting process's port: there is nothing to wait on before it
            yield client, url
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 15)  # our own child's process group, nothing else
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, 9)
                    proc.wait()


def render_png(rrd: str | Path, png: str | Path, *, size: tuple[int, int] = (1600, 900), time_s: float | None = None,
               view_name: str | None = None, timeout_s: float = 60.0) -> Path:
    """Render a recording with the headless viewer (needs a Vulkan driver; Mesa's lavapipe will do).

    `rerun --headless FILE --screenshot-to PNG` shoots without waiting for the file: the default scenario's 7 MB
    recording comes out as an empty viewer ("Data source finished without loading a recording"; rerun 0.46.1).
    So the viewer is driven instead: notification toasts off (nothing drawn over the views), open the file, wait
    until the viewer says nothing is loading, put the cursor at `time_s` (default: the end), paused, and take the
    picture of the whole viewer or of the view called `view_name` once it has stopped changing (two pictures in a
    row alike: the last chunks drawn). A picture still changing after `timeout_s` is an error, not a guess.
    """
    rrd, png = Path(rrd).resolve(), Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    with headless_viewer(size=size, timeout_s=timeout_s) as (client, _):
        deadline = time.monotonic() + timeout_s
        client.set_settings({"show_notification_toasts": False})
        client.open(str(rrd))
        state = _loaded_state(client, rrd, deadline)
        if time_s is None:
            ends = [tl.end for r in state.recordings for tl in r.timelines if tl.name == "sim_time"]
            time_s = max(ends) / 1e9 if ends else None
        if time_s is not None:
            client.set_time("sim_time", duration=float(time_s), play_state="paused")
        view_id = None
        if view_name is not None:
            view_id = next((v.view_id for v in client.get_state().views if v.name == view_name), None)
            if view_id is None:
                raise RuntimeError(f"{rrd}: no view named {view_name!r}")
        png.write_bytes(_settled_picture(client, view_id, deadline))
    return png


# How often the viewer is asked while it loads and draws (it answers over gRPC: there is nothing to wait on)
_POLL_S = 0.25


def _loaded_state(client, rrd: Path, deadline: float):
    """The viewer's state once it loads nothing more (`ViewerState.loading` empty)."""
    while True:
        state = client.get_state()
        if not state.loading:
            return state
        if time.monotonic() > deadline:
            raise RuntimeError(f"{rrd}: the viewer was still loading it after the timeout "
                               f"({', '.join(s.status for s in state.loading)})")
        time.sleep(_POLL_S)


def _settled_picture(client, view_id, deadline: float) -> bytes:
    """A PNG of the viewer (or one view) once two pictures in a row are alike."""
    last = client.take_screenshot(view_id)
    while True:
        time.sleep(_POLL_S)
        now = client.take_screenshot(view_id)
        if now == last:
            return now
        if time.monotonic() > deadline:
            raise RuntimeError("the viewer's picture was still changing after the timeout")
        last = now
