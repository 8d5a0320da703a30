"""Gymnasium vector environments as the actor needs them (DESIGN §2 "Episodes", §6).

``SAME_STEP`` autoreset: the observation returned by the step that ends an episode is already the
next episode's reset observation, and the true final observation is in ``infos["final_obs"]``
(masked by ``infos["_final_obs"]``). Gymnasium's default ``NEXT_STEP`` mode would instead return
one extra reset step that must never be trained on. Only Box observations (flattened when not
1-D) and bounded Box actions are accepted: that is what the learner's Gaussian policies handle.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import FlattenObservation


@dataclass
class EnvSpec:
    obs_dim: int
    act_dim: int
    act_low: np.ndarray  # (act_dim,) float32
    act_high: np.ndarray  # (act_dim,) float32


def _check_spaces(env_id: str, obs_space, act_space) -> None:
    if not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: observation space {obs_space} is not a Box; valex handles Box observations only")
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: action space {act_space} is not a Box; valex handles continuous (Box) actions only")
    if len(act_space.shape) != 1:
        raise ValueError(f"{env_id}: action space {act_space} is not 1-D; valex handles flat action vectors only")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise ValueError(f"{env_id}: action space {act_space} is unbounded; the actor clips actions to finite bounds")


class SuccessInfoOnly(gym.Wrapper):
    """Keeps only ``info["is_success"]``, the one info key the actor reports. SyncVectorEnv merges
    every key of every sub-env's info into arrays on every step; for Hopper-v5's six keys that
    cost ≈15-30 µs a step here, about a tenth of the env's own step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, ({"is_success": info["is_success"]} if "is_success" in info else {})

    def reset(self, **kwargs):
        obs, _ = self.env.reset(**kwargs)
        return obs, {}


def make_env(env_id: str, **kwargs) -> gym.Env:
    """One environment, its Box observation flattened to 1-D when it is not already."""
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"cannot make environment {env_id!r}: {e}") from None
    try:
        _check_spaces(env_id, env.observation_space, env.action_space)
    except ValueError:
        env.close()
        raise
    if len(env.observation_space.shape) != 1:
        env = FlattenObservation(env)
    return env


def make_vector_env(env_id: str, num_envs: int, seed: int):
    """``num_envs`` copies of ``env_id`` in a SyncVectorEnv with SAME_STEP autoreset, reset once with
    seed ``seed + i`` for env i, infos reduced to ``is_success`` (:class:`SuccessInfoOnly`).
    Returns ``(envs, first_obs)``. ``copy=False``: the caller copies
    each step's observations into its own buffers, so Gymnasium's defensive deepcopy is waste."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    envs = SyncVectorEnv([lambda: SuccessInfoOnly(make_env(env_id)) for _ in range(num_envs)],
                         autoreset_mode=AutoresetMode.SAME_STEP, copy=False)
    obs, _ = envs.reset(seed=[seed + i for i in range(num_envs)])
    return envs, obs


def env_spec_summary(envs) -> EnvSpec:
    """Dimensions and action bounds of one sub-environment, as Hello and Weights carry them."""
    obs, act = envs.single_observation_space, envs.single_action_space
    return EnvSpec(obs_dim=int(np.prod(obs.shape)), act_dim=int(np.prod(act.shape)),
                   act_low=np.asarray(act.low, np.float32).ravel().copy(),
                   act_high=np.asarray(act.high, np.float32).ravel().copy())
