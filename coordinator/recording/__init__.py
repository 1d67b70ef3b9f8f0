"""Recordings of runs: recording.rrd written live from the collector (the recorder), `swarm reference --rrd`,
`swarm check`, `swarm view`.

The rooms: `_scene.py` what is drawn each tick, `_decimate.py` what a large swarm's recording draws instead of
every agent, `_texts.py` the event log's texts (the three pure numpy), `_rerun.py` the one module that imports
Rerun (streams, entities, blueprint, reading files back), `_viewer.py` the viewer (spawned, headless, screenshots),
`_ghost.py` the reference run drawn faint, `_recorder.py` the live recorder, `_check.py` and `_format.py`
`swarm check` and the file format as far as it is read without Rerun.

The names below are imported when first used: the scene's pure pieces (`coordinator.recording._scene`) and the
file-format checks import no Rerun."""

from __future__ import annotations

from typing import TYPE_CHECKING

from coordinator._lazy import lazy_exports

if TYPE_CHECKING:
    from coordinator.recording._check import (
        Recording,
        RecordingError,
        check_recording,
        check_rerun_version,
        read_recording,
    )
    from coordinator.recording._format import is_rrd, rrd_version, whole_messages
    from coordinator.recording._recorder import Recorder, attach_recorder
    from coordinator.recording._rerun import (
        APP_ID,
        END,
        META,
        RECORDING_SCHEMA,
        TRUTH,
        VIEW_3D,
        RecordingFailedError,
        RunLogger,
        blueprint,
        failure_text,
        log_trajectory,
    )
    from coordinator.recording._scene import Scene, TickBatch
    from coordinator.recording._viewer import headless_viewer, render_png, rerun_binary, rerun_executable

_WHERE = {
    "APP_ID": "_rerun",
    "END": "_rerun",
    "META": "_rerun",
    "RECORDING_SCHEMA": "_rerun",
    "Recorder": "_recorder",
    "Recording": "_check",
    "RecordingError": "_check",
    "RecordingFailedError": "_rerun",
    "RunLogger": "_rerun",
    "Scene": "_scene",
    "TRUTH": "_rerun",
    "TickBatch": "_scene",
    "VIEW_3D": "_rerun",
    "attach_recorder": "_recorder",
    "blueprint": "_rerun",
    "check_recording": "_check",
    "check_rerun_version": "_check",
    "failure_text": "_rerun",
    "headless_viewer": "_viewer",
    "is_rrd": "_format",
    "log_trajectory": "_rerun",
    "read_recording": "_check",
    "render_png": "_viewer",
    "rerun_binary": "_viewer",
    "rerun_executable": "_viewer",
    "rrd_version": "_format",
    "whole_messages": "_format",
}

__all__ = [
    "APP_ID",
    "END",
    "META",
    "RECORDING_SCHEMA",
    "TRUTH",
    "VIEW_3D",
    "Recorder",
    "Recording",
    "RecordingError",
    "RecordingFailedError",
    "RunLogger",
    "Scene",
    "TickBatch",
    "attach_recorder",
    "blueprint",
    "check_recording",
    "check_rerun_version",
    "failure_text",
    "headless_viewer",
    "is_rrd",
    "log_trajectory",
    "read_recording",
    "render_png",
    "rerun_binary",
    "rerun_executable",
    "rrd_version",
    "whole_messages",
]
assert sorted(__all__) == sorted(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _WHERE)
