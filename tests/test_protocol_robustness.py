"""Hostile bytes into the Python decoder: only ProtocolError, never another exception."""

import collections
import random

import numpy as np
import pytest

from valex import protocol as p
from valex.protocol import golden
from valex.protocol.messages import validate


def _mutations(seed_msgs, n, rng):
    for case in range(n):
        b = bytearray(rng.choice(seed_msgs))
        kind = case % 5
        if kind == 0:
            b = bytearray(rng.randbytes(rng.randrange(256)))
        elif kind == 1:
            for _ in range(1 + rng.randrange(4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif kind == 2:
            del b[rng.randrange(len(b)):]
        elif kind == 3:
            b += rng.randbytes(1 + rng.randrange(16))
        else:
            i = p.HEADER_LEN + rng.randrange(max(1, len(b) - p.HEADER_LEN - 8))
            if i + 8 <= len(b):
                b[i:i + 8] = (rng.getrandbits(64) >> rng.randrange(64)).to_bytes(8, "little")
        yield bytes(b)


def test_100k_hostile_inputs_raise_only_protocol_error():
    seeds = [p.encode(m) for _, m in golden.samples()]
    rng = random.Random(1234)
    reasons = collections.Counter()
    for raw in _mutations(seeds, 100_000, rng):
        try:
            msg = p.decode_any(raw)
        except p.ProtocolError as e:
            reasons[e.reason] += 1
        else:
            assert p.encode(msg) == raw  # accepted bytes are canonical
    for r in ("short_header", "bad_magic", "malformed", "shape", "invalid"):
        assert reasons[r] > 0, reasons


def _rollout():
    return golden.from_json(golden.to_json(golden.samples()[1][1]))


def test_refusals_name_what_is_wrong():
    good = p.encode(golden.samples()[0][1])
    v2 = bytearray(good); v2[4] = 2
    with pytest.raises(p.ProtocolError, match="version 2 is not supported.*version 1") as e:
        p.decode_any(bytes(v2))
    assert e.value.reason == "unsupported_version"
    with pytest.raises(p.ProtocolError, match="expected a Rollout message, got Hello"):
        p.decode(good, p.Rollout)
    with pytest.raises(p.ProtocolError, match="exceeds the limit"):
        p.decode_any(good, limit=16)
    with pytest.raises(p.ProtocolError, match="trailing"):
        p.decode_any(good + b"\0")

    r = _rollout()
    r.rewards = r.rewards.copy(); r.rewards.ravel()[2] = np.nan
    with pytest.raises(p.ProtocolError, match=r"rewards\[2\] is not finite"):
        p.decode_any(p.encode(r))
    r = _rollout(); r.final_obs = r.final_obs[:-1]
    with pytest.raises(p.ProtocolError, match="final_obs: expected"):
        validate(r)
    r = _rollout(); r.terminated = r.terminated.copy(); r.terminated[0, 0] = 2
    with pytest.raises(p.ProtocolError, match="terminated: element 0 is 2"):
        p.decode_any(p.encode(r))


def test_a_chunk_without_episode_ends_encodes_its_empty_final_obs():
    r = _rollout()
    r.terminated = np.zeros_like(r.terminated); r.truncated = np.zeros_like(r.truncated)
    r.final_obs = np.zeros((0, r.obs_dim), np.float32)
    back = p.decode_any(p.encode(r))
    assert back.final_obs.shape == (0, r.obs_dim)
