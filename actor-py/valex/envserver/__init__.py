"""Gymnasium environments served over zenoh (``valex serve-env``) and their clients
(:class:`RemoteEnv`, ``gymnasium.make("valex/Remote-v0", name=…)``); docs/design.md §4."""

from .client import EnvClient, RemoteEnv, RemoteEnvError, ServerGone

__all__ = ["EnvClient", "RemoteEnv", "RemoteEnvError", "ServerGone"]
