"""The straight-line codecs of EnvAct and EnvActed (valex.protocol.codec) against the generic one:
the same bytes out, and for any input the same message or the same refusal."""

import numpy as np
import pytest

from valex import protocol as p
from valex.protocol import codec, fastpath, fuzz, golden


def _outcome(decode, raw):
    try:
        msg = decode(raw)
    except p.ProtocolError as e:
        return e.reason, str(e)
    return golden.to_json(msg), [(f, getattr(msg, f).shape) for f in ("obs", "final_obs") if hasattr(msg, f)]


def _generic(raw):
    return codec._decode_generic(memoryview(raw).cast("B"))


def _messages(rng):
    for k, obs_size in [(1, 2), (3, 11), (2, 0), (70, 1)]:
        term = (rng.random(k) < 0.3).astype(np.uint8)
        trunc = (rng.random(k) < 0.2).astype(np.uint8)
        ended = int(np.count_nonzero(term | trunc))
        infos = ["{}" if i % 2 else '{"x": 1.5, "é": "ü"}' for i in range(k)]
        obs = rng.normal(size=(k, obs_size))
        for final in (np.zeros((0, obs_size)), rng.normal(size=(ended, obs_size))):
            yield p.EnvActed(7, k, obs_size, obs, rng.normal(size=k), term, trunc, infos, final)
        for reset in (np.zeros(0, np.uint8), (rng.random(k) < 0.5).astype(np.uint8)):
            yield p.EnvAct(2**63 + 5, 9, reset, bool(k % 2), rng.normal(size=(k, 3)))


def test_fast_codecs_write_and_read_what_the_generic_one_does():
    rng = np.random.default_rng(0)
    for msg in _messages(rng):
        raw = p.encode(msg)
        assert raw == codec._encode_generic(msg)
        assert _outcome(p.decode_any, raw) == _outcome(_generic, raw)
        assert type(p.decode_any(raw)) is type(msg)


@pytest.fixture(scope="module")
def corpus():
    rng = np.random.default_rng(1)
    return fuzz.load_corpus(fuzz.golden_dirs()) + [p.encode(m) for m in _messages(rng)]


def test_mutated_env_steps_decode_or_fail_as_with_the_generic_codec(corpus):
    prefixes = set(fastpath.FAST_DECODE)
    checked = 0
    for i in range(60_000):
        raw = bytes(fuzz.case(corpus, 0xFA57, i)[0])
        if raw[:12] not in prefixes:
            continue
        checked += 1
        assert _outcome(p.decode_any, raw) == _outcome(_generic, raw), i
        fields = fastpath.act_fields(raw)  # the server's usual step: an EnvAct's fields or None
        try:
            msg = _generic(raw)
        except p.ProtocolError:
            msg = None
        if isinstance(msg, p.EnvAct):
            assert fields is not None and fields[:2] == (msg.session, msg.seq), i
            assert fields[2:4] == (msg.reset.size, msg.autoreset) and np.array_equal(fields[4], msg.actions), i
        else:
            assert fields is None, i
    assert checked > 2000
