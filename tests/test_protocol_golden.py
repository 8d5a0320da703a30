"""Golden vectors, both directions: Rust-written messages decode to the values in their JSON and
re-encode byte-for-byte; the committed Python-written files match what the Python side writes now."""

import json

import numpy as np
import pytest
from conftest import GOLDEN

from valex import protocol as p
from valex.protocol import golden

RUST_NAMES = sorted(f.stem for f in (GOLDEN / "rust").glob("*.bin"))


def test_rust_golden_covers_every_kind():
    kinds = {p.peek_header((GOLDEN / "rust" / f"{n}.bin").read_bytes()) for n in RUST_NAMES}
    assert kinds == set(p.Kind)


@pytest.mark.parametrize("name", RUST_NAMES)
def test_rust_message_decodes_to_its_json_and_reencodes_identically(name):
    raw = (GOLDEN / "rust" / f"{name}.bin").read_bytes()
    expected = json.loads((GOLDEN / "rust" / f"{name}.json").read_text())
    msg = p.decode_any(raw)
    # Both sides as float32: the JSON holds f32 values in shortest decimal form.
    assert golden.to_json(msg) == golden.to_json(golden.from_json(expected))
    assert p.encode(msg) == raw
    assert p.encode(golden.from_json(expected)) == raw


@pytest.mark.parametrize("name,msg", golden.samples())
def test_python_golden_files_are_current(name, msg):
    assert (GOLDEN / "py" / f"{name}.bin").read_bytes() == p.encode(msg), (
        "stale: run `python -m valex.protocol.golden tests/golden/py`"
    )
    assert json.loads((GOLDEN / "py" / f"{name}.json").read_text()) == golden.to_json(msg)


def test_python_golden_covers_every_kind():
    assert {msg.KIND for _, msg in golden.samples()} == set(p.Kind)


def test_decoded_arrays_are_zero_copy_views():
    raw = (GOLDEN / "rust" / "rollout.bin").read_bytes()
    msg = p.decode(raw, p.Rollout)
    assert msg.obs.shape == (msg.t + 1, msg.k, msg.obs_dim)
    assert not msg.obs.flags.owndata and not msg.obs.flags.writeable
    assert msg.final_obs.shape == (int(np.count_nonzero(msg.terminated | msg.truncated)), msg.obs_dim)
