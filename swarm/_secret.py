"""The run secret: where a process gets it, how it is written, and how a new one is made.

Every process of a run signs and checks its messages with one shared secret (swarm/_channels.py). The coordinator
makes one (`new_secret`) and passes it to its children in $LIESWARM_SECRET; a process reads it from there
(`run_secret`), a tool from a run's run.json (`parse_secret`). Hex, at least 16 bytes; "" turns authentication
off, deliberately.
"""

from __future__ import annotations

import os
import secrets

__all__ = ["SecretError", "new_secret", "parse_secret", "run_secret"]

SECRET_ENV = "LIESWARM_SECRET"


class SecretError(RuntimeError):
    """The run secret is missing or malformed: the process cannot take part in the run."""


def new_secret() -> str:
    return secrets.token_hex(32)


def run_secret(*, required: bool = True) -> bytes | None:
    """The run secret from $LIESWARM_SECRET (hex). The coordinator sets it for its children; set it yourself
    on every host of a multi-host run. An empty value turns authentication off, deliberately."""
    value = os.environ.get(SECRET_ENV)
    if value is None:
        if required:
            raise SecretError(f"${SECRET_ENV} is not set: every process of a run needs the run secret (swarm run "
                               "sets it for its children; for other hosts copy it from runs/<run-id>/run.json)")
        return None
    return parse_secret(value, source=f"${SECRET_ENV}")


def parse_secret(value: str, *, source: str) -> bytes | None:
    """A run secret written as hex (at least 32 digits, 16 bytes); "" turns authentication off, deliberately.
    `source` names where the value came from (the variable, a run.json) in the one-line error."""
    if value == "":
        return None
    how = "e.g. python -c 'import secrets; print(secrets.token_hex(32))'"
    try:
        secret = bytes.fromhex(value)
    except ValueError:
        raise SecretError(f"{source} must be the run secret as hex digits (0-9, a-f; at least 32), {how}; "
                          f"got {len(value)} characters that are not hex") from None
    if len(secret) < 16:
        raise SecretError(f"{source} must be at least 16 bytes (32 hex digits), got {len(secret)} bytes; {how}")
    return secret
