"""Gymnasium vector environments as the actor needs them (docs/design.md §2 "Episodes", §6).

``SAME_STEP`` autoreset: the observation returned by the step that ends an episode is already the
next episode's reset observation, and the true final observation is in ``infos["final_obs"]``
(masked by ``infos["_final_obs"]``). Gymnasium's default ``NEXT_STEP`` mode would instead return
one extra reset step that must never be trained on. Only Box observations (flattened when not
1-D) and bounded Box actions are accepted: that is what the learner's Gaussian policies handle.
The vector env is valex's own :class:`SameStepVectorEnv`, which steps like Gymnasium's
SyncVectorEnv in that mode without its per-step overhead.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FlattenObservation

from . import register_envs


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
        raise ValueError(
            f"{env_id}: action space {act_space} is not a Box; valex handles continuous (Box) actions only"
        )
    if len(act_space.shape) != 1:
        raise ValueError(f"{env_id}: action space {act_space} is not 1-D; valex handles flat action vectors only")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise ValueError(f"{env_id}: action space {act_space} is unbounded; the actor clips actions to finite bounds")


def make_env(env_id: str, **kwargs) -> gym.Env:
    """One environment, its Box observation flattened to 1-D when it is not already. valex's own
    ids (``valex/Roundabout…``) are registered by the package; registering again is a no-op."""
    register_envs()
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


class SameStepVectorEnv:
    """K envs behind the part of Gymnasium's vector interface the actor uses (``num_envs``, the
    ``single_*`` spaces, batched ``reset`` / ``step``, ``close``), SAME_STEP autoreset, stepped in a
    plain loop that writes straight into its result arrays.

    Gymnasium's SyncVectorEnv steps the same way but per step also iterates the batched action
    space, merges every info dict into arrays and concatenates and copies the results: ≈30 µs a
    step at K = 1 and ≈8 µs per env at K = 8, against Hopper's own ≈120 µs. Differences from it,
    none of which the collector sees: all returned arrays are reused by the next call (SyncVectorEnv
    with ``copy=False`` reuses only obs), and ``infos`` holds only the episode-end keys
    (``final_obs``, ``final_info["is_success"]``, each with its ``_key`` mask), and only when an
    episode ended."""

    def __init__(self, envs: list):
        self.envs = envs
        self.num_envs = k = len(envs)
        self.single_observation_space, self.single_action_space = envs[0].observation_space, envs[0].action_space
        space = self.single_observation_space
        self._obs = np.zeros((k, *space.shape), space.dtype)
        self._reward = np.zeros(k, np.float64)
        self._terminated, self._truncated = np.zeros(k, np.bool_), np.zeros(k, np.bool_)

    def reset(self, *, seed=None):
        """Resets env i with ``seed[i]`` (a list of K seeds or None)."""
        for i, env in enumerate(self.envs):
            self._obs[i], _ = env.reset(seed=None if seed is None else seed[i])
        return self._obs, {}

    def step(self, actions: np.ndarray, out=None):
        """``out``: ``(obs, reward, terminated, truncated)`` arrays to write into instead of the env's
        own (e.g. rows of a rollout's arrays: one copy fewer per array and step)."""
        obs_out, reward, terminated, truncated = out or (self._obs, self._reward, self._terminated, self._truncated)
        infos = {}
        for i, env in enumerate(self.envs):
            obs, reward[i], terminated[i], truncated[i], info = step = env.step(actions[i])
            if step[2] or step[3]:
                if not infos:
                    infos = self._episode_end_infos()
                infos["final_obs"][i], infos["_final_obs"][i], infos["_final_info"][i] = obs, True, True
                if "is_success" in info:
                    infos["final_info"]["is_success"][i] = info["is_success"]
                    infos["final_info"]["_is_success"][i] = True
                obs, _ = env.reset()
            obs_out[i] = obs
        return obs_out, reward, terminated, truncated, infos

    def _episode_end_infos(self) -> dict:
        k = self.num_envs
        return {
            "final_obs": np.full(k, None, object),
            "_final_obs": np.zeros(k, np.bool_),
            "final_info": {"is_success": np.zeros(k, np.bool_), "_is_success": np.zeros(k, np.bool_)},
            "_final_info": np.zeros(k, np.bool_),
        }

    def close(self) -> None:
        for env in self.envs:
            env.close()


def make_vector_env(env_id: str, num_envs: int, seed: int):
    """``num_envs`` copies of ``env_id`` in a :class:`SameStepVectorEnv`, reset once with seed
    ``seed + i`` for env i. Returns ``(envs, first_obs)``."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    envs = SameStepVectorEnv([make_env(env_id) for _ in range(num_envs)])
    return envs, envs.reset(seed=[seed + i for i in range(num_envs)])[0]


def env_spec_summary(envs) -> EnvSpec:
    """Dimensions and action bounds of one sub-environment, as Hello and Weights carry them."""
    obs, act = envs.single_observation_space, envs.single_action_space
    return EnvSpec(
        obs_dim=int(np.prod(obs.shape)),
        act_dim=int(np.prod(act.shape)),
        act_low=np.asarray(act.low, np.float32).ravel().copy(),
        act_high=np.asarray(act.high, np.float32).ravel().copy(),
    )
