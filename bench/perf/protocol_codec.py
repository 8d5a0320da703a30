"""Encode/decode MB/s of a ≈64 KB Rollout in Rust and in Python, one run, side by side.

    .venv/bin/python bench/perf/protocol_codec.py

Writes bench/results/protocol-codec.json. The Rust figure comes from
`cargo run --release -p valex-protocol --example bench_codec` (built first)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

from valex import protocol as p  # noqa: E402


def rollout() -> p.Rollout:
    """The same message as protocol/examples/bench_codec.rs (values differ, layout and size do not)."""
    t, k, d, a = 150, 4, 17, 6
    f = lambda n, s: np.sin(np.arange(n, dtype=np.float32) * 0.37 + s).astype(np.float32)  # noqa: E731
    term = np.zeros(t * k, np.uint8)
    term[100] = 1
    trunc = np.zeros(t * k, np.uint8)
    trunc[401] = 1
    return p.Rollout(
        "bench-actor",
        1,
        0,
        t,
        k,
        d,
        a,
        f((t + 1) * k * d, 0.1).reshape(t + 1, k, d),
        f(t * k * a, 0.2).reshape(t, k, a),
        f(t * k, 0.3).reshape(t, k),
        np.zeros((t, k), np.uint8),
        np.abs(f(t * k, 0.4)).reshape(t, k),
        f(t * k, 0.5).reshape(t, k),
        term.reshape(t, k),
        trunc.reshape(t, k),
        f(2 * d, 0.6).reshape(2, d),
    )


def per_call(fn, min_s: float = 1.0) -> float:
    for _ in range(50):
        fn()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < min_s:
        for _ in range(50):
            fn()
        n += 50
    return (time.perf_counter() - start) / n


def main():
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "valex-protocol", "--example", "bench_codec"], cwd=ROOT, check=True
    )
    rust = json.loads(
        subprocess.run(
            [str(ROOT / "target/release/examples/bench_codec")], capture_output=True, text=True, check=True
        ).stdout
    )
    msg = rollout()
    raw = p.encode(msg)
    enc = per_call(lambda: p.encode(msg))
    dec = per_call(lambda: p.decode(raw, p.Rollout))
    mb = len(raw) / 1e6
    figures = {
        "message_bytes": len(raw),
        "rust_encode_mbps": rust["encode_mbps"],
        "rust_decode_mbps": rust["decode_mbps"],
        "py_encode_mbps": round(mb / enc, 1),
        "py_decode_mbps": round(mb / dec, 1),
        "py_encode_us": round(enc * 1e6, 1),
        "py_decode_us": round(dec * 1e6, 1),
    }
    assert rust["bytes"] == len(raw), (rust["bytes"], len(raw))
    write_result(
        "protocol-codec",
        figures,
        "Rollout T=150 K=4 obs 17 act 6, 2 episode ends. Decode includes validation (shapes, finiteness); "
        "Python decode returns zero-copy numpy views, Rust decode copies into Vecs.",
    )


if __name__ == "__main__":
    main()
