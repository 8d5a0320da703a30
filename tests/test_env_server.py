"""The environment server (`valex serve-env`) and its clients: request handling without a
network, then real servers in other processes over loopback zenoh: check_env on RemoteEnv,
returns equal to local ones under the same seeds (Python and Rust clients), two clients at once,
vector envs of RemoteEnvs, bad requests, a killed server and a vanished client."""

import functools
import json
import os
import subprocess
import sys
import time
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
from conftest import ROOT, free_port
from exported_policy import write_policy
from gymnasium.utils.env_checker import check_env
from served_env import VALEX, Server

import valex  # noqa: F401 (registers valex/Remote-v0 with gymnasium)
from valex import protocol as p
from valex.envserver import EnvClient, RemoteEnvError, batch, spaces
from valex.envserver.server import EnvServer
from valex.exported import load_policy

Code = p.EnvErrorCode


# ----------------------------------------------------------------------------- no network


def call(server, op, msg):
    ok, raw = server.handle(op, p.encode(msg) if not isinstance(msg, bytes) else msg)
    reply = p.decode_any(raw)
    assert ok == (not isinstance(reply, p.EnvError)), reply
    return reply


def open_session(server, k=0):
    spec = call(server, "spec", p.EnvOpen("test", k))
    assert isinstance(spec, p.EnvSpec), spec
    return spec


def test_a_session_steps_exactly_like_local_envs():
    server = EnvServer("MountainCarContinuous-v0", "mcc", num_envs=2)
    spec = open_session(server)
    assert spec.num_envs == 2 and spec.max_episode_steps == 999
    assert spaces.from_wire(spec.observation_space) == gym.make("MountainCarContinuous-v0").observation_space
    local = [gym.make("MountainCarContinuous-v0") for _ in range(2)]
    reset = call(server, "reset", p.EnvReset(spec.session, 5, np.zeros(0, np.uint8), ""))
    assert np.array_equal(reset.obs, np.stack([local[i].reset(seed=5 + i)[0] for i in range(2)]))
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        step = call(server, "step", p.EnvStep(spec.session, a.astype(np.float64)))
        for i in range(2):
            obs, r, term, trunc, _ = local[i].step(a[i])
            assert np.array_equal(step.obs[i], obs) and step.rewards[i] == r
            assert (step.terminated[i], step.truncated[i]) == (term, trunc)
    assert isinstance(call(server, "close", p.EnvClose(spec.session)), p.EnvClosed)
    assert server.sessions == {}


def test_bad_requests_get_error_replies_and_the_server_carries_on():
    server = EnvServer("CartPole-v1", "cart", num_envs=1, max_request_bytes=4096)
    sid = open_session(server).session
    good_reset = p.encode(p.EnvReset(sid, 1, np.zeros(0, np.uint8), ""))
    nan_step = p.encode(p.EnvStep(sid, np.array([np.nan])))
    bad_version = bytearray(p.encode(p.EnvStep(sid, np.array([1.0]))))
    bad_version[4] = 9
    cases = [
        ("step", p.EnvStep(sid, np.array([1.0])), Code.NOT_RESET, "reset them first"),
        ("step", b"garbage", Code.BAD_REQUEST, "header"),
        ("step", good_reset[:-3], Code.BAD_REQUEST, "malformed"),
        ("step", b"x" * 5000, Code.TOO_LARGE, "limit of 4096"),
        ("step", bytes(bad_version), Code.BAD_REQUEST, "protocol version 9"),
        ("step", nan_step, Code.BAD_REQUEST, "actions[0] is not finite"),
        ("reset", p.EnvStep(sid, np.array([1.0])), Code.BAD_REQUEST, "EnvStep sent to the 'reset' key"),
        ("play", p.EnvStep(sid, np.array([1.0])), Code.BAD_REQUEST, "unknown operation"),
        ("step", p.EnvStep(12345, np.array([1.0])), Code.UNKNOWN_SESSION, "not open"),
        ("reset", p.EnvReset(sid, None, np.ones(3, np.uint8), ""), Code.BAD_REQUEST, "mask has 3 entries"),
        ("reset", p.EnvReset(sid, None, np.zeros(0, np.uint8), "{nope"), Code.BAD_REQUEST, "options are not JSON"),
        ("spec", p.EnvOpen("greedy", 4), Code.BAD_REQUEST, "at most 1 per session"),
    ]
    for op, msg, code, text in cases:
        reply = call(server, op, msg)
        assert isinstance(reply, p.EnvError) and reply.code == code and text in reply.message, (op, reply)
    call(server, "reset", good_reset)
    for action, text in ([0.5], "not an integer"), ([2.0], "not an integer in [0, 2)"), ([1.0, 0.0], "expected 1 x 1"):
        reply = call(server, "step", p.EnvStep(sid, np.array(action)))
        assert reply.code == Code.BAD_REQUEST and text in reply.message, reply
    step = call(server, "step", p.EnvStep(sid, np.array([1.0])))
    assert isinstance(step, p.EnvStepReply) and step.rewards[0] == 1.0
    expected = Counter(code for _, _, code, _ in cases) + Counter({Code.BAD_REQUEST: 3})
    assert server.refused == dict(expected)


def test_float_actions_beyond_the_space_and_deep_options_are_refused_and_the_server_carries_on():
    server = EnvServer("MountainCarContinuous-v0", "mcc", num_envs=2)
    sid = open_session(server).session
    call(server, "reset", p.EnvReset(sid, 1, np.zeros(0, np.uint8), ""))
    # Before: cast and stepped (1e300 became inf in float32, 7.0 went to the env as it was).
    for action, text in (([0.0, 7.0], "env 1: action[0] = 7.0"), ([1e300, 0.0], "env 0: action[0] = inf")):
        reply = call(server, "step", p.EnvStep(sid, np.array(action)))
        assert isinstance(reply, p.EnvError) and reply.code == Code.BAD_REQUEST, reply
        assert text in reply.message and "[-1.0, 1.0]" in reply.message, reply.message
    deep = "[" * 100_000 + "]" * 100_000
    reply = call(server, "reset", p.EnvReset(sid, None, np.zeros(0, np.uint8), '{"a": ' + deep + "}"))
    assert reply.code == Code.BAD_REQUEST and "nested too deeply" in reply.message, reply
    assert isinstance(call(server, "step", p.EnvStep(sid, np.array([1.0, -1.0]))), p.EnvStepReply)


def test_the_session_limit_refuses_clearly_and_idle_sessions_time_out():
    server = EnvServer("MountainCarContinuous-v0", "mcc", max_sessions=2, session_timeout=30.0)
    first, _ = open_session(server), open_session(server)
    refused = call(server, "spec", p.EnvOpen("third", 0))
    assert refused.code == Code.SESSION_LIMIT and "--max-sessions 2" in refused.message
    assert server.reap(time.monotonic() + 31.0) == 2
    assert call(server, "step", p.EnvStep(first.session, np.zeros(1))).code == Code.UNKNOWN_SESSION
    open_session(server)


def test_spaces_travel_exactly_and_unsupported_ones_are_named():
    for space in (
        gym.spaces.Box(-np.inf, np.inf, (11,), np.float64),
        gym.spaces.Box(-1, 1, (2,), np.float32),
        gym.spaces.Box(0, 255, (4, 4, 3), np.uint8),
        gym.spaces.Discrete(5, start=-2),
    ):
        wire = spaces.to_wire(space, "obs")
        back = p.decode_any(p.encode(p.EnvSpec(1, "x", 1, wire, wire, None, "s"))).observation_space
        assert spaces.from_wire(back) == space
    byte_actions = gym.spaces.Box(0, 255, (2,), np.uint8)
    spaces.check_action(byte_actions, np.array([0.0, 255.0]), 0)
    for row in ([256.0, 0.0], [-1.0, 0.0], [0.5, 0.0]):
        with pytest.raises(ValueError, match=r"uint8 actions must be integers in \[0, 255\]"):
            spaces.check_action(byte_actions, np.array(row), 0)
    with pytest.raises(ValueError, match="neither a Box nor a Discrete"):
        spaces.to_wire(gym.spaces.Dict({"a": gym.spaces.Discrete(2)}), "observation space")
    info = {"is_success": np.bool_(True), "x": np.float32(0.5), "arr": np.zeros(3), "bad": float("nan"), "s": "ok"}
    assert json.loads(spaces.info_json(info)) == {"is_success": True, "x": 0.5, "s": "ok"}


def test_the_servers_info_json_is_the_filtering_one_byte_for_byte():
    cases = [
        {},
        {"x": np.float64(0.1), "y": np.float32(-0.00084140984), "h": np.float16(0.1), "z": 1.0, "w": -0.0, "t": 5e-324},
        {'é\t"': None, "n": -3, "b": True, "nb": np.bool_(False), "i": np.uint64(2**63), "j": np.int16(-7)},
        {"s": np.str_("q\u00e9\n"), "u": "ü", "big": 10**30},
        {"bad": np.float32(np.nan), "ok": 1},  # the rest take the filtering path
        {"inf": float("inf")},
        {1: 2},
        {"x": 1.5, 2: "k"},
        {"arr": np.zeros(3), "nested": {"a": 1}, "l": [1]},
    ]
    for info in cases:
        assert batch.info_json(info) == spaces.info_json(info), info


# ----------------------------------------------------------------------------- over zenoh


@pytest.fixture(scope="module")
def hopper():
    s = Server("Hopper-v5", "hopper")
    yield s
    s.stop()


@pytest.fixture(scope="module")
def mcc():
    s = Server("MountainCarContinuous-v0", "mcc", "--num-envs", "16")
    yield s
    s.stop()


def test_check_env_passes_on_remote_hopper_and_roundabout(hopper):
    env = hopper.env()
    assert env.unwrapped.remote_env_id == "Hopper-v5"
    check_env(env.unwrapped, skip_render_check=True)
    env.close()
    round_server = Server("valex/RoundaboutOneCar-v0", "round")
    try:
        env = round_server.env()
        assert env.observation_space == gym.make("valex/RoundaboutOneCar-v0").observation_space
        check_env(env.unwrapped, skip_render_check=True)
        env.close()
    finally:
        round_server.stop()


def _episodes(env, policy, seed, n):
    """`valex eval`'s loop: first reset seeded, then the env's own stream."""
    returns, obs = [], env.reset(seed=seed)[0]
    for _ in range(n):
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(policy.act(obs))
            ret, done = ret + r, term or trunc
        returns.append(ret)
        obs = env.reset()[0]
    return returns


def test_a_policy_returns_the_same_through_remote_env_as_locally(hopper, tmp_path, learner_bin):
    pol_dir = write_policy(tmp_path / "policy", env_id="Hopper-v5", obs_dim=11, act_dim=3, act_low=-1.0, act_high=1.0)
    policy = load_policy(pol_dir)
    local = _episodes(gym.make("Hopper-v5"), policy, 11, 3)
    remote_env = hopper.env()
    assert _episodes(remote_env, policy, 11, 3) == local  # bit for bit: f64 on the wire
    remote_env.close()
    out = subprocess.run(
        [
            str(learner_bin),
            "eval",
            "--policy",
            str(pol_dir),
            "--remote-env",
            "hopper",
            "--connect",
            hopper.endpoint,
            "--episodes",
            "3",
            "--seed",
            "11",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    rust = json.loads(out.stdout)
    assert rust["env_id"] == "Hopper-v5" and rust["episodes"] == 3
    # Rust and numpy sum the MLP in different orders: equal to float32 rounding, not to the bit.
    assert rust["returns"] == pytest.approx(local, rel=1e-4)


def test_the_rust_client_names_a_missing_server_and_a_mismatched_policy(hopper, tmp_path, learner_bin):
    pol = write_policy(tmp_path / "policy", env_id="Hopper-v5", obs_dim=11, act_dim=3)
    base = [str(learner_bin), "eval", "--policy", str(pol), "--connect", hopper.endpoint, "--timeout", "1"]
    out = subprocess.run(base + ["--remote-env", "nobody"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and 'no reply from env server "nobody"' in out.stderr
    small = write_policy(tmp_path / "small", env_id="Hopper-v5", obs_dim=4, act_dim=3)
    out = subprocess.run(
        base[:3] + [str(small)] + base[4:] + ["--remote-env", "hopper"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1 and "takes 4 and gives 3" in out.stderr, out.stderr


def test_two_clients_at_once_each_get_their_own_envs(mcc):
    a, b = mcc.env(), mcc.env()
    twins = [gym.make("MountainCarContinuous-v0"), gym.make("MountainCarContinuous-v0")]
    for env, twin, seed in ((a, twins[0], 1), (b, twins[1], 2)):
        assert np.array_equal(env.reset(seed=seed)[0], twin.reset(seed=seed)[0])
    for t in range(100):
        for env, twin, sign in ((a, twins[0], 1.0), (b, twins[1], -1.0)):
            action = np.array([sign * np.sin(t / 7)], np.float32)
            (obs, *rest), (want_obs, *want_rest) = env.step(action)[:4], twin.step(action)[:4]
            assert np.array_equal(obs, want_obs) and rest == want_rest
    a.close(), b.close()


def test_a_client_names_a_server_that_sends_bad_infos():
    client = EnvClient.__new__(EnvClient)  # only its reply checks, no session
    client.name = "odd"
    for infos, text in ((["{nope"], "not JSON"), (["[1]"], "not a JSON object")):
        with pytest.raises(RemoteEnvError, match=f"'odd' sent an info that is {text}"):
            client.decode_infos(p.EnvResetReply(1, 1, np.zeros((1, 1)), infos))
    assert client.decode_infos(p.EnvResetReply(1, 1, np.zeros((1, 1)), ['{"a": 1}'])) == [{"a": 1}]


def test_a_batched_session_of_16_envs(mcc):
    client = EnvClient("mcc", [mcc.endpoint], num_envs=16)
    assert client.num_envs == 16
    obs, infos = client.reset(seed=0)
    assert obs.shape == (16, 2) and len(infos) == 16
    obs, rewards, term, trunc, _ = client.step(np.zeros((16, 1)))
    assert obs.shape == (16, 2) and rewards.shape == term.shape == trunc.shape == (16,)
    client.close()


def _remote(name, endpoint):
    return gym.make("valex/Remote-v0", name=name, connect=endpoint)


@pytest.mark.parametrize("vector", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs_of_remote_envs(mcc, vector):
    fns = [functools.partial(_remote, "mcc", mcc.endpoint) for _ in range(2)]
    # Subprocesses of a process that has used zenoh must be spawned (transport.open_session refuses forks).
    venv = vector(fns) if vector is gym.vector.SyncVectorEnv else vector(fns, context="spawn")
    twins = gym.vector.SyncVectorEnv([lambda: gym.make("MountainCarContinuous-v0") for _ in range(2)])
    assert np.array_equal(venv.reset(seed=3)[0], twins.reset(seed=3)[0])
    for _ in range(20):
        action = np.full((2, 1), 0.7, np.float32)
        got, want = venv.step(action), twins.step(action)
        assert all(np.array_equal(x, y) for x, y in zip(got[:4], want[:4], strict=True))
    venv.close()


def test_a_vanished_client_is_timed_out_and_its_envs_closed():
    server = Server("MountainCarContinuous-v0", "lonely", "--max-sessions", "1", "--session-timeout", "1")
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"""
import time, valex, gymnasium as gym
env = gym.make("valex/Remote-v0", name="lonely", connect="{server.endpoint}")
env.reset(seed=0)
print("open", flush=True)
time.sleep(60)
""",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout.readline().strip() == "open"
    with pytest.raises(RemoteEnvError, match="session_limit"):
        EnvClient("lonely", [server.endpoint])
    child.kill()
    child.wait()
    deadline = time.monotonic() + 10
    while True:
        try:
            client = EnvClient("lonely", [server.endpoint])
            break
        except RemoteEnvError:
            assert time.monotonic() < deadline, "the idle session was never reaped"
            time.sleep(0.25)
    client.close()
    assert "timed out after 1 s idle" in server.stop()


def test_a_client_dropped_without_close_closes_its_session():
    """A client collected without close() (a script that forgets it, an exception) closes its
    session through its finaliser, instead of holding it until the server's idle timeout (300 s):
    with room for one session, the next client opens at once."""
    import gc

    server = Server("MountainCarContinuous-v0", "one", "--max-sessions", "1")
    try:
        for fast in (True, False):
            env = gym.make("valex/Remote-v0", name="one", connect=server.endpoint)
            env.reset(seed=0)
            env.step(env.action_space.sample())
            del env
            gc.collect()
            client = EnvClient("one", [server.endpoint], fast=fast)  # refused with session_limit before
            client.reset(seed=1)
            del client
            gc.collect()
    finally:
        log = server.stop()
    assert "session_limit" not in log


def test_a_forked_child_is_refused_instead_of_hanging(mcc):
    EnvClient("mcc", [mcc.endpoint]).close()  # zenoh runs in this process now
    pid = os.fork()
    if pid == 0:
        try:
            EnvClient("mcc", [mcc.endpoint])
            os._exit(1)
        except RuntimeError as e:
            os._exit(0 if "spawn" in str(e) else 2)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_serve_env_refuses_an_unknown_env_and_clients_name_a_missing_server():
    out = subprocess.run(
        [str(VALEX), "serve-env", "--env", "NoSuchEnv-v0", "--name", "x", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1 and "NoSuchEnv-v0" in out.stderr
    server = Server("MountainCarContinuous-v0", "here")
    try:
        with pytest.raises(TimeoutError, match="'elsewhere'.*valex serve-env --name elsewhere"):
            EnvClient("elsewhere", [server.endpoint], timeout=0.5)
    finally:
        server.stop()


# ----------------------------------------------------------------------------- TLS and access control

MAKE_CERTS = ROOT / "deploy" / "certs" / "make-certs.sh"
MAKE_CONFIG = ROOT / "deploy" / "zenoh" / "make-config.py"


def test_behind_a_secured_router_a_client_reaches_only_the_envs_it_is_allowed(tmp_path, learner_bin):
    certs = tmp_path / "certs"
    subprocess.run(
        [
            "bash",
            MAKE_CERTS,
            certs,
            "router=router,IP:127.0.0.1",
            "env-server=mcc-server",
            "env-client=allowed",
            "env-client=other",
            "env-client=stranger",
        ],
        check=True,
        capture_output=True,
    )

    def config(role, name, *extra):
        out = tmp_path / f"{name}.json5"
        subprocess.run(
            [sys.executable, MAKE_CONFIG, role, "--certs", certs, "--name", name, "-o", out, *extra], check=True
        )
        return str(out)

    router_cfg = config(
        "router",
        "router",
        "--run",
        "envs",
        "--env-server",
        "mcc-server=mcc",
        "--env-client",
        "allowed=mcc",
        "--env-client",
        "other=mcc",
    )
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [str(learner_bin), "router", "--zenoh-config", router_cfg, "--listen", endpoint], stderr=subprocess.DEVNULL
    )
    server = None
    try:
        time.sleep(1.0)
        server = subprocess.Popen(
            [
                str(VALEX),
                "serve-env",
                "--env",
                "MountainCarContinuous-v0",
                "--name",
                "mcc",
                "--connect",
                endpoint,
                "--zenoh-config",
                config("client", "mcc-server"),
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        assert "serving" in server.stderr.readline()
        time.sleep(0.5)  # the queryable's declaration reaches the router
        allowed = EnvClient("mcc", [endpoint], zenoh_config=config("client", "allowed"), client="allowed")
        assert allowed.reset(seed=0)[0].shape == (1, 2)
        allowed.step(np.zeros((1, 1)))
        # Another listed client cannot use the first one's keys (the ACL) ...
        with pytest.raises(TimeoutError):
            EnvClient("mcc", [endpoint], timeout=1.0, zenoh_config=config("client", "other"), client="allowed")
        # ... and on its own keys, the first one's session is unknown to it (the server).
        other = EnvClient("mcc", [endpoint], zenoh_config=config("client", "other"), client="other")
        other._session_id = allowed._session_id
        with pytest.raises(RemoteEnvError, match="not open .* for client 'other'"):
            other.reset(seed=0)
        other._session_id = None  # it never held a session of its own to close
        other._undeclare()
        allowed.step(np.zeros((1, 1)))  # untouched
        allowed.close()
        with pytest.raises(TimeoutError, match="'mcc'"):  # a valid certificate the ACL does not list
            EnvClient("mcc", [endpoint], timeout=1.0, zenoh_config=config("client", "stranger"))
        with pytest.raises(ConnectionError):  # no certificate at all
            EnvClient("mcc", [endpoint.replace("tls/", "tcp/")], timeout=1.0)
    finally:
        for proc in filter(None, (server, router)):
            proc.terminate()
            proc.wait(10)


def test_a_session_answers_only_the_client_whose_keys_opened_it():
    server = EnvServer("MountainCarContinuous-v0", "mcc", num_envs=1, max_sessions=4, max_sessions_per_client=2)
    ok, raw = server.handle("spec", p.encode(p.EnvOpen("a", 0)), owner="a")
    sid = p.decode_any(raw).session
    reset = p.encode(p.EnvReset(sid, 0, np.zeros(0, np.uint8), ""))
    assert server.handle("reset", reset, owner="a")[0]
    act = p.encode(p.EnvAct(sid, 1, np.zeros(0, np.uint8), False, np.zeros(1)))
    # Before: any client that knew (or guessed) the id could step, read or close the session.
    for op, msg in (("reset", reset), ("act", act), ("close", p.encode(p.EnvClose(sid)))):
        ok, raw = server.handle(op, msg, key_session=sid if op == "act" else None, owner="b")
        err = p.decode_any(raw)
        assert not ok and err.code == Code.UNKNOWN_SESSION and "for client 'b'" in err.message, (op, err)
    assert server.handle("act", act, key_session=sid, owner="a")[0] and sid in server.sessions
    # One client holds at most --max-sessions-per-client sessions; others still get theirs.
    assert server.handle("spec", p.encode(p.EnvOpen("a", 0)), owner="a")[0]
    ok, raw = server.handle("spec", p.encode(p.EnvOpen("a", 0)), owner="a")
    assert not ok and "--max-sessions-per-client 2" in p.decode_any(raw).message
    assert server.handle("spec", p.encode(p.EnvOpen("b", 0)), owner="b")[0]


def test_plain_endpoints_beyond_loopback_are_the_ones_serve_env_warns_about():
    from valex.envserver.serve import unprotected

    endpoints = ["tcp/127.0.0.1:7450", "tcp/localhost:7450", "tcp/[::1]:7450", "tls/0.0.0.0:7450", "quic/10.0.0.2:1"]
    assert unprotected(endpoints) == []
    assert unprotected(["tcp/0.0.0.0:7450", "udp/10.1.2.3:9", "tcp/[::]:7450"]) == [
        "tcp/0.0.0.0:7450",
        "udp/10.1.2.3:9",
        "tcp/[::]:7450",
    ]


@pytest.mark.parametrize("size", [3, 70])  # the small-batch check in Python and numpy's beyond it
def test_both_action_bound_checks_refuse_what_is_outside_and_pass_the_bounds(size):
    space = gym.spaces.Box(-1.0, 1.0, (size,), np.float32)
    b = batch.EnvBatch([None], gym.spaces.Box(-1.0, 1.0, (2,), np.float32), space)
    assert np.array_equal(b.actions(np.ones(size)), np.ones((1, size), np.float32))  # the bound itself
    for value in (1.5, np.inf, np.nan, 1e300):
        bad = np.zeros(size)
        bad[-1] = value
        with pytest.raises(batch.EnvFailure, match=f"action\\[{size - 1}\\]"):
            b.actions(bad)
