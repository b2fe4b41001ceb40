"""Stand-in for `habitat_sim.agent` (habitat-sim 0.2.5 `src_python/habitat_sim/agent/`)."""

from .agent import ActionSpec, Agent, AgentConfiguration, AgentState, SixDOFPose

__all__ = ["ActionSpec", "Agent", "AgentConfiguration", "AgentState", "SixDOFPose"]
