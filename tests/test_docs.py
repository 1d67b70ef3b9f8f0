"""The README and docs/ against the code they describe: commands, scenario fields and defaults, links.

Pure Python (no zenoh session): the commands of every ```sh block go through the real `swarm` argument parser,
the scenario table of docs/scenarios.md is compared with the msgspec Structs' own fields and defaults (the key
table is tests/test_wire.py's).
"""

from __future__ import annotations

import re
import shlex

import msgspec
import pytest

from coordinator.cli import _build_parser
from swarm.scenario import (
    ActuationSpec,
    BurstSpec,
    ChannelSpec,
    ConvergenceSpec,
    EventSpec,
    FormationSpec,
    GainsSpec,
    GraphSpec,
    InitSpec,
    LinkChannelSpec,
    LinkOverrideSpec,
    RecordingSpec,
    RuntimeSpec,
    Scenario,
    ScheduleSpec,
    SensingSpec,
    SplaySpec,
)
from tests import _runs as R

README = R.ROOT / "README.md"
SCENARIOS = R.ROOT / "docs" / "scenarios.md"
DEPLOYMENT = R.ROOT / "docs" / "deployment.md"
DOCS = (README, *sorted((R.ROOT / "docs").glob("*.md")))
# what the shell variables of the documented commands stand for
SHELL_VARS = {"RUN_ID": "field-20260101-000000", "ROUTER": "tcp/r.example.org:7447", "k": "0"}


def _section(text: str, heading: str) -> str:
    """From `heading` (a whole line) to the next heading of the same or a higher level."""
    level = len(heading) - len(heading.lstrip("#"))
    start = text.index(f"\n{heading}\n")
    nxt = re.search(rf"\n#{{1,{level}}} ", text[start + 1:])
    return text[start:start + 1 + nxt.start()] if nxt else text[start:]


def _table_rows(section: str) -> list[list[str]]:
    rows = []
    for line in section.splitlines():
        if line.startswith("|") and not re.fullmatch(r"\|[-| ]+\|", line):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
    return rows[1:]  # not the header


# -- commands --------------------------------------------------------------------------------------------------
def _swarm_commands(path) -> list[tuple[str, list[str]]]:
    """Every `swarm …` line of the file's ```sh blocks (continuations joined, variables filled in)."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", path.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\$\{?(\w+)\}?", lambda m: SHELL_VARS.get(m.group(1), m.group(0)), line)
            try:
                words = shlex.split(line, comments=True)
            except ValueError:
                continue  # not a line shlex can read (a heredoc body): no swarm command in these files
            if words and words[-1] == "&":
                words = words[:-1]
            if words and words[0] == "swarm":
                out.append((line.strip(), words[1:]))
    return out


COMMANDS = [(f"{p.name}: {line}", argv) for p in DOCS for line, argv in _swarm_commands(p)]


def test_every_doc_is_checked():
    assert {"scenarios.md", "deployment.md", "reliability.md", "recordings.md"} <= {p.name for p in DOCS}
    assert all(_swarm_commands(p) for p in (README, SCENARIOS, DEPLOYMENT)), "each shows `swarm` commands"


def test_the_docs_show_the_several_machines_commands():
    roles = {argv[0] for _, argv in _swarm_commands(DEPLOYMENT)}
    assert {"router", "world", "agent", "run", "fail"} <= roles, roles
    ids = {"--ids" in argv for _, argv in COMMANDS if argv[0] == "agent"}
    assert ids == {True, False}, "both an agent block (--ids) and a single agent (--id)"


@pytest.mark.parametrize(("where", "argv"), COMMANDS, ids=[w[:90] for w, _ in COMMANDS])
def test_every_documented_swarm_command_is_valid(where, argv):
    parser = _build_parser()
    try:
        ns = parser.parse_args(argv)
    except SystemExit:
        pytest.fail(f"not a valid swarm command: {where}")
    if ns.command in ("world", "agent") and ns.zenoh_connect:
        # -m goes on top of a config file's mode and defaults to peer: a documented command says which it means
        assert {"-m", "--mode"} & set(argv), f"{where}: say -m client (or peer): the default, peer, is implicit"
    if ns.command == "run" and ns.external:
        assert ns.run_id and (ns.connect or ns.listen), f"{where}: --external needs --run-id and -e or --listen"


# -- links ---------------------------------------------------------------------------------------------------------
def _anchors(path) -> set[str]:
    """GitHub's heading anchors of a markdown file (headings inside fenced blocks are not headings)."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#{1,6} (.+)$", text, flags=re.M)}


def _check_target(target: str, base, where: str) -> str | None:
    path, _, anchor = target.partition("#")
    file = (base / path).resolve() if path else None
    if file is not None and not file.exists():
        return f"{where}: no file {target}"
    if anchor and (file is None or file.suffix == ".md") and anchor not in _anchors(file or base):
        return f"{where}: no section #{anchor} in {path or base.name}"
    return None


def test_every_link_between_the_docs_resolves():
    bad = []
    for doc in DOCS:
        for target in re.findall(r"\]\(([^)\s]+)\)", re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)):
            if not re.match(r"[a-z+]+:", target):  # http(s), mailto: not ours to check
                bad.append(_check_target(target, doc if target.startswith("#") else doc.parent, doc.name))
    assert not [b for b in bad if b], [b for b in bad if b]


def test_every_docs_section_the_code_cites_exists():
    bad = []
    for path in [*R.ROOT.glob("*/**/*.py"), *R.ROOT.glob("swarm/scenarios/*.toml"), R.ROOT / "Makefile"]:
        if ".venv" in path.parts:
            continue
        for file, anchor in re.findall(r"\b(docs/[\w-]+\.md)(#[\w-]+)?", path.read_text()):
            bad.append(_check_target(file + anchor, R.ROOT, str(path.relative_to(R.ROOT))))
    assert not [b for b in bad if b], [b for b in bad if b]


# -- scenario reference ----------------------------------------------------------------------------------------
REQUIRED = object()
# table name in the first column of docs/scenarios.md's field reference → the Struct whose fields it lists
TABLES = {"": Scenario, "[gains]": GainsSpec, "[actuation]": ActuationSpec, "[graph]": GraphSpec,
          "[graph.schedule]": ScheduleSpec, "[init]": InitSpec, "[convergence]": ConvergenceSpec,
          "[runtime]": RuntimeSpec, "[channel]": ChannelSpec, "[[channel.links]]": LinkOverrideSpec,
          "[[events]]": EventSpec, "[formation]": FormationSpec, "[splay]": SplaySpec, "[sensing]": SensingSpec,
          "[recording]": RecordingSpec}
# sub-tables and lists of tables: rows of their own (or, for burst, described inline in its row)
NESTED = {("", "gains"), ("", "actuation"), ("", "graph"), ("", "init"), ("", "convergence"), ("", "runtime"),
          ("", "channel"), ("", "events"), ("", "formation"), ("", "splay"), ("", "sensing"), ("", "recording"),
          ("[graph]", "schedule"),
          ("[channel]", "links")}


def _default(field: msgspec.structs.FieldInfo):
    if field.default is not msgspec.NODEFAULT:
        return field.default
    if field.default_factory is not msgspec.NODEFAULT:
        return field.default_factory()
    return REQUIRED


def _parse_default(text: str):
    text = text.split(":")[0].split(";")[0].strip()
    if "required" in text:
        return REQUIRED
    text = text.strip("`")
    if text == "none":
        return None
    if text in ("true", "false"):
        return text == "true"
    if text == "[]":
        return []
    if text.startswith('"'):
        return text.strip('"')
    return float(text)


def _final_group(cell: str) -> str | None:
    """The text of the parenthesised group a cell ends with: its default(s)."""
    if not cell.endswith(")"):
        return None
    depth = 0
    for i in range(len(cell) - 1, -1, -1):
        depth += {")": 1, "(": -1}.get(cell[i], 0)
        if depth == 0:
            return cell[i + 1:-1]
    return None


def _scenario_rows() -> list[tuple[str, list[str], str]]:
    """(table, field names, meaning) for every row of the scenario reference."""
    rows = []
    for first, meaning in _table_rows(_section(SCENARIOS.read_text(), "## Field reference")):
        table = next((t for t in sorted(TABLES, key=len, reverse=True) if t and first.startswith(f"`{t}`")), "")
        names = re.findall(r"`([A-Za-z_]\w*)`", first[len(table) + 2 if table else 0:])
        rows.append((table, names, meaning))
    return rows


def _documented_defaults() -> dict[tuple[str, str], object]:
    found = {}
    for table, names, meaning in _scenario_rows():
        group = _final_group(meaning)
        parts = [] if group is None else group.split(", ")
        for i, name in enumerate(names):
            inline = re.search(rf"`{name}` \(([^()]*)\)", meaning)
            if inline:
                found[(table, name)] = _parse_default(inline.group(1))
            elif len(parts) == len(names):
                found[(table, name)] = _parse_default(parts[i])
            elif group is not None:
                found[(table, name)] = _parse_default(group)
        # fields described inline in a row (burst's): `loss_good` (0.0)
        for name, value in re.findall(r"`(\w+)` \(([^()]*)\)", meaning):
            found.setdefault((f"{table}.inline", name), value)
    return found


def test_the_scenario_table_names_only_real_fields():
    for table, names, _ in _scenario_rows():
        fields = set(TABLES[table].__struct_fields__)
        assert names and set(names) <= fields, (table, names)


def test_the_scenario_table_gives_every_field_and_the_default_the_code_has():
    documented = _documented_defaults()
    missing, wrong = [], []
    for table, cls in TABLES.items():
        own = {f.name: f for f in msgspec.structs.fields(cls)}
        if cls is LinkOverrideSpec:  # the rest are [channel]'s fields, documented there
            own = {n: f for n, f in own.items() if n not in LinkChannelSpec.__struct_fields__}
        for name, field in own.items():
            if (table, name) in NESTED:
                continue
            if (table, name) not in documented:
                missing.append(f"{table} {name}".strip())
            elif documented[(table, name)] != _default(field):
                wrong.append(f"{table} {name}: docs {documented[(table, name)]!r}, code {_default(field)!r}")
    burst = next(meaning for table, names, meaning in _scenario_rows() if names == ["burst"])
    for field in msgspec.structs.fields(BurstSpec):  # inside the [channel] burst row
        if f"`{field.name}`" not in burst:
            missing.append(f"[channel] burst.{field.name}")
        inline = documented.get(("[channel].inline", field.name))
        got = REQUIRED if inline is None else _parse_default(inline)
        if got != _default(field):
            wrong.append(f"[channel] burst.{field.name}: docs {got!r}, code {_default(field)!r}")
    assert not missing, f"fields missing from the scenario table of docs/scenarios.md: {missing}"
    assert not wrong, f"defaults that differ from swarm/_scenario.py: {wrong}"
