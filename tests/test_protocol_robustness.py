"""Refusals of the Python decoder name what is wrong (the fuzzer is test_protocol_fuzz.py)."""

import numpy as np
import pytest

from valex import protocol as p
from valex.protocol import golden
from valex.protocol.validation import validate


def _rollout():
    return golden.from_json(golden.to_json(golden.samples()[1][1]))


def test_refusals_name_what_is_wrong():
    good = p.encode(golden.samples()[0][1])
    v2 = bytearray(good)  # a version-2 peer's, from before Hello gained `obs_layout`
    v2[4] = 2
    with pytest.raises(p.ProtocolError, match="version 2 is not supported.*version 3") as e:
        p.decode_any(bytes(v2))
    assert e.value.reason == "unsupported_version"
    with pytest.raises(p.ProtocolError, match="expected a Rollout message, got Hello"):
        p.decode(good, p.Rollout)
    with pytest.raises(p.ProtocolError, match="exceeds the limit"):
        p.decode_any(good, limit=16)
    with pytest.raises(p.ProtocolError, match="trailing"):
        p.decode_any(good + b"\0")

    r = _rollout()
    r.rewards = r.rewards.copy()
    r.rewards.ravel()[2] = np.nan
    with pytest.raises(p.ProtocolError, match=r"rewards\[2\] is not finite"):
        p.decode_any(p.encode(r))
    r = _rollout()
    r.final_obs = r.final_obs[:-1]
    with pytest.raises(p.ProtocolError, match="final_obs: expected"):
        validate(r)
    r = _rollout()
    r.terminated = r.terminated.copy()
    r.terminated[0, 0] = 2
    with pytest.raises(p.ProtocolError, match="terminated: element 0 is 2"):
        p.decode_any(p.encode(r))


def test_each_refusal_is_its_named_error_with_the_rust_reason():
    good = p.encode(golden.samples()[0][1])
    r = _rollout()
    r.terminated = r.terminated.copy()
    r.terminated[0, 0] = 2
    v1 = bytearray(good)
    v1[4] = 1
    cases = [
        (lambda: p.decode_any(good, limit=16), p.TooLarge, "too_large"),
        (lambda: p.decode_any(good[:5]), p.ShortHeader, "short_header"),
        (lambda: p.decode_any(b"XXXX" + good[4:]), p.BadMagic, "bad_magic"),
        (lambda: p.decode_any(bytes(v1)), p.UnsupportedVersion, "unsupported_version"),
        (lambda: p.decode_any(good[:6] + b"\xff\x00" + good[8:]), p.UnknownKind, "unknown_kind"),
        (lambda: p.decode(good, p.Rollout), p.WrongKind, "wrong_kind"),
        (lambda: p.decode_any(good + b"\0"), p.Malformed, "malformed"),
        (lambda: p.decode_any(p.encode(r)), p.Invalid, "invalid"),
    ]
    for call, cls, reason in cases:
        with pytest.raises(cls) as e:
            call()
        assert isinstance(e.value, p.ProtocolError) and e.value.reason == reason, (cls, e.value.reason)


def test_a_chunk_without_episode_ends_encodes_its_empty_final_obs():
    r = _rollout()
    r.terminated = np.zeros_like(r.terminated)
    r.truncated = np.zeros_like(r.truncated)
    r.final_obs = np.zeros((0, r.obs_dim), np.float32)
    back = p.decode_any(p.encode(r))
    assert back.final_obs.shape == (0, r.obs_dim)
