"""``valex serve-env --threads T``: a session's envs stepped on threads of the server's process
(valex/envserver/threads.py) answer exactly as the same envs stepped on the serving thread, and a
failing env or a defect is a clear error, never a hang."""

import threading

import gymnasium as gym
import numpy as np
import pytest
from batch_compare import step_alike

from valex.envserver.batch import EnvBatch, EnvFailure
from valex.envserver.server import EnvServer
from valex.envserver.threads import ThreadBatch


def _pair(env_id, k, threads, **kwargs):
    probe = gym.make(env_id, **kwargs)
    spaces = probe.observation_space, probe.action_space
    probe.close()
    one = EnvBatch([gym.make(env_id, **kwargs) for _ in range(k)], *spaces)
    return one, ThreadBatch([gym.make(env_id, **kwargs) for _ in range(k)], *spaces, threads)


def _share_threads() -> list:
    return [t for t in threading.enumerate() if t.name.startswith("valex-env-share-")]


def test_threads_step_byte_for_byte_as_the_serving_thread():
    """Hopper, 5 envs on 3 threads (shares of 2, 1 and 2): seeded resets, same-step autoresets,
    next-step reset masks and partial resets, reply by reply; every step counts time in the envs."""
    a, b = _pair("Hopper-v5", 5, 3)
    try:
        assert [hi - lo for lo, hi in b.shares] == [2, 1, 2]
        assert len(_share_threads()) == 2, "the first share is the serving thread's"

        def envs_timed():
            assert b.step_s > 0.0
            b.step_s = 0.0

        step_alike(a, b, 3, after_step=envs_timed)
    finally:
        a.close()
        b.close()
    assert not _share_threads(), "close ends the threads"


def test_a_failing_env_is_named_by_its_index_in_the_session_and_the_others_step_on():
    a, b = _pair("failing_env:FailOnSeed-v0", 4, 2, fail_seed=13)
    try:
        for batch in (a, b):
            batch.reset(np.ones(4, bool), 10, None)  # env 3 gets seed 13
            with pytest.raises(EnvFailure, match=r"env 3: step raised RuntimeError: seeded 13") as e:
                batch.step(np.full(4, 0.5), None, False)
            assert e.value.env == 3 and batch.live == [True, True, True, False]
        assert np.array_equal(b.obs[:2], np.full((2, 2), 0.5)), "the other share stepped"
        b.reset(np.array([False, False, False, True]), 0, None)  # a new seed: env 3 steps again
        b.step(np.full(4, 0.25), None, False)
        assert np.array_equal(b.obs, np.full((4, 2), 0.25))
    finally:
        a.close()
        b.close()


def test_a_defect_on_a_share_thread_reaches_the_serving_thread():
    _, b = _pair("Pendulum-v1", 4, 2)
    try:
        b.reset(np.ones(4, bool), 0, None)
        b._shares[1]._step_rows = None  # not callable: a TypeError on the share's thread
        with pytest.raises(TypeError):
            b.step(np.zeros(4), None, False)
        assert len(_share_threads()) == 1, "the thread lives on"
    finally:
        b.close()


def test_thread_counts_are_checked_by_name():
    with pytest.raises(ValueError, match="--threads 0"):
        EnvServer("Pendulum-v1", "p", threads=0)
    with pytest.raises(ValueError, match=r"--threads 2: .*not with --workers \(2\)"):
        EnvServer("Pendulum-v1", "p", threads=2, workers=2)
