"""A feature that cannot work fails loudly: a run whose recording cannot start or breaks fails with exit 4 and one
line (cause, rerun-sdk version) where it happened and again at the end; `--no-record` is the only way to run
without one; recordings of another Rerun series and non-recordings are refused in one line; a malformed run
secret names its variable. Real processes, real zenoh on loopback, real Rerun files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from tests import _runs as R
from tests import _support as S

SEED = 20261218
print(f"test_no_silent_loss seed {SEED}")
RERUN = version("rerun-sdk")
OLD_RRD = Path(__file__).parent / "data" / "rerun-0.41.0.rrd"  # a real file of rerun-sdk 0.41.0 (one Points3D)


def _small():
    return R.scenario("lic-se2-ring", n_agents=3, duration_s=1.5, seed=SEED)


@pytest.mark.integration
def test_a_recorder_that_cannot_start_fails_the_run_before_any_process_starts(tmp_path):
    out = tmp_path / "run"
    (out / "recording.rrd").mkdir(parents=True)  # the file cannot be created
    proc = S.swarm(tmp_path, "run", str(R.write(_small(), tmp_path)), "--out", str(out), "--no-ghost")
    assert proc.returncode == 4, proc.stdout + proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("FAILED: recording failed (starting): IsADirectoryError"), last
    assert f"[rerun-sdk {RERUN}]" in last and "--no-record" in last
    assert not list((out / "logs").iterdir()), "no world or agent was started"
    assert not (out / "trajectory.npz").exists()
    assert "Traceback" not in proc.stdout + proc.stderr


_BREAK_MID_RUN = """
import sys
import coordinator.recording as rec
calls = [0]
original = rec.RunLogger.log_batch
def log_batch(self, b, **kw):
    calls[0] += 1
    if calls[0] == 1:  # the first batch of ticks: a short run may write all its ticks in one
        raise OSError(28, "No space left on device")
    return original(self, b, **kw)
rec.RunLogger.log_batch = log_batch
from coordinator.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.integration
def test_a_recorder_that_breaks_mid_run_fails_the_run_at_its_end_and_keeps_the_trajectory(tmp_path):
    sc = R.scenario("lic-se2-ring", n_agents=3, duration_s=3.0, seed=SEED)
    out = tmp_path / "run"
    cmd = [sys.executable, "-c", _BREAK_MID_RUN, "run", str(R.write(sc, tmp_path)), "--out", str(out), "--no-ghost",
           "--agents-per-process", "3"]  # one host: fewer start-ups
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=R.env(tmp_path), cwd=R.ROOT)
    assert proc.returncode == 4, proc.stdout + proc.stderr
    # the writer's periodic flush, or (on a host so loaded that none came before the end) its last one
    where = "writing ticks" if "(writing ticks)" in proc.stderr else "writing the last ticks"
    said = f"recording failed ({where}): OSError: [Errno 28] No space left on device [rerun-sdk {RERUN}]"
    assert f"recorder: {said}" in proc.stderr, proc.stderr  # where it happened
    assert proc.stdout.strip().splitlines()[-1] == f"FAILED: {said} (--no-record runs without a recording)"
    traj, summary = R.load(out)  # the run itself is whole
    assert summary["ticks"] == sc.n_steps and len(traj.t) == sc.n_steps
    assert summary["recorder"]["failure"] == said
    assert summary["convergence"]["coordinated"] in (True, False)


@pytest.mark.integration
def test_no_record_is_the_explicit_way_to_run_without_a_recording(tmp_path):
    proc, out = R.run(_small(), tmp_path, "--no-record", "--agents-per-process", "3")  # one host: fewer start-ups
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    assert not (out / "recording.rrd").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] is None and "recorder" not in summary


def test_view_without_a_display_is_refused_before_anything_starts(tmp_path):
    env = {k: v for k, v in R.env(tmp_path).items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "run"
    proc = S.swarm(tmp_path, "run", str(R.write(_small(), tmp_path)), "--out", str(out), "--view", env=env)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("swarm run: --view: no display") and "--view-url" in line, line
    assert not out.exists()
    both = S.swarm(tmp_path, "run", str(R.write(_small(), tmp_path)), "--no-record", "--view-url",
                  "rerun+http://127.0.0.1:9/proxy")
    assert both.returncode == 2 and "cannot be combined with --no-record" in both.stderr, both.stderr


def test_check_and_view_refuse_a_recording_of_another_rerun_series_in_one_line(tmp_path):
    for proc in S.swarm_all(tmp_path, [("check", str(OLD_RRD)), ("view", str(OLD_RRD), "--screenshot",
                                                                  str(tmp_path / "x.png"))]):
        assert proc.returncode == 2, proc.stdout + proc.stderr
        (line,) = proc.stderr.strip().splitlines()
        assert f"written by Rerun 0.41.0, this is rerun-sdk {RERUN}" in line, line
        assert "rerun-sdk==0.41.*" in line
    assert not (tmp_path / "x.png").exists()


def test_a_recording_of_this_rerun_series_is_accepted_by_the_version_check(tmp_path):
    from coordinator.recording import check_rerun_version, rrd_version

    script = (f"import rerun as rr; r = rr.RecordingStream('x'); r.save({str(tmp_path / 'new.rrd')!r}); "
              "r.log('/p', rr.Points3D([[0, 0, 0]])); r.flush()")
    subprocess.run([sys.executable, "-c", script], check=True, env=R.env(tmp_path))
    assert rrd_version(tmp_path / "new.rrd")[:2] == tuple(int(x) for x in RERUN.split(".")[:2])
    check_rerun_version(tmp_path / "new.rrd")  # no error
    assert rrd_version(OLD_RRD) == (0, 41, 0)


def test_a_malformed_run_secret_names_the_variable_and_what_it_must_be(tmp_path):
    env = {**R.env(tmp_path), "LIESWARM_SECRET": "not-hex-at-all"}
    scenario = str(R.write(_small(), tmp_path))
    commands = [("run", scenario, "--out", str(tmp_path / "run")), ("agent", "--id", "0", scenario, "--run-id", "r"),
                ("world", scenario, "--run-id", "r")]
    for args, proc in zip(commands, S.swarm_all(tmp_path, commands, env=env), strict=True):
        assert proc.returncode == 2, (args, proc.stdout + proc.stderr)
        (line,) = proc.stderr.strip().splitlines()
        assert "$LIESWARM_SECRET must be the run secret as hex digits" in line and "token_hex" in line, line
        assert "fromhex" not in line
    assert not (tmp_path / "run").exists()
    short = S.swarm(tmp_path, "run", scenario, env={**env, "LIESWARM_SECRET": "abcd"})
    assert short.returncode == 2 and "at least 16 bytes (32 hex digits), got 2 bytes" in short.stderr, short.stderr


def test_external_without_a_run_id_is_refused_at_once(tmp_path):
    env = {**R.env(tmp_path), "LIESWARM_SECRET": os.urandom(16).hex()}
    proc = S.swarm(tmp_path, "run", str(R.write(_small(), tmp_path)), "--external", "-e", "tcp/127.0.0.1:9",
                  env=env)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line == "swarm run: --external: give the --run-id the world and agents were started with"
    assert not (tmp_path / "runs").exists()


def test_what_a_run_dropped_and_counted_is_said_in_its_last_lines():
    from coordinator._run import counted_line

    assert counted_line({"rejected": {}, "links": [{"dropped_zenoh": 0}], "counters_missing": []}) == ""
    line = counted_line({"rejected": {"agent/1": {"k [malformed]": 3}, "world": {"k [bad tag]": 9}},
                         "links": [{"dropped_zenoh": 2}, {"dropped_zenoh": 1}], "counters_missing": ["agent/4"],
                         "recorder": {"late_messages": 5, "link_reports_rejected": {"x [malformed]": 1}}})
    assert line == ("counted (summary.json): 12 messages rejected (world 9, agent/1 3); 3 states lost by zenoh; "
                    "no counters from agent 4; 5 states reached the recorder after their tick was written "
                    "(reconciled from trajectory.npz); 1 link reports rejected by the recorder")
    many = counted_line({"n_agents": 10_000, "counters_missing": ["world", *(f"agent/{k}" for k in range(10_000))]})
    assert many == "counted (summary.json): no counters from world, all 10,000 agents"


@pytest.mark.integration
def test_the_ghost_of_a_run_that_does_not_coordinate_is_recorded(tmp_path):
    """`swarm reference` exits 1 for a scenario that does not coordinate in its duration: its trajectory is the
    ghost all the same, and the recording is whole."""
    sc = R.scenario("se2-steering-switch", n_agents=3, duration_s=1.0, seed=SEED)
    proc, out = R.run(sc, tmp_path, "--agents-per-process", "3")  # one host: fewer start-ups
    assert proc.returncode == 1, proc.stdout + proc.stderr  # ran fine, did not coordinate in 1 s
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recorder"]["ghost"] == "recorded" and summary["recorder"]["failure"] is None
