"""Zenoh key expressions, as in the Rust ``valex_protocol::keys``."""

import re

from .errors import ProtocolError

_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,128}")


def check_name(what: str, name: str) -> str:
    """Run and actor names are one key chunk: no wildcard or '/' can be injected."""
    # A run's name is also its folder under runs/: "." and ".." would be runs/ or its parent.
    if not _NAME.fullmatch(name) or name in (".", ".."):
        raise ProtocolError(
            "invalid", f"{what}: {name!r} must be 1-128 characters of A-Z a-z 0-9 _ - ., and not . or .."
        )
    return name


def hello(run: str, actor: str) -> str:
    return f"valex/{run}/hello/{actor}"


def rollout(run: str, actor: str) -> str:
    return f"valex/{run}/rollout/{actor}"


def episode(run: str, actor: str) -> str:
    return f"valex/{run}/episode/{actor}"


def alive(run: str, actor: str) -> str:
    return f"valex/{run}/alive/{actor}"


def learner(run: str) -> str:
    return f"valex/{run}/learner"  # the learner's liveliness token


def weights(run: str) -> str:
    return f"valex/{run}/weights"


def control(run: str) -> str:
    return f"valex/{run}/control"


def env(run: str, name: str, op: str) -> str:
    return f"valex/{run}/env/{name}/{op}"


def env_session(run: str, name: str, way: str, session: int) -> str:
    """A session's fast-path keys: ``valex/<run>/env/<name>/{act,obs}/<session as 16 hex digits>``."""
    return f"valex/{run}/env/{name}/{way}/{session:016x}"


def env_alive(run: str, name: str) -> str:
    return f"valex/{run}/env/{name}/alive"  # the env server's liveliness token
