"""The `swarm` command line."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    del argv
    print("swarm: not yet implemented", file=sys.stderr)
    return 2
