"""Gymnasium vector environments as the actor needs them (docs/design.md §2 "Episodes", §6).

``SAME_STEP`` autoreset: the observation returned by the step that ends an episode is already the
next episode's reset observation, and the true final observation is in ``infos["final_obs"]``
(masked by ``infos["_final_obs"]``). Gymnasium's default ``NEXT_STEP`` mode would instead return
one extra reset step that must never be trained on. Only Box observations (flattened when not
1-D) and bounded Box actions are accepted: that is what the learner's Gaussian policies handle.
The vector env is valex's own :class:`SameStepVectorEnv`, which steps like Gymnasium's
SyncVectorEnv in that mode without its per-step overhead, or with ``backend="envpool"``
:class:`EnvPoolVectorEnv`: the K envs as one EnvPool batch (C++ MuJoCo, ``pip install
valex[envpool]``), with the same autoreset, final-observation and info semantics.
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


BACKENDS = ("gymnasium", "envpool")
# The ids the envpool backend accepts: EnvPool's MuJoCo tasks under their Gymnasium v5 names, with
# Gymnasium's dynamics, rewards and terminations (bench/envpool_equivalence.py measures them).
# Must equal ENVPOOL_IDS in learner/src/config.rs (tests/test_envpool.py checks it).
ENVPOOL_IDS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")
_INT32 = 2**31


class EnvPoolVectorEnv:
    """K envs of one EnvPool (``envpool.make_gymnasium``, synchronous: batch = all K envs),
    behind the same interface and with the same results as :class:`SameStepVectorEnv`.

    EnvPool's own autoreset is Gymnasium's NEXT_STEP: the step after a done resets that env,
    ignores its action and returns the reset observation with reward 0, a step that is no
    transition. Here the envs that ended are reset at once (``reset(env_id=…)``), so the step
    that ends an episode returns the reset observation, the true final one goes to
    ``infos["final_obs"]``, and EnvPool never makes a reset step: every ``step`` is K
    transitions. EnvPool seeds each env once, when the pool is made (env i with ``seeds[i]``);
    later resets draw from the env's own generator, as Gymnasium's do after ``reset(seed=…)``.
    Returned arrays are reused by the next call. Spaces are EnvPool's (its action Box is float64
    where Gymnasium's is float32, same bounds); ``infos`` holds only ``final_obs`` with its
    masks (these tasks report no ``is_success``)."""

    def __init__(self, env_id: str, seeds: list, num_threads: int = 1):
        check_envpool_id(env_id)
        self.env_id, self.num_threads = env_id, num_threads
        self.num_envs = k = len(seeds)
        self._make(seeds)
        self.single_observation_space = self.pool.observation_space
        self.single_action_space = self.pool.action_space
        _check_spaces(env_id, self.single_observation_space, self.single_action_space)
        space = self.single_observation_space
        self._obs = np.zeros((k, *space.shape), space.dtype)
        self._reward = np.zeros(k, np.float64)
        self._terminated, self._truncated = np.zeros(k, np.bool_), np.zeros(k, np.bool_)

    def _make(self, seeds) -> None:
        self.seeds = [int(s) % _INT32 for s in seeds]  # EnvPool takes int32 seeds
        self.pool = import_envpool().make_gymnasium(
            self.env_id, num_envs=len(self.seeds), seed=self.seeds, num_threads=self.num_threads
        )
        self._fresh = True

    def reset(self, *, seed=None):
        """Resets every env; with ``seed`` (K seeds) first makes the pool anew with those seeds,
        which EnvPool only takes at creation: the same seeds give the same episodes."""
        if seed is not None and (not self._fresh or [int(s) % _INT32 for s in seed] != self.seeds):
            self.pool.close()
            self._make(seed)
        self._fresh = False
        obs, _ = self.pool.reset()
        self._obs[:] = obs
        return self._obs, {}

    def step(self, actions: np.ndarray, out=None):
        """As :meth:`SameStepVectorEnv.step`."""
        obs_out, reward, terminated, truncated = out or (self._obs, self._reward, self._terminated, self._truncated)
        obs, rew, term, trunc, _ = self.pool.step(actions)
        obs_out[:], reward[:], terminated[:], truncated[:] = obs, rew, term, trunc
        done = term | trunc
        if not done.any():
            return obs_out, reward, terminated, truncated, {}
        ids = np.flatnonzero(done)
        k = self.num_envs
        final_obs, mask = np.full(k, None, object), np.zeros(k, np.bool_)
        for i in ids:
            final_obs[i] = obs[i].copy()
        mask[ids] = True
        reset_obs, info = self.pool.reset(env_id=ids.astype(np.int32))
        obs_out[info["env_id"]] = reset_obs
        return (
            obs_out,
            reward,
            terminated,
            truncated,
            {
                "final_obs": final_obs,
                "_final_obs": mask,
                "_final_info": mask.copy(),
                "final_info": {"is_success": np.zeros(k, np.bool_), "_is_success": np.zeros(k, np.bool_)},
            },
        )

    def close(self) -> None:
        self.pool.close()


def import_envpool():
    try:
        import envpool
    except ImportError as e:
        raise ValueError(f"the envpool backend needs the envpool package ({e}): pip install 'valex[envpool]'") from None
    return envpool


def check_envpool_id(env_id: str) -> None:
    if env_id not in ENVPOOL_IDS:
        raise ValueError(
            f"the envpool backend has no {env_id!r}: it steps {', '.join(ENVPOOL_IDS)} only "
            "(use the gymnasium backend for other ids)"
        )


def make_vector_env(env_id: str, num_envs: int, seed: int, backend: str = "gymnasium"):
    """``num_envs`` copies of ``env_id`` in a :class:`SameStepVectorEnv` (or, with ``backend =
    "envpool"``, an :class:`EnvPoolVectorEnv`), env i seeded with ``seed + i``. Returns
    ``(envs, first_obs)``."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    seeds = [seed + i for i in range(num_envs)]
    if backend == "envpool":
        envs = EnvPoolVectorEnv(env_id, seeds)
    elif backend == "gymnasium":
        envs = SameStepVectorEnv([make_env(env_id) for _ in range(num_envs)])
    else:
        raise ValueError(f"unknown env backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    return envs, envs.reset(seed=seeds)[0]


def env_spec_summary(envs) -> EnvSpec:
    """Dimensions and action bounds of one sub-environment, as Hello and Weights carry them."""
    obs, act = envs.single_observation_space, envs.single_action_space
    return EnvSpec(
        obs_dim=int(np.prod(obs.shape)),
        act_dim=int(np.prod(act.shape)),
        act_low=np.asarray(act.low, np.float32).ravel().copy(),
        act_high=np.asarray(act.high, np.float32).ravel().copy(),
    )
