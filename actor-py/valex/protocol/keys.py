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


def env(run: str, name: str, client: str, op: str) -> str:
    """One client's endpoints: ``valex/<run>/env/<name>/client/<client>/{spec,reset,step,close}``
    (a subtree per client: the ACL gives a certificate only its own, the server ties a session to
    the client whose keys opened it)."""
    return f"valex/{run}/env/{name}/client/{client}/{op}"


def env_session(run: str, name: str, client: str, way: str, session: int) -> str:
    """A session's fast-path keys, in its client's subtree:
    ``valex/<run>/env/<name>/client/<client>/{act,obs}/<session as 16 hex digits>``."""
    return f"valex/{run}/env/{name}/client/{client}/{way}/{session:016x}"


def env_clients(run: str, name: str) -> str:
    """Every client's subtree, as the server declares it: ``valex/<run>/env/<name>/client``."""
    return f"valex/{run}/env/{name}/client"


def env_alive(run: str, name: str) -> str:
    return f"valex/{run}/env/{name}/alive"  # the env server's liveliness token
