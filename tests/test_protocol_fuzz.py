"""The deterministic fuzzer (valex.protocol.fuzz, the mirror of protocol/src/fuzz.rs) on the
Python decoder: a short run with no finding, and the two decoders agreeing case by case on the
same inputs. The recorded 10M-input campaign is bench/results/fuzz.json (bench/ops/fuzz.py)."""

import json
import os
import subprocess
from pathlib import Path

import pytest

from valex.protocol import fuzz

ROOT = Path(__file__).resolve().parent.parent
RUST_FUZZ = Path(os.environ.get("VALEX_FUZZ_BIN", ROOT / "target" / "release" / "examples" / "fuzz"))


@pytest.fixture(scope="module")
def corpus():
    c = fuzz.load_corpus(fuzz.golden_dirs())
    assert len(c) >= 10, f"golden corpus missing: {len(c)} files"
    return c


def test_100k_mutated_messages_give_no_finding(corpus):
    report = fuzz.run(corpus, 0x5EED, 0, 100_000)
    assert report["findings"] == [], "rebuild with `python -m valex.protocol.fuzz --seed 24301 --show CASE`"
    for reason in (
        "ok",
        "short_header",
        "bad_magic",
        "unsupported_version",
        "unknown_kind",
        "malformed",
        "shape",
        "non_finite",
        "invalid",
    ):
        assert report["by_outcome"].get(reason, 0) > 0, report["by_outcome"]
    assert set(report["by_mutator"]) == set(fuzz.MUTATORS)


def test_rust_and_python_decoders_agree_on_every_case(corpus):
    """Same seed, same cases, same bytes: every case must give the same outcome on both sides."""
    if not RUST_FUZZ.exists():
        pytest.fail(f"{RUST_FUZZ} is missing: `cargo test --release` (or `cargo build --release --examples`) builds it")
    start, cases = 3_000_000, 30_000  # a range the short runs above do not cover
    rust = json.loads(
        subprocess.run(
            [str(RUST_FUZZ), "--seed", "11", "--start", str(start), "--cases", str(cases)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    py = fuzz.run(corpus, 11, start, cases)
    assert rust["corpus_files"] == len(corpus)
    assert rust["by_mutator"] == py["by_mutator"], "the generators differ"
    assert rust["by_outcome"] == py["by_outcome"]
    assert rust["digest"] == py["digest"]


def test_the_harness_reports_crashes_and_rebuilds_cases(monkeypatch, corpus):
    assert fuzz.case(corpus, 7, 42) == fuzz.case(corpus, 7, 42)
    assert fuzz.case(corpus, 7, 42)[0] != fuzz.case(corpus, 7, 43)[0]

    def broken(raw):
        raise IndexError("a decoder bug")

    monkeypatch.setattr(fuzz, "decode_any", broken)
    assert fuzz.outcome(b"VALX") == "crash"
