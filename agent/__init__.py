"""The agent node: one robot's controller (or a block of them), talking to its peers and the world over a bus
(zenoh in a process of its own, memory in a test). Its control is a pure block controller (`BlockController`),
which the reference swarm runs too."""

from agent._block import BlockController
from agent._node import AgentNode, parse_ids, run_agent
from agent._step import NonFiniteStateError, Step

__all__ = ["AgentNode", "BlockController", "NonFiniteStateError", "Step", "parse_ids", "run_agent"]
