"""The `swarm` command line.

Subcommands import their process shells lazily, so `swarm scenarios` or `swarm reference` never load zenoh
or rerun.
"""

from __future__ import annotations

import argparse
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
    from sim_world import run_reference
    from swarm.report import convergence_report
    from swarm.scenario import load_scenario

    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("runs") / f"reference-{sc.name}"
    traj = run_reference(sc, progress=_progress_bar(f"reference {sc.name}"))
    path = traj.save(out / "trajectory.npz")
    report = convergence_report(sc, traj)
    print(report.text)
    print(f"wrote {path}")
    return 0 if report.coordinated else 1


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm", description="lieswarm: coordinated motion on Lie groups")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("reference", help="run the in-process reference swarm and write trajectory.npz")
    s.add_argument("scenario", help="a TOML file or a built-in scenario name (see `swarm scenarios`)")
    s.add_argument("--out", help="output directory (default runs/reference-<name>/)")
    s.set_defaults(func=_cmd_reference)
    return p


def main(argv: list[str] | None = None) -> int:
    from swarm.scenario import ScenarioError

    args = _build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"swarm: scenario error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
