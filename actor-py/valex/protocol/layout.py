"""Hello's ``obs_layout``, parsed as ``protocol/src/layout.rs`` parses it (the format is
documented there; :func:`valex.envs.obs_layout` writes it)."""

from __future__ import annotations

import re

_NAME = re.compile(r"[A-Za-z0-9_%-]+")


def parse(layout: str) -> list:
    """``[(path, shape), ...]`` of a layout string, in flatten order (``[]`` for a Box's ``""``);
    ``ValueError`` saying why it is not one."""
    if not layout:
        return []
    leaves = []
    for entry in layout.split(","):
        path, colon, dims = entry.rpartition(":")
        if not colon:
            raise ValueError(f"{entry!r} is not path:shape")
        if not all(_NAME.fullmatch(name) for name in path.split(".")):
            raise ValueError(f"{path!r}: a path is names of A-Z a-z 0-9 _ - %XX joined by '.'")
        if dims and not all(d.isascii() and d.isdigit() for d in dims.split("x")):
            raise ValueError(f"{entry!r}: shape {dims!r} is not dims joined by 'x'")
        leaves.append((path, tuple(int(d) for d in dims.split("x")) if dims else ()))
    return leaves


def size(layout: str):
    """The flat observation size a layout describes (None for a Box's ``""``)."""
    leaves = parse(layout)
    if not leaves:
        return None
    total = 0
    for _, shape in leaves:
        n = 1
        for d in shape:
            n *= d
        total += n
    return total
