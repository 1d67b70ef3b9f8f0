"""The agent process: one robot's controller, talking to its peers and the world over zenoh."""

from agent._process import AgentProcess, run_agent

__all__ = ["AgentProcess", "run_agent"]
