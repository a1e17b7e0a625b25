"""PUBA's agents: PPO training and evaluation against the PUBA envs, baselines, and the
shipped pretrained policies (`puba_agents.pretrained("Puba-Reach-v0")`)."""

from puba_agents.policy import NormalizedPolicy
from puba_agents.shipped import pretrained

__all__ = ["NormalizedPolicy", "pretrained"]
