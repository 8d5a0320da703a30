"""Vector envs: Gymnasium 1.4's SAME_STEP autoreset as the actor relies on it, seeding, flattening,
and the refusal of spaces the learner cannot handle."""

import gymnasium as gym
import numpy as np
import pytest

from valex.envs import env_spec_summary, make_env, make_vector_env


class _Toy(gym.Env):
    """Configurable spaces; episodes end (terminated) after 3 steps."""

    def __init__(self, obs_space=None, act_space=None):
        self.observation_space = obs_space or gym.spaces.Box(-1, 1, (2, 3), np.float32)
        self.action_space = act_space or gym.spaces.Box(-1, 1, (2,), np.float32)
        self.n = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.n = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.n += 1
        return self.observation_space.sample(), 1.0, self.n == 3, False, {"is_success": self.n == 3}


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
    assert envs.step(np.zeros((1, 3), np.float32))[4] == {}  # Hopper's info keys are dropped (SuccessInfoOnly)
    np.testing.assert_array_equal(spec.act_high, [1, 1, 1])


@pytest.mark.parametrize("kwargs, match", [
    ({"obs_space": gym.spaces.Discrete(4)}, "observation space Discrete"),
    ({"act_space": gym.spaces.Discrete(2)}, "action space Discrete"),
    ({"act_space": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)}, "unbounded"),
    ({"act_space": gym.spaces.Box(-1, 1, (2, 2), np.float32)}, "not 1-D"),
])
def test_unsupported_spaces_are_refused_naming_env_and_space(kwargs, match):
    with pytest.raises(ValueError, match=f"ValexToy-v0: .*{match}"):
        make_env("ValexToy-v0", **kwargs)


def test_unknown_env_id_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot make environment 'NoSuchEnv-v0'"):
        make_vector_env("NoSuchEnv-v0", 1, 0)
