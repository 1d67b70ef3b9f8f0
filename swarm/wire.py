"""Key expressions and messages of a run (msgspec, msgpack, HMAC-signed), with strict counted decoding."""

from swarm._wire import (
    SCHEMA_VERSION,
    SECRET_ENV,
    Channel,
    Cmd,
    Control,
    Event,
    Fault,
    Keys,
    Pose,
    SecretError,
    State,
    WorldTick,
    channels_for,
    flat,
    new_secret,
    run_secret,
)

__all__ = [
    "SCHEMA_VERSION",
    "SECRET_ENV",
    "Channel",
    "Cmd",
    "Control",
    "Event",
    "Fault",
    "Keys",
    "Pose",
    "SecretError",
    "State",
    "WorldTick",
    "channels_for",
    "flat",
    "new_secret",
    "run_secret",
]
