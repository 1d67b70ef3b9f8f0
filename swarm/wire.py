"""Key expressions and messages of a run (msgspec, msgpack), with strict counted decoding."""

from swarm._wire import (
           SCHEMA_VERSION,
           Channel,
           Cmd,
           Control,
           Event,
           Fault,
           Keys,
           Pose,
           State,
           WorldTick,
           channels_for,
           flat,
)

__all__ = ["SCHEMA_VERSION", "Channel", "Cmd", "Control", "Event", "Fault", "Keys", "Pose", "State", "WorldTick",
           "channels_for", "flat"]
