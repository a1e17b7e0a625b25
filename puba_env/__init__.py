"""PUBA's environment package: the proxy agent, its physics, data, dynamics model and envs."""

__version__ = "0.1.0"
