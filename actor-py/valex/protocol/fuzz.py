"""The deterministic mutational fuzzer of ``protocol/src/fuzz.rs``, byte for byte, over
:func:`decode_any`: case ``i`` of seed ``s`` is the same input on both sides, so the two decoders
can be compared case by case (equal digests = equal outcomes on every case).

    python -m valex.protocol.fuzz --cases 1000000 [--seed 1] [--start 0] [--corpus DIR ...]

Prints one JSON report. A finding is any exception other than :class:`ProtocolError`
(``crash``) or an accepted input that does not re-encode to itself (``noncanonical``); a case
stuck for 10 s makes the run exit, naming it (a hang).
"""

from __future__ import annotations

import argparse
import collections
import faulthandler
import json
import struct
import sys
import time
from pathlib import Path

import numpy as np

from .codec import decode_any, encode
from .errors import ProtocolError
from .types import HEADER_LEN

MUTATORS = (
    "bit_flip",
    "byte_set",
    "truncate",
    "extend",
    "length_field",
    "u32_field",
    "float_poison",
    "splice",
    "delete_range",
    "duplicate_range",
    "header",
    "random",
)
FINDINGS = ("crash", "noncanonical")
_M64 = (1 << 64) - 1
_FNV_OFFSET, _FNV_PRIME = 0xCBF29CE484222325, 0x100000001B3


class Rng:
    """SplitMix64, as in Rust (``Rng::for_case``)."""

    def __init__(self, seed: int, case: int):
        self.s = (seed ^ (case * 0xD1B54A32D192ED03)) & _M64

    def next(self) -> int:
        self.s = (self.s + 0x9E3779B97F4A7C15) & _M64
        z = self.s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
        return z ^ (z >> 31)

    def below(self, n: int) -> int:
        return self.next() % n

    def byte(self) -> int:
        return self.next() & 0xFF

    def bytes(self, n: int) -> bytes:
        """``n`` calls of :meth:`byte` at once (numpy's uint64 arithmetic wraps as Rust's does)."""
        if n == 0:
            return b""
        with np.errstate(over="ignore"):
            z = np.uint64(self.s) + np.uint64(0x9E3779B97F4A7C15) * np.arange(1, n + 1, dtype=np.uint64)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z ^= z >> np.uint64(31)
        self.s = (self.s + 0x9E3779B97F4A7C15 * n) & _M64
        return z.astype(np.uint8).tobytes()


def golden_dirs() -> list:
    root = Path(__file__).resolve().parents[3] / "tests" / "golden"
    return [root / "rust", root / "py"]


def load_corpus(dirs) -> list:
    """Every ``*.bin`` under each directory, directories in order, files by name (as in Rust)."""
    return [p.read_bytes() for d in dirs for p in sorted(Path(d).glob("*.bin"))]


def _u64(b, i) -> int:
    return int.from_bytes(b[i : i + 8], "little")


def _length_spots(b: bytearray) -> np.ndarray:
    """Offsets after the header of every u64 no larger than the message: plausible length prefixes."""
    count = len(b) - 7 - HEADER_LEN
    if count <= 0:
        return np.zeros(0, np.int64)
    every = np.ndarray((count,), dtype="<u8", buffer=bytes(b), offset=HEADER_LEN, strides=(1,))
    return np.flatnonzero(every <= len(b)) + HEADER_LEN


def case(corpus: list, seed: int, i: int):
    """Case ``i``: its bytes and the indices of the mutators applied."""
    rng = Rng(seed, i)
    b = bytearray(corpus[rng.below(len(corpus))])
    applied = []
    for _ in range(1 + rng.below(3)):
        m = rng.below(len(MUTATORS))
        b = _mutate(m, b, corpus, rng)
        applied.append(m)
    return bytes(b), applied


def _mutate(m: int, b: bytearray, corpus: list, rng: Rng) -> bytearray:
    return _MUTATE[m](b, corpus, rng)


# One function per mutator, MUTATORS' names: each draws from ``rng`` in the order fuzz.rs does, and
# one that does not apply to ``b`` (too short) returns it as it is, drawing nothing.


def _bit_flip(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    for _ in range(1 + rng.below(8)):
        if b:
            i = rng.below(len(b))
            b[i] ^= 1 << rng.below(8)
    return b


def _byte_set(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    for _ in range(1 + rng.below(4)):
        if b:
            i = rng.below(len(b))
            c = rng.below(6)
            b[i] = rng.byte() if c == 5 else (0x00, 0x01, 0x7F, 0x80, 0xFF)[c]
    return b


def _truncate(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    if b:
        del b[rng.below(len(b)) :]
    return b


def _extend(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    b += rng.bytes(1 + rng.below(32))
    return b


def _length_field(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    spots = _length_spots(b)
    if spots.size:
        i = int(spots[rng.below(spots.size)])
        v = _u64(b, i)
        c = rng.below(8)
        if c < 6:
            new = (0, v + 1, v - 1, v * 2, _M64, 1 << 32)[c]
        elif c == 6:  # a huge length
            new = (1 << 62) | (rng.next() >> 2)
        else:  # what is left of the message from here
            new = len(b) - i
        b[i : i + 8] = (new & _M64).to_bytes(8, "little")
    return b


def _u32_field(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    n = len(b)
    if n >= 4:
        i = rng.below(n - 3)
        c = rng.below(7)
        v = rng.next() & 0xFFFFFFFF if c == 6 else (0, 1, 2, 0xFFFFFFFF, 0x80000000, 0x10000)[c]
        b[i : i + 4] = v.to_bytes(4, "little")
    return b


def _float_poison(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    n = len(b)
    if n >= 4:
        c = rng.below(7)
        if c == 6 and n >= 8:
            i = rng.below(n - 7)
            b[i : i + 8] = struct.pack("<d", float("nan"))
        elif c < 6:
            i = rng.below(n - 3)
            bits = (0x7FC00000, 0x7F800000, 0xFF800000, 0x80000000, 0x00000001, 0x7F7FFFFF)[c]
            b[i : i + 4] = bits.to_bytes(4, "little")
    return b


def _splice(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    other = corpus[rng.below(len(corpus))]
    cut = rng.below(len(b) + 1)
    frm = rng.below(len(other) + 1)
    return b[:cut] + other[frm:]


def _delete_range(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    n = len(b)
    if n > 0:
        a = rng.below(n)
        k = 1 + rng.below(min(n - a, 64))
        del b[a : a + k]
    return b


def _duplicate_range(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    n = len(b)
    if n > 0:
        a = rng.below(n)
        k = 1 + rng.below(min(n - a, 64))
        at = rng.below(n + 1)
        b[at:at] = b[a : a + k]
    return b


def _header(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    if len(b) >= HEADER_LEN:
        c = rng.below(3)
        if c == 0:
            b[4:6] = rng.below(4).to_bytes(2, "little")
        elif c == 1:
            b[6:8] = rng.below(10).to_bytes(2, "little")
        else:
            i = rng.below(4)
            b[i] = rng.byte()
    return b


def _random(b: bytearray, corpus: list, rng: Rng) -> bytearray:
    keep = rng.below(2) == 0 and len(b) >= HEADER_LEN
    k = rng.below(512)
    return (bytearray(b[:HEADER_LEN]) if keep else bytearray()) + rng.bytes(k)


_MUTATE = (
    _bit_flip,
    _byte_set,
    _truncate,
    _extend,
    _length_field,
    _u32_field,
    _float_poison,
    _splice,
    _delete_range,
    _duplicate_range,
    _header,
    _random,
)


def outcome(raw: bytes) -> str:
    """``ok``, a :class:`ProtocolError` reason, or a finding."""
    try:
        msg = decode_any(raw)
    except ProtocolError as e:
        return e.reason
    except Exception:  # noqa: BLE001 - any other exception is exactly what the fuzzer looks for
        return "crash"
    return "ok" if encode(msg) == raw else "noncanonical"


def _fnv(s: str) -> int:
    h = _FNV_OFFSET
    for c in s.encode():
        h = ((h ^ c) * _FNV_PRIME) & _M64
    return h


def run(corpus: list, seed: int, start: int, cases: int, hang_s: float = 10.0) -> dict:
    """Cases ``start .. start + cases``; the report of ``protocol/examples/fuzz.rs``."""
    by_outcome: collections.Counter[str] = collections.Counter()
    by_mutator: collections.Counter[str] = collections.Counter()
    findings: list[dict] = []
    hashes: dict[str, int] = {}
    digest = 0
    slowest = (0.0, start)
    t0 = time.perf_counter()
    for i in range(start, start + cases):
        if (i - start) % 10_000 == 0:
            faulthandler.dump_traceback_later(hang_s, exit=True)  # re-armed: fires only if stuck
        c0 = time.perf_counter()
        raw, applied = case(corpus, seed, i)
        o = outcome(raw)
        took = time.perf_counter() - c0
        if took > slowest[0]:
            slowest = (took, i)
        by_outcome[o] += 1
        for m in applied:
            by_mutator[MUTATORS[m]] += 1
        h = hashes.get(o) or hashes.setdefault(o, _fnv(o))
        digest = ((digest ^ h) * _FNV_PRIME) & _M64
        if o in FINDINGS and len(findings) < 100:
            findings.append({"case": i, "outcome": o})
    faulthandler.cancel_dump_traceback_later()
    seconds = time.perf_counter() - t0
    return {
        "decoder": "python",
        "seed": seed,
        "start": start,
        "cases": cases,
        "corpus_files": len(corpus),
        "seconds": seconds,
        "inputs_per_s": cases / seconds,
        "by_outcome": dict(sorted(by_outcome.items())),
        "by_mutator": dict(sorted(by_mutator.items())),
        "findings": findings,
        "crashes": sum(by_outcome[f] for f in FINDINGS),
        "digest": f"{digest:016x}",
        "slowest_case": {"case": slowest[1], "us": slowest[0] * 1e6},
    }


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m valex.protocol.fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--corpus", nargs="*", type=Path, help="directories of *.bin (default tests/golden/rust, py)")
    ap.add_argument("--show", type=int, help="print one case (mutators, outcome, bytes) instead")
    a = ap.parse_args(argv)
    corpus = load_corpus(a.corpus or golden_dirs())
    if a.show is not None:
        raw, applied = case(corpus, a.seed, a.show)
        print(
            json.dumps(
                {"case": a.show, "hex": raw.hex(), "mutators": [MUTATORS[m] for m in applied], "outcome": outcome(raw)},
                sort_keys=True,
            )
        )
        return
    print(json.dumps(run(corpus, a.seed, a.start, a.cases), sort_keys=True))


if __name__ == "__main__":
    sys.exit(main())
