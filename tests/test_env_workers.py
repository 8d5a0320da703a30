"""``valex serve-env --workers W``: a session's envs stepped by worker processes
(valex/envserver/workers.py) answer exactly as the same envs stepped in the server's process, and
a failing env or a dead worker is a clear error, never a hang."""

import os
import signal
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from batch_compare import step_alike
from served_env import Server

from valex.envserver.batch import EnvBatch, EnvFailure
from valex.envserver.server import EnvServer
from valex.envserver.workers import WorkerBatch


def _pair(env_id, k, workers, **kwargs):
    probe = gym.make(env_id, **kwargs)
    spaces = probe.observation_space, probe.action_space
    probe.close()
    return EnvBatch([gym.make(env_id, **kwargs) for _ in range(k)], *spaces), WorkerBatch(
        env_id, kwargs, k, workers, *spaces
    )


def test_worker_processes_step_byte_for_byte_as_the_servers_own_process():
    """Hopper, 5 envs on 2 workers (shares of 2 and 3): seeded resets, same-step autoresets,
    next-step reset masks and partial resets, reply by reply."""
    a, b = _pair("Hopper-v5", 5, 2)
    try:
        assert [hi - lo for lo, hi, _, _ in b._workers] == [2, 3]
        step_alike(a, b, 3)
    finally:
        a.close()
        procs = b.processes
        b.close()
    assert not any(p.is_alive() for p in procs), "close ends the workers"


def test_a_failing_env_is_named_by_its_index_in_the_session_and_the_others_step_on():
    a, b = _pair("failing_env:FailOnSeed-v0", 4, 2, fail_seed=13)
    try:
        a.reset(np.ones(4, bool), 10, None)  # env 3 gets seed 13
        b.reset(np.ones(4, bool), 10, None)
        for batch in (a, b):
            with pytest.raises(EnvFailure, match=r"env 3: step raised RuntimeError: seeded 13") as e:
                batch.step(np.full(4, 0.5), None, False)
            assert e.value.env == 3 and batch.live == [True, True, True, False]
        b.reset(np.array([False, False, False, True]), 0, None)  # a new seed: env 3 steps again
        b.step(np.full(4, 0.25), None, False)
        assert np.array_equal(b.obs, np.full((4, 2), 0.25))
    finally:
        a.close()
        b.close()


def test_a_dead_worker_fails_the_request_at_once_and_the_session_stays_refused():
    probe = gym.make("Pendulum-v1")
    b = WorkerBatch("Pendulum-v1", {}, 4, 2, probe.observation_space, probe.action_space)
    try:
        b.reset(np.ones(4, bool), 0, None)
        dead = b._workers[1][2]
        os.kill(dead.pid, signal.SIGKILL)
        dead.join(10)
        with pytest.raises(EnvFailure, match=r"worker process of envs 2\.\.3 died \(exit code -9\)"):
            b.step(np.zeros(4), None, False)
        assert b.live[2:] == [False, False]
        with pytest.raises(EnvFailure, match="open a new session"):
            b.step(np.zeros(4), None, False)
    finally:
        b.close()


def test_workers_that_cannot_make_their_envs_refuse_the_open():
    probe = gym.make("Pendulum-v1")
    with pytest.raises(EnvFailure, match=r"making Pendulum-v1 in the worker of envs 0\.\.0: .*no_such_kwarg"):
        WorkerBatch("Pendulum-v1", {"no_such_kwarg": 1}, 2, 2, probe.observation_space, probe.action_space)


def test_a_negative_worker_count_is_refused_by_name():
    with pytest.raises(ValueError, match="--workers -1"):
        EnvServer("Pendulum-v1", "p", workers=-1)


def _children(pid: int) -> set:
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process went meanwhile
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie is gone
    except OSError:
        return True


def test_a_served_session_on_workers_steps_and_a_stopped_server_takes_its_workers_along():
    import valex

    server = Server("Pendulum-v1", "pend", "--num-envs", "4", "--workers", "2")
    venv = None
    try:
        venv = valex.RemoteVectorEnv(4, name="pend", connect=server.endpoint)
        local = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1") for _ in range(4)])
        obs, want = venv.reset(seed=3)[0], local.reset(seed=3)[0]
        assert np.array_equal(obs, want)
        for _ in range(20):
            got, want = venv.step(np.clip(obs[:, :1], -2, 2)), local.step(np.clip(obs[:, :1], -2, 2))
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
            obs = got[0]
        workers = _children(server.proc.pid)
        assert len(workers) >= 2, "two workers (and the shared-memory tracker)"
    finally:
        if venv is not None:
            venv.close()
        log = server.stop()  # returns once the server's stderr closed: every holder exited or is exiting
    assert "on 2 worker processes" in log
    deadline = time.monotonic() + 30
    while not all(_gone(pid) for pid in workers):
        assert time.monotonic() < deadline, "a worker outlived its server"
        time.sleep(0.05)


def test_a_hung_env_on_a_worker_fails_its_session_at_the_step_timeout():
    """The worker of a step that never returns is stopped at --step-timeout: the request fails
    naming the envs, the session stays refused, and a new session steps."""
    probe = gym.make("failing_env:HangOnSeed-v0")
    spaces = probe.observation_space, probe.action_space
    b = WorkerBatch("failing_env:HangOnSeed-v0", {"fail_seed": 13}, 2, 2, *spaces, step_timeout=2.0)
    try:
        b.reset(np.ones(2, bool), 12, None)  # env 1 gets seed 13
        hung = b._workers[1][2]
        with pytest.raises(EnvFailure, match=r"envs 1\.\.1 did not answer within 2 s \(--step-timeout\)"):
            b.step(np.zeros(2), None, False)
        assert not hung.is_alive() and b.live[1] is False
        with pytest.raises(EnvFailure, match="open a new session"):
            b.step(np.zeros(2), None, False)
    finally:
        b.close()
    fresh = WorkerBatch("failing_env:HangOnSeed-v0", {"fail_seed": 13}, 2, 2, *spaces, step_timeout=2.0)
    try:
        fresh.reset(np.ones(2, bool), 0, None)
        fresh.step(np.full(2, 0.5), None, False)
        assert np.array_equal(fresh.obs, np.full((2, 2), 0.5))
    finally:
        fresh.close()


def test_a_hung_env_in_the_servers_own_process_ends_the_server_naming_it():
    """In process the hung step holds zenoh's thread and cannot be stopped: the server exits with
    its code and reason instead of leaving every client waiting, and the client sees it gone."""
    from valex.envserver import ServerGone
    from valex.envserver.serve import EXIT_HUNG

    tests = str(Path(__file__).resolve().parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    server = Server(
        "failing_env:HangOnSeed-v0", "hang", "--step-timeout", "1", "--env-kwargs", '{"fail_seed": 13}', env=env
    )
    try:
        remote = server.env(timeout=120)
        remote.reset(seed=13)
        with pytest.raises((ServerGone, TimeoutError)):
            remote.step(np.zeros(1, np.float32))
        assert server.proc.wait(60) == EXIT_HUNG
        remote.close()
    finally:
        log = server.stop()
    assert "act of client" in log and "more than 1 s (--step-timeout)" in log, log
