"""Vector envs: valex's SameStepVectorEnv against Gymnasium 1.4's SyncVectorEnv in SAME_STEP mode,
the autoreset behaviour the actor relies on, seeding, flattening, and the refusal of spaces the
learner cannot handle."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from valex.collector import final_success
from valex.envs import SameStepVectorEnv, env_spec_summary, make_env, make_vector_env


class _Toy(gym.Env):
    """Configurable spaces; episodes end (terminated) after 3 steps; observations from the env's
    seeded generator, so two copies reset with one seed agree."""

    def __init__(self, obs_space=None, act_space=None):
        self.observation_space = obs_space or gym.spaces.Box(-1, 1, (2, 3), np.float32)
        self.action_space = act_space or gym.spaces.Box(-1, 1, (2,), np.float32)
        self.n = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.n = 0
        return self._obs(), {}

    def _obs(self):
        return self.np_random.uniform(-1, 1, self.observation_space.shape).astype(np.float32)

    def step(self, action):
        self.n += 1
        return self._obs(), 1.0, self.n == 3, False, {"is_success": self.n == 3}


gym.register("ValexToy-v0", entry_point=_Toy)


def test_same_step_autoreset_returns_the_reset_obs_and_keeps_the_final_obs_in_infos():
    seed, steps = 5, 200  # Pendulum-v1 truncates at 200 steps
    envs, obs0 = make_vector_env("Pendulum-v1", 2, seed)
    refs = [gym.make("Pendulum-v1") for _ in range(2)]
    ref_obs = [r.reset(seed=seed + i)[0] for i, r in enumerate(refs)]
    np.testing.assert_array_equal(obs0, np.stack(ref_obs))  # env i seeded with seed + i
    rng = np.random.default_rng(0)
    for t in range(steps):
        act = rng.uniform(-2, 2, (2, 1)).astype(np.float32)
        obs, rew, term, trunc, info = envs.step(act)
        ref = [r.step(act[i]) for i, r in enumerate(refs)]
        np.testing.assert_allclose(rew, [x[1] for x in ref], rtol=1e-6)
        if t < steps - 1:
            assert "final_obs" not in info and not (term | trunc).any()
            np.testing.assert_array_equal(obs, np.stack([x[0] for x in ref]))
    assert trunc.all() and not term.any() and info["_final_obs"].all()
    np.testing.assert_array_equal(np.stack(info["final_obs"]), np.stack([x[0] for x in ref]))
    # The returned observation is already the next episode's first one.
    np.testing.assert_array_equal(obs, np.stack([r.reset()[0] for r in refs]))
    assert not (np.stack(info["final_obs"]) == obs).all()


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("Pendulum-v1", {"max_episode_steps": 40}),  # truncations
        ("Hopper-v5", {}),  # terminations (random actions fall within ~20 steps)
        ("ValexToy-v0", {}),  # terminations with is_success, 2-D observations flattened
    ],
)
def test_steps_exactly_like_a_same_step_sync_vector_env(env_id, kwargs, k):
    seed, steps = 3, 300 // k
    ours = SameStepVectorEnv([make_env(env_id, **kwargs) for _ in range(k)])
    sync = SyncVectorEnv([lambda: make_env(env_id, **kwargs) for _ in range(k)], autoreset_mode=AutoresetMode.SAME_STEP)
    seeds = [seed + i for i in range(k)]
    np.testing.assert_array_equal(ours.reset(seed=seeds)[0], sync.reset(seed=seeds)[0])
    assert (ours.single_observation_space, ours.single_action_space) == (
        sync.single_observation_space,
        sync.single_action_space,
    )
    space = ours.single_action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, (steps, k, *space.shape)).astype(space.dtype)
    ends = 0
    for a in actions:
        got, want = ours.step(a), sync.step(a)
        for x, y in zip(got[:4], want[:4], strict=True):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        done = got[2] | got[3]
        assert ("final_obs" in got[4]) == ("final_obs" in want[4]) == done.any()
        if done.any():
            ends += int(done.sum())
            for key in ("_final_obs", "_final_info"):
                np.testing.assert_array_equal(got[4][key], want[4][key])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(got[4]["final_obs"][i], want[4]["final_obs"][i])
                assert final_success(got[4], i) == final_success(want[4], i)
    assert ends >= 5


def test_make_vector_env_seeds_env_i_with_seed_plus_i():
    envs, obs = make_vector_env("Pendulum-v1", 2, 8)
    assert isinstance(envs, SameStepVectorEnv) and obs.shape == (2, 3)
    for i in range(2):
        np.testing.assert_array_equal(obs[i], gym.make("Pendulum-v1").reset(seed=8 + i)[0])
    assert env_spec_summary(envs).obs_dim == 3


def test_terminations_mask_final_obs_and_final_info_per_env():
    envs, _ = make_vector_env("ValexToy-v0", 2, 0)
    for _ in range(3):
        obs, _, term, trunc, info = envs.step(np.zeros((2, 2), np.float32))
    assert term.all() and not trunc.any()
    assert info["_final_obs"].all() and info["final_info"]["is_success"].all()
    assert obs.shape == (2, 6)  # flattened from (2, 3)


def test_multidimensional_observations_are_flattened_and_summarised():
    envs, obs = make_vector_env("ValexToy-v0", 3, 0)
    spec = env_spec_summary(envs)
    assert obs.shape == (3, 6) and (spec.obs_dim, spec.act_dim) == (6, 2)
    assert spec.act_low.dtype == np.float32 and (spec.act_low == -1).all() and (spec.act_high == 1).all()


def test_hopper_summary_and_infos_reduced_to_success():
    envs, _ = make_vector_env("Hopper-v5", 1, 0)
    spec = env_spec_summary(envs)
    assert (spec.obs_dim, spec.act_dim) == (11, 3)
    assert envs.step(np.zeros((1, 3), np.float32))[4] == {}  # Hopper's info keys are not passed on
    np.testing.assert_array_equal(spec.act_high, [1, 1, 1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obs_space": gym.spaces.Discrete(4)}, "observation space Discrete"),
        ({"act_space": gym.spaces.Discrete(2)}, "action space Discrete"),
        ({"act_space": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)}, "unbounded"),
        ({"act_space": gym.spaces.Box(-1, 1, (2, 2), np.float32)}, "not 1-D"),
    ],
)
def test_unsupported_spaces_are_refused_naming_env_and_space(kwargs, match):
    with pytest.raises(ValueError, match=f"ValexToy-v0: .*{match}"):
        make_env("ValexToy-v0", **kwargs)


def test_unknown_env_id_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot make environment 'NoSuchEnv-v0'"):
        make_vector_env("NoSuchEnv-v0", 1, 0)
