"""Key expressions and messages of a run (msgspec, msgpack, HMAC-signed), with strict counted decoding."""

from swarm._channels import Channel, channels_for
from swarm._keys import Keys, format_block, parse_block
from swarm._liveness import AgentTokens, agent_token_ids, agents_of_token
from swarm._secret import SECRET_ENV, SecretError, new_secret, parse_secret, run_secret
from swarm._wire import (
    SCHEMA_VERSION,
    AnyMsg,
    CmdRows,
    Cmds,
    Control,
    Event,
    Fault,
    LinkStats,
    PoseRows,
    Poses,
    Sensed,
    SensedRows,
    StateRows,
    States,
    TruthRows,
    WorldTick,
    flat,
)

__all__ = [
    "SCHEMA_VERSION",
    "SECRET_ENV",
    "AgentTokens",
    "AnyMsg",
    "Channel",
    "CmdRows",
    "Cmds",
    "Control",
    "Event",
    "Fault",
    "Keys",
    "LinkStats",
    "PoseRows",
    "Poses",
    "SecretError",
    "Sensed",
    "SensedRows",
    "StateRows",
    "States",
    "TruthRows",
    "WorldTick",
    "agent_token_ids",
    "agents_of_token",
    "channels_for",
    "flat",
    "format_block",
    "new_secret",
    "parse_block",
    "parse_secret",
    "run_secret",
]
