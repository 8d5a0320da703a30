"""Vector envs over one served session: ``valex.RemoteVectorEnv`` (``gymnasium.make_vec``)
against a local ``SyncVectorEnv`` in each autoreset mode (the server stepping in its serving
thread, on threads and in worker processes), and the Stable-Baselines3 adapter
against a local ``DummyVecEnv`` (skipped where SB3 is not installed)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from served_env import Server

import valex


@pytest.fixture(
    scope="module",
    params=[(), ("--threads", "2"), ("--workers", "2")],
    ids=["in-process", "2-threads", "2-workers"],
)
def cart(request):
    """Every way a server steps a session's envs: on its serving thread, on threads of its
    process, and in worker processes."""
    s = Server("CartPole-v1", "cart", "--num-envs", "4", *request.param)
    yield s
    log = s.stop()
    for flag, words in (("--threads", "on 2 threads"), ("--workers", "worker processes")):
        assert (words in log) == (flag in request.param), "sessions opened the way asked"


@pytest.fixture(scope="module")
def pendulum():
    s = Server("Pendulum-v1", "pendulum", "--num-envs", "3")
    yield s
    s.stop()


def _same(got, want):
    obs, rew, term, trunc, infos = got
    w_obs, w_rew, w_term, w_trunc, w_infos = want
    assert obs.dtype == w_obs.dtype and np.array_equal(obs, w_obs)
    assert np.array_equal(rew, w_rew) and np.array_equal(term, w_term) and np.array_equal(trunc, w_trunc)
    if "final_obs" in w_infos:
        assert np.array_equal(infos["_final_obs"], w_infos["_final_obs"])
        for i in np.flatnonzero(w_infos["_final_obs"]):
            assert np.array_equal(infos["final_obs"][i], w_infos["final_obs"][i])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_make_vec_matches_a_local_sync_vector_env_through_episode_ends(cart, mode):
    venv = gym.make_vec("valex/Remote-v0", num_envs=4, name="cart", connect=cart.endpoint, autoreset_mode=mode)
    assert isinstance(venv.unwrapped, valex.RemoteVectorEnv)
    local = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1") for _ in range(4)], autoreset_mode=mode)
    assert venv.single_observation_space == local.single_observation_space
    assert venv.observation_space == local.observation_space and venv.action_space == local.action_space
    assert venv.metadata["autoreset_mode"] == mode
    obs, _ = venv.reset(seed=11)
    want, _ = local.reset(seed=11)
    assert np.array_equal(obs, want)
    ends = 0
    for _ in range(120):
        action = (obs[:, 2] > 0).astype(np.int64)  # from the observation: trajectories must agree
        got, want = venv.step(action), local.step(action)
        _same(got, want)
        obs = got[0]
        ends += int((got[2] | got[3]).sum())
    assert ends >= 4  # the autoreset was exercised
    venv.close()


def test_reset_seeds_lists_and_masks_like_a_sync_vector_env(cart):
    venv = valex.RemoteVectorEnv(3, name="cart", connect=cart.endpoint)
    local = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1") for _ in range(3)])
    # A numpy integer seeds as the same Python int (Gymnasium's own np_random takes only the latter).
    assert np.array_equal(venv.reset(seed=np.int64(5))[0], local.reset(seed=5)[0])
    assert np.array_equal(venv.reset(seed=[5, 6, 9])[0], local.reset(seed=[5, 6, 9])[0])
    for _ in range(3):
        _same(venv.step(np.ones(3, np.int64)), local.step(np.ones(3, np.int64)))
    options = {"reset_mask": np.array([False, True, False])}
    got = venv.reset(seed=[None, 4, None], options=dict(options))
    want = local.reset(seed=[None, 4, None], options=dict(options))
    assert np.array_equal(got[0], want[0])  # env 1 reset with seed 4, the others where they were
    _same(venv.step(np.zeros(3, np.int64)), local.step(np.zeros(3, np.int64)))
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.zeros(3, bool)})
    venv.close()


def test_the_sb3_adapter_steps_as_a_dummy_vec_env_and_trains_ppo(pendulum):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from valex.envserver.sb3 import RemoteVecEnv

    remote = RemoteVecEnv("pendulum", 3, pendulum.endpoint)
    local = DummyVecEnv([lambda: gym.make("Pendulum-v1") for _ in range(3)])
    assert remote.observation_space == local.observation_space and remote.action_space == local.action_space
    remote.seed(7)
    local.seed(7)
    obs, want = remote.reset(), local.reset()
    assert obs.dtype == want.dtype and np.array_equal(obs, want)
    dones = 0
    for _ in range(450):  # past the 200-step time limit twice
        action = np.clip(-2.0 * obs[:, 2:3] - obs[:, 1:2], -2, 2).astype(np.float32)  # a fixed policy
        remote.step_async(action)
        local.step_async(action)
        (obs, rew, done, infos), (w_obs, w_rew, w_done, w_infos) = remote.step_wait(), local.step_wait()
        assert np.array_equal(obs, w_obs) and np.array_equal(rew, w_rew) and np.array_equal(done, w_done)
        assert rew.dtype == w_rew.dtype
        for info, w_info in zip(infos, w_infos, strict=True):
            assert info["TimeLimit.truncated"] == w_info["TimeLimit.truncated"]
            if "terminal_observation" in w_info:
                assert np.array_equal(info["terminal_observation"], w_info["terminal_observation"])
        dones += int(done.sum())
    assert dones == 6
    PPO("MlpPolicy", remote, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu").learn(96)
    remote.close()


@pytest.mark.parametrize(
    "infos",
    [
        [{"x": 1.5, "n": 2, "ok": True}, {"x": -0.25, "n": 7, "ok": False}, {"x": 3.0, "n": 0, "ok": True}],
        [{"x": 1.5}, {"x": 2}, {"x": 3.0}],  # an int among floats: gymnasium's casts
        [{"x": 1.5}, {}, {"x": 3.0}],
        [{"x": 1.5}, {"y": 2.0}, {"x": 3.0}],
        [{"x": {"y": 1.0}}, {"x": {"y": 2.0}}, {"x": {"y": 3.0}}],
        [{"s": "a"}, {"s": "b"}, {"s": "c"}],
        [{}, {}, {}],
    ],
)
def test_vector_infos_are_gymnasiums_own(infos):
    """The per-key fast path gives what gymnasium's `_add_info` over every env gives."""
    from valex.envserver.vector import RemoteVectorEnv

    venv = object.__new__(RemoteVectorEnv)  # _vector_infos needs only num_envs
    venv.num_envs = 3
    local = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1") for _ in range(3)])
    want: dict = {}
    for i, info in enumerate(infos):
        want = local._add_info(want, info, i)
    got = venv._vector_infos(infos)

    def same(a, b):
        assert list(a) == list(b)
        for key in a:
            if isinstance(a[key], dict):
                same(a[key], b[key])
            else:
                assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key

    same(got, want)
