"""Live fault injection into a running swarm (real processes, real zenoh)."""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time

import numpy as np

from swarm.transport import ZenohOptions, open_session
from swarm.wire import Keys, channels_for
from tests import _runs as R
from tests.test_runtime import _Lines, _spawn

SEED = 20261213


def _swarm(tmp_path, *args) -> subprocess.CompletedProcess:
    return subprocess.run(R.swarm_cmd(*args), capture_output=True, text=True, timeout=60, env=R.env(tmp_path),
                          cwd=R.ROOT)


class _Ticks:
    """Follows the run's world/tick feed over zenoh, to wait for a tick instead of sleeping. With `record`, it also
    keeps every tick, pose and command it hears, in arrival order: (monotonic s, message) in `ticks`, `poses`, `cmds`.
    """

    def __init__(self, sc, info, *, record: bool = False):
        self.cond = threading.Condition()
        self.tick = -1
        self.ticks: list = []
        self.poses: list = []
        self.cmds: list = []
        chs = channels_for(sc.lie_group(), n_agents=sc.n_agents, aux_dim=sc.build_law().aux_dim,
                           secret=bytes.fromhex(info["secret"]), n_steps=sc.n_steps)
        self.session = open_session(ZenohOptions(mode="client", connect=[info["endpoint"]]))
        keys = Keys(info["run_id"])

        def on_tick(sample):
            msg = chs["tick"].decode(sample.payload.to_bytes(), key=str(sample.key_expr))
            if msg is not None:
                with self.cond:
                    self.tick = max(self.tick, msg.tick)
                    if record:
                        self.ticks.append((time.monotonic(), msg))
                    self.cond.notify_all()

        def keeper(channel, into):
            def on_sample(sample):
                msg = chs[channel].decode(sample.payload.to_bytes(), key=str(sample.key_expr))
                if msg is not None:
                    with self.cond:
                        into.append((time.monotonic(), msg))
            return on_sample

        self.subs = [self.session.declare_subscriber(keys.world_tick, on_tick)]
        if record:
            self.subs += [self.session.declare_subscriber(keys.pose("*"), keeper("pose", self.poses)),
                          self.session.declare_subscriber(keys.cmd("*"), keeper("cmd", self.cmds))]

    def wait(self, tick: int, timeout: float = 30.0) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.tick >= tick, timeout=timeout), f"tick {tick} never came"

    def close(self):
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def test_live_fail_and_heal_change_the_delivered_adjacency_over_the_window(tmp_path):
    # 10 s: each `swarm fail|link|…` is a process of its own (seconds of start-up on a loaded host)
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=10.0, seed=SEED)
    proc, out = _spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fault-test")
    lines = _Lines(proc)
    ticks = None
    try:
        lines.wait_for("coordinator: start", timeout=60)
        info = json.loads((out / "run.json").read_text())
        ticks = _Ticks(sc, info)
        ack = _swarm(tmp_path, "fail", "0-1", "--run", str(out))
        assert ack.returncode == 0 and ack.stdout.startswith("ok: fail 0→1"), ack.stdout + ack.stderr
        lines.wait_for("agent/1: fault: link 0→1 failed", timeout=10)
        x = int(re.search(r"link 0→1 failed from tick (\d+)", lines.text()).group(1))
        ticks.wait(x + 60)
        ack = _swarm(tmp_path, "heal", "0-1", "--run", str(out))
        assert ack.returncode == 0, ack.stdout + ack.stderr
        lines.wait_for("agent/1: fault: healed 0→1", timeout=10)
        y = int(re.search(r"healed 0→1 from tick (\d+)", lines.text()).group(1))
        assert proc.wait(timeout=60) in (0, 1), lines.text()
    finally:
        if ticks is not None:
            ticks.close()
        if proc.poll() is None:
            proc.kill()
    tr, summary = R.load(out)
    a = tr.adjacency[:, 1, 0]  # 0 ⇝ 1 is a ring link, scheduled throughout
    print(f"failed from tick {x}, healed from tick {y}; a[1,0] zero at ticks "
          f"{np.flatnonzero(a == 0).min()}..{np.flatnonzero(a == 0).max()}")
    # the adjacency is in the agents' ticks: the fault holds from tick x (the first tick certain to see it) to y
    assert np.all(a[x:y] == 0), "the failed link delivered inside the failure window"
    # Outside the window 0 ⇝ 1 delivers exactly when 2 ⇝ 1 does: whenever agent 1 computed a command (a tick
    # whose control period was skipped, e.g. while a CLI process started on this 2-core machine, has no row).
    other = tr.adjacency[:, 1, 2]
    outside = np.r_[10:x, y : len(a)]
    np.testing.assert_array_equal(a[outside], other[outside])
    assert other[x:y].mean() > 0.5 and other[outside].mean() > 0.5
    kinds = [(e["source"], e["kind"]) for e in summary["events"]]
    assert ("coordinator", "fault") in kinds and ("agent/1", "fault") in kinds


def test_live_link_partition_and_kill_are_acknowledged_recorded_and_validated(tmp_path):
    # 10 s: each `swarm fail|link|…` is a process of its own (seconds of start-up on a loaded host)
    sc = R.scenario("tc-biinvariant-so3-ring", n_agents=4, duration_s=10.0, seed=SEED)
    proc, out = _spawn(sc, tmp_path, "--clock", "realtime", "--run-id", "fault-test-2")
    lines = _Lines(proc)
    try:
        lines.wait_for("coordinator: start", timeout=60)
        bad = _swarm(tmp_path, "fail", "0-9", "--run", str(out))
        assert bad.returncode == 2 and "agent id" in bad.stdout, bad.stdout + bad.stderr
        assert _swarm(tmp_path, "fail", "zero-one", "--run", str(out)).returncode == 2
        ack = _swarm(tmp_path, "link", "1-2", "--loss", "1.0", "--delay", "40ms", "--run", str(out))
        assert ack.returncode == 0 and "loss 1" in ack.stdout, ack.stdout + ack.stderr
        lines.wait_for("agent/2: fault: link 1→2: loss 1, delay 40 ms", timeout=10)
        ack = _swarm(tmp_path, "partition", "0,1", "/", "2,3", "--for", "500ms", "--run", str(out))
        assert ack.returncode == 0, ack.stdout + ack.stderr
        for k in range(4):
            lines.wait_for(f"agent/{k}: fault: partition 0,1 / 2,3", timeout=10)
        ack = _swarm(tmp_path, "kill", "3", "--run", str(out))
        assert ack.returncode == 0, ack.stdout + ack.stderr
        lines.wait_for("agent/3: lost", timeout=5)
        assert proc.wait(timeout=60) in (0, 1), lines.text()
    finally:
        if proc.poll() is None:
            proc.kill()
    _, summary = R.load(out)
    link = next(lk for lk in summary["links"] if lk["src"] == 1 and lk["dst"] == 2)
    assert link["channel"].get("dropped: loss", 0) > 0
    assert "swarm/fault-test-2/control/fault [agent id]" in summary["rejected"]["coordinator"]
