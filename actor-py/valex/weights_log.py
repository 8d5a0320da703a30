"""``valex-actor --weights-log FILE``: one line ``<version> <unix seconds>`` per Weights publication,
stamped in zenoh's callback as the sample arrives — before the actor's own poll, decode and policy
build — so that against the learner's publication stamp (`RUST_LOG=valex_learner::broadcast=debug`)
it measures the network's broadcast latency (bench/perf/scaling.py). Off by default; costs one extra
local subscription. Wall clocks must agree: hosts on one machine (deploy/multihost) share one."""

from __future__ import annotations

import struct
import time

from .protocol import keys

_VERSION = struct.Struct("<Q")  # Weights body starts with its version (protocol/README.md), after the 8-byte header


class WeightsLog:
    def __init__(self, session, run: str, path: str):
        # Open for the log's life: close() shuts it, after the subscriber that writes to it.
        self._out = open(path, "a", buffering=1)  # noqa: SIM115
        self._sub = session.declare_subscriber(keys.weights(run), self._on_sample)

    def _on_sample(self, sample) -> None:
        now = time.time()
        payload = sample.payload.to_bytes()
        if len(payload) >= 16:  # a malformed message is the actor's main subscriber's to report
            self._out.write(f"{_VERSION.unpack_from(payload, 8)[0]} {now:.6f}\n")

    def close(self) -> None:
        self._sub.undeclare()
        self._out.close()
