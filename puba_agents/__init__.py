"""PUBA's agents: PPO training and evaluation against the PUBA envs, and baselines."""
