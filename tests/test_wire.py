"""The key-expression layout of a run (swarm/_keys.py Keys, the one place keys are built), pinned against the
README's key table; and the isolation it promises: the keys of two runs never meet."""

from __future__ import annotations

import inspect
import itertools
import re

import pytest
import zenoh

from swarm.wire import Keys
from tests import _runs as R

RUN = "se2-steering-switch-20261213-160000-ab12"  # what make_run_id makes
ROLES = ("world", "agent", "coordinator", "block", "world-ready", "block-ready")

# the README's key table, row by row: its template (agent k = 3, block LO-HI = 0-3) → how Keys builds it
LAYOUT = {
    "swarm/<run>/world/poses/<LO-HI>": lambda keys: keys.poses("0-3"),
    "swarm/<run>/world/sensed/<LO-HI>": lambda keys: keys.sensed("0-3"),
    "swarm/<run>/block/<LO-HI>/state": lambda keys: keys.states("0-3"),
    "swarm/<run>/block/<LO-HI>/cmd": lambda keys: keys.cmds("0-3"),
    "swarm/<run>/links/<LO-HI>": lambda keys: keys.link_stats("0-3"),
    "swarm/<run>/world/tick": lambda keys: keys.world_tick,
    "swarm/<run>/control/run": lambda keys: keys.control(),
    "swarm/<run>/control/fault": lambda keys: keys.control("fault"),
    "swarm/<run>/events": lambda keys: keys.events,
    "swarm/<run>/alive/<role>/<k>": lambda keys: keys.alive("<role>", 3),
}


def _every_key(keys: Keys) -> list[str]:
    """Every key a run puts, declares or subscribes to, the wildcard subscriptions included."""
    concrete = [build(keys) for template, build in LAYOUT.items() if "<role>" not in template]
    tokens = [keys.alive(role, 3) for role in ROLES] + [keys.alive("block", "0-3"), keys.alive("world")]
    wild = [keys.poses("*"), keys.sensed("*"), keys.states("*"), keys.cmds("*"), keys.link_stats("*"),
            keys.control("*"), keys.alive_all(), keys.alive_all("agent"), keys.alive_all("block"), keys.all]
    return concrete + tokens + wild


def test_every_key_the_processes_build_is_in_the_layout():
    """A new Keys member, or a new control/<what> in the sources, must get its README row (and a LAYOUT entry)."""
    helpers = {"root", "all", "alive_all", "last_segment_int"}
    members = {n for n in dir(Keys) if not n.startswith("_")} - helpers
    used = set(re.findall(r"keys\.(\w+)\(", " ".join(inspect.getsource(b) for b in LAYOUT.values())))
    used |= {"world_tick", "events"}  # attributes, not calls
    assert members == used, f"Keys members without a README row: {sorted(members - used)}"
    controls = set()
    for package in ("swarm", "agent", "sim_world", "coordinator"):
        for path in (R.ROOT / package).glob("*.py"):
            src = path.read_text()
            controls |= set(re.findall(r"\.control\(\"(\w+)\"\)", src))
            controls |= {"run"} if re.search(r"\.control\(\)", src) else set()
    assert {f"swarm/<run>/control/{what}" for what in controls} <= set(LAYOUT), controls


def test_keys_build_every_key_of_the_readme_table():
    readme = (R.ROOT / "README.md").read_text()
    table = re.findall(r"^\| `(swarm/<run>/[^`]+)`", readme, re.M)
    assert len(table) == len(set(table)) and set(table) == set(LAYOUT), set(table) ^ set(LAYOUT)
    keys = Keys(RUN)
    for template, build in LAYOUT.items():
        assert build(keys) == template.replace("<run>", RUN).replace("<k>", "3").replace("<LO-HI>", "0-3"), template
    alive_row = next(line for line in readme.splitlines() if line.startswith("| `swarm/<run>/alive/"))
    for role in ROLES:
        assert keys.alive(role, 3) == f"swarm/{RUN}/alive/{role}/3"
        assert f"`{role}`" in alive_row or (role.endswith("-ready") and "`…-ready`" in alive_row), role
    assert keys.alive("block", "0-3") == f"swarm/{RUN}/alive/block/0-3" and keys.alive("world") == \
        f"swarm/{RUN}/alive/world/0"
    assert (keys.root, keys.all, keys.alive_all()) == (f"swarm/{RUN}", f"swarm/{RUN}/**", f"swarm/{RUN}/alive/*/*")
    assert Keys.last_segment_int(keys.alive("agent", 3)) == 3
    for key in _every_key(keys):
        zenoh.KeyExpr(key)  # a valid zenoh key expression (raises otherwise)


# prefixes of one another, names of the layout's own segments, case: none may reach into another run
RUN_IDS = ["r", "r-1", "r1", "r-10", "R", "swarm", "world", "agent", "alive", "control", "run.2", "x_y", RUN]


def test_the_keys_of_two_runs_never_meet():
    for a, b in itertools.permutations(RUN_IDS, 2):
        theirs = zenoh.KeyExpr(Keys(b).all)
        for key in _every_key(Keys(a)):
            assert not zenoh.KeyExpr(key).intersects(theirs), (a, b, key)
    for run_id in RUN_IDS:  # and `all` is the whole of a run: every key of it lies under it
        mine = zenoh.KeyExpr(Keys(run_id).all)
        assert all(mine.includes(zenoh.KeyExpr(k)) for k in _every_key(Keys(run_id))), run_id


@pytest.mark.parametrize("run_id", ["", "a/b", "*", "**", "a b", "$*", "a?b", "#x", "[x]", "r/**"])
def test_a_run_id_that_could_reach_into_other_keys_is_refused(run_id):
    with pytest.raises(ValueError, match="run id"):
        Keys(run_id)
