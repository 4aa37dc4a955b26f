"""The PPO docking agent: training (Stable-Baselines3) and weights-only inference."""

from dockxai.agent.policy import DEFAULT_AGENT, AgentFile, DockingPolicy, PolicyArchitecture, load_policy, save_policy

__all__ = ["DEFAULT_AGENT", "AgentFile", "DockingPolicy", "PolicyArchitecture", "load_policy", "save_policy"]
