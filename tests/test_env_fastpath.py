"""The environment server's fast path (a publication each way per step, docs/design.md §4):
next-step and same-step resets in one request, and what a client sees when its server is
killed, stopped, frozen or restarted — an error naming it, within its timeout, never a hang."""

import os
import signal
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import sigstop
from served_env import Server

from valex import protocol as p
from valex.envserver import EnvClient, RemoteEnvError, ServerGone
from valex.envserver.server import EnvServer

Code = p.EnvErrorCode
NO_RESET = np.zeros(0, np.uint8)


def act(server, sid, seq, actions, reset=NO_RESET, autoreset=False, key_session=None):
    msg = p.EnvAct(sid, seq, np.asarray(reset, np.uint8), autoreset, np.asarray(actions, np.float64))
    ok, raw = server.handle("act", p.encode(msg), key_session=sid if key_session is None else key_session)
    reply = p.decode_any(raw)
    assert ok == isinstance(reply, p.EnvActed), reply
    return reply


def test_act_resets_where_asked_and_autoresets_what_ended_like_local_envs():
    server = EnvServer("CartPole-v1", "cart", num_envs=2)
    sid = p.decode_any(server.handle("spec", p.encode(p.EnvOpen("t", 2)))[1]).session
    server.handle("reset", p.encode(p.EnvReset(sid, 3, NO_RESET, "")))
    local = [gym.make("CartPole-v1") for _ in range(2)]
    for i, env in enumerate(local):
        env.reset(seed=3 + i)
    ended_once = False
    for seq in range(1, 200):
        a = np.array([[seq % 2], [(seq // 3) % 2]], np.float64)
        reply = act(server, sid, seq, a, autoreset=True)
        assert reply.seq == seq
        rows = iter(reply.final_obs)
        for i, env in enumerate(local):
            obs, r, term, trunc, _ = env.step(int(a[i, 0]))
            assert reply.rewards[i] == r and (reply.terminated[i], reply.truncated[i]) == (term, trunc)
            if term or trunc:  # its final observation in final_obs, the next episode's first in obs
                ended_once = True
                assert np.array_equal(next(rows), obs)
                obs, _ = env.reset()
            assert np.array_equal(reply.obs[i], obs)
        assert next(rows, None) is None
    assert ended_once
    # Next-step: env 1 is reset instead of stepped, reward 0, flags 0; env 0 steps.
    reply = act(server, sid, 500, [[1.0], [1.0]], reset=[0, 1])
    assert reply.rewards[1] == 0 and reply.terminated[1] == reply.truncated[1] == 0 and reply.final_obs.size == 0
    assert reply.rewards[0] == 1.0


def test_bad_act_requests_are_refused_by_name():
    server = EnvServer("CartPole-v1", "cart", num_envs=2)
    sid = p.decode_any(server.handle("spec", p.encode(p.EnvOpen("t", 2)))[1]).session
    assert act(server, sid, 1, [[1.0], [0.0]]).code == Code.NOT_RESET
    server.handle("reset", p.encode(p.EnvReset(sid, 3, NO_RESET, "")))
    for kwargs, code, text in (
        (dict(reset=[1, 0, 0]), Code.BAD_REQUEST, "reset has 3 entries"),
        (dict(key_session=sid ^ 2), Code.BAD_REQUEST, "on session"),
        (dict(actions=[[0.5], [0.0]]), Code.BAD_REQUEST, "env 0: action 0.5 is not an integer"),
    ):
        reply = act(server, sid, 2, kwargs.pop("actions", [[1.0], [0.0]]), **kwargs)
        assert reply.code == code and text in reply.message, reply
    # Still steps after the refusals.
    assert isinstance(act(server, sid, 3, [[1.0], [0.0]]), p.EnvActed)


def test_acted_replies_must_hold_one_final_row_per_ended_env():
    ok = p.EnvActed(
        1,
        2,
        2,
        np.zeros((2, 2)),
        np.zeros(2),
        np.array([1, 0], np.uint8),
        np.zeros(2, np.uint8),
        ["{}", "{}"],
        np.ones((1, 2)),
    )
    assert p.decode_any(p.encode(ok)).final_obs.shape == (1, 2)
    for final in (np.ones((2, 2)), np.ones(3)):
        ok.final_obs = final
        with pytest.raises(p.ProtocolError, match="final_obs"):
            p.decode_any(p.encode(ok))


def _stepping_client(server, timeout):
    client = EnvClient(server.name, [server.endpoint], timeout=timeout)
    client.reset(seed=0)
    client.step(np.zeros((1, 1)))
    return client


def _fails_fast(client, error, timeout):
    start = time.monotonic()
    with pytest.raises(error, match=repr(client.name)):
        client.step(np.zeros((1, 1)))
    return time.monotonic() - start < timeout / 2


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_a_server_that_goes_away_fails_the_client_at_once_not_after_its_timeout(how):
    server = Server("MountainCarContinuous-v0", "doomed")
    client = _stepping_client(server, timeout=60.0)
    if how == "kill":
        server.proc.kill()
        server.proc.wait()
    else:
        server.stop()
    assert _fails_fast(client, ServerGone, 60.0)  # its liveliness token went, not the 60 s
    assert _fails_fast(client, ServerGone, 60.0)  # and every later call
    client.close()  # the server is gone: closing still returns, at once
    server.stop()


def test_a_server_that_dies_during_a_step_wakes_the_waiting_client():
    """The reply is received by a blocking call with no timeout of its own: the watchdog must
    end it when the server's liveliness token goes, well before the client's timeout."""
    server = Server("MountainCarContinuous-v0", "midstep")
    client = _stepping_client(server, timeout=60.0)
    sigstop(server.proc)  # the step below waits for a reply that never comes
    killer = threading.Timer(0.5, server.proc.kill)
    killer.start()
    try:
        assert _fails_fast(client, ServerGone, 60.0)
    finally:
        killer.join()
        server.proc.wait()
    client.close()
    server.stop()


def test_a_restarted_server_fails_the_old_session_and_serves_a_new_one():
    server = Server("MountainCarContinuous-v0", "phoenix")
    client = _stepping_client(server, timeout=60.0)
    server.proc.kill()
    server.proc.wait()
    again = Server("MountainCarContinuous-v0", "phoenix", endpoint=server.endpoint)
    try:
        assert _fails_fast(client, ServerGone, 60.0)
        client.close()
        fresh = _stepping_client(again, timeout=10.0)
        fresh.close()
    finally:
        again.stop()


def test_a_frozen_server_gives_a_timeout_naming_it():
    server = Server("MountainCarContinuous-v0", "frozen")
    client = _stepping_client(server, timeout=60.0)  # generous while the server still answers
    client.timeout = 1.0
    sigstop(server.proc)  # alive to the network, answering nothing
    try:
        start = time.monotonic()
        with pytest.raises(TimeoutError, match="'frozen'"):
            client.step(np.zeros((1, 1)))
        assert time.monotonic() - start >= 1.0
    finally:
        server.proc.send_signal(signal.SIGCONT)
    client.close()
    server.stop()


def test_a_reaped_session_is_refused_by_name_on_the_fast_path_and_others_still_served():
    server = Server("MountainCarContinuous-v0", "reaper", "--session-timeout", "1")
    try:
        idle = _stepping_client(server, timeout=30.0)  # its replies' publisher is declared now
        busy = _stepping_client(server, timeout=30.0)
        end = time.monotonic() + 2.5  # idle past the timeout; the reaper looks every 0.25 s
        while time.monotonic() < end:
            busy.step(np.zeros((1, 1)))
            time.sleep(0.05)
        start = time.monotonic()
        with pytest.raises(RemoteEnvError, match="unknown_session"):
            idle.step(np.zeros((1, 1)))
        assert time.monotonic() - start < 5.0  # refused, not the 30 s timeout
        busy.step(np.zeros((1, 1)))
        idle.close()
        busy.close()
    finally:
        log = server.stop()
    assert log.count("timed out after 1 s idle (1 open)") == 1  # idle, not busy


def test_the_usual_step_answers_byte_for_byte_as_the_general_path():
    """EnvServer.handle steps a plain EnvAct without its message objects; the general path
    (``_dispatch``, every other request) must give the same reply bytes."""
    usual, general = (EnvServer("Hopper-v5", "twin", num_envs=3) for _ in range(2))
    sids = []
    for server in (usual, general):
        _, raw = server.handle("spec", p.encode(p.EnvOpen("t", 3)))
        sids.append(p.decode_any(raw).session)
        server.handle("reset", p.encode(p.EnvReset(sids[-1], 7, NO_RESET, "")))
    general_calls = []
    dispatch = usual._dispatch
    usual._dispatch = lambda op, *rest: (general_calls.append(op), dispatch(op, *rest))[1]
    rng = np.random.default_rng(0)
    ended, resets = 0, 0
    for seq in range(400):
        actions = rng.uniform(-1, 1, (3, 3))
        requests = [p.encode(p.EnvAct(sid, seq, NO_RESET, seq % 2 == 0, actions)) for sid in sids]
        ok, got = usual.handle("act", requests[0], key_session=sids[0])
        want = p.encode(general._dispatch("act", requests[1], sids[1], ""))
        assert ok and got == want, seq
        assert usual.last_step_s > 0
        reply = p.decode_any(got)
        ended += int(np.count_nonzero(reply.terminated | reply.truncated))
        if seq % 2 and (reply.terminated.any() or reply.truncated.any()):  # next-step resets: the general path
            mask = (reply.terminated | reply.truncated).astype(np.uint8)
            replies = [
                server.handle("act", p.encode(p.EnvAct(sid, 10_000 + seq, mask, True, actions)), key_session=sid)
                for server, sid in zip((usual, general), sids, strict=True)
            ]
            assert replies[0] == replies[1] and replies[0][0]
            resets += 1
    assert ended > 5 and resets > 2
    assert general_calls == ["act"] * resets  # the steps without resets took the usual path


def _zenoh_threads(pid: int) -> list:
    """The names of a process's zenoh runtime threads (``rx-0``, ``app-0``, …)."""
    names = [(t / "comm").read_text().strip() for t in Path(f"/proc/{pid}/task").iterdir()]
    return sorted(n for n in names if n.split("-")[0] in ("rx", "tx", "acc", "net", "app"))


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")
@pytest.mark.parametrize("runtime", ["single", "default"])
def test_serve_env_runs_zenoh_on_the_runtime_asked_for(runtime):
    server = Server("MountainCarContinuous-v0", f"rt-{runtime}", "--zenoh-runtime", runtime)
    try:
        env = server.env()
        env.reset(seed=0)
        env.step(env.action_space.sample())  # a link: its rx and tx tasks exist now
        threads = _zenoh_threads(server.proc.pid)
        env.close()
    finally:
        log = server.stop()
    if runtime == "single":
        assert threads and all(t.startswith("app-") for t in threads), threads  # app-1…: its blocking pool
        assert "zenoh on one runtime thread" in log
    else:
        assert "app-0" in threads and any(t.startswith("rx-") for t in threads), threads
        assert "zenoh's default runtimes" in log


def test_a_zenoh_runtime_in_the_environment_is_kept(monkeypatch):
    from valex.transport import SINGLE_RUNTIME, use_zenoh_runtime

    # setenv first: monkeypatch then restores the variable's absence too, so the single runtime
    # set below does not leak into the processes later tests start.
    monkeypatch.setenv("ZENOH_RUNTIME", "")
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert use_zenoh_runtime("default") == "zenoh's default runtimes" and "ZENOH_RUNTIME" not in os.environ
    assert use_zenoh_runtime("single") == "zenoh on one runtime thread"
    assert os.environ["ZENOH_RUNTIME"] == SINGLE_RUNTIME
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")
    assert "from the environment" in use_zenoh_runtime("single")
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 1))"
    with pytest.raises(ValueError, match="single or default"):
        use_zenoh_runtime("fast")


@pytest.mark.parametrize("flag", ["--lowlatency", "--no-lowlatency"])
def test_a_client_steps_whether_or_not_the_server_offers_low_latency(flag):
    # Each link negotiates zenoh's low-latency transport: a server without it serves the clients
    # that ask (and the Rust client, which does not ask, is test_env_server.py's).
    server = Server("MountainCarContinuous-v0", f"ll{flag.count('no')}", flag)
    try:
        env = server.env()
        local = gym.make("MountainCarContinuous-v0")
        obs, _ = env.reset(seed=3)
        want, _ = local.reset(seed=3)
        for _ in range(20):
            a = np.tanh(obs[:1]).astype(np.float32)
            obs, *_ = env.step(a)
            want, *_ = local.step(a)
            np.testing.assert_array_equal(obs, want)
        env.close()
    finally:
        log = server.stop()
    assert ("low-latency transport offered" in log) == (flag == "--lowlatency")
