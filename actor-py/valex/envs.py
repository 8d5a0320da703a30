"""Gymnasium vector environments as the actor needs them (docs/design.md §2 "Episodes", §6).

``SAME_STEP`` autoreset: the observation returned by the step that ends an episode is already the
next episode's reset observation, and the true final observation is in ``infos["final_obs"]``
(masked by ``infos["_final_obs"]``). Gymnasium's default ``NEXT_STEP`` mode would instead return
one extra reset step that must never be trained on. Box observations (flattened when not 1-D),
Dict / Tuple observations that Gymnasium flattens to a Box (``FlattenObservation``; where each
leaf lies in the flat vector is :func:`obs_layout`) and bounded Box actions are accepted: that is
what the learner's Gaussian policies handle. Ids of the optional extras (``dm_control/…`` through
Shimmy: ``valex[dmc]``; Gymnasium-Robotics' mazes: ``valex[robotics]``) are registered when one is
first asked for.
The vector env is valex's own :class:`SameStepVectorEnv`, which steps like Gymnasium's
SyncVectorEnv in that mode without its per-step overhead, or with ``backend="envpool"``
:class:`EnvPoolVectorEnv`: the K envs as one EnvPool batch (C++ MuJoCo, ``pip install
valex[envpool]``), with the same autoreset, final-observation and info semantics.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FlattenObservation

from . import register_envs
from .protocol.layout import parse as parse_layout


@dataclass
class EnvSpec:
    obs_dim: int
    act_dim: int
    act_low: np.ndarray  # (act_dim,) float32
    act_high: np.ndarray  # (act_dim,) float32
    obs_layout: str = ""  # obs_layout() of the env's observation space before flattening


# Ids that optional extras provide: (id prefix, modules whose import registers them, extra).
# Imported when such an id is first asked for, never before (dm_control and Gymnasium-Robotics
# take a second or more to import and register hundreds of ids).
EXTRA_IDS = (
    ("dm_control/", ("dm_control", "shimmy"), "dmc"),
    ("PointMaze_", ("gymnasium_robotics",), "robotics"),
    ("AntMaze_", ("gymnasium_robotics",), "robotics"),
)
# Where an env reports an episode's success: Gymnasium's convention, then Gymnasium-Robotics'
# mazes' ``info["success"]``.
SUCCESS_KEYS = ("is_success", "success")


def register_extra(env_id: str) -> None:
    """Registers the ids of the optional extra that provides ``env_id``, if one does: Shimmy
    registers ``dm_control/<domain>-<task>-v0`` on import, Gymnasium-Robotics its envs (with
    ``gym.register_envs``). ``ValueError`` naming the extra to install when it is missing."""
    for prefix, modules, extra in EXTRA_IDS:
        if env_id.startswith(prefix):
            try:
                loaded = [importlib.import_module(m) for m in modules]
            except ImportError as e:
                raise ValueError(
                    f"{env_id} needs the optional extra valex[{extra}] ({e}): pip install 'valex[{extra}]'"
                ) from None
            for module in loaded:
                gym.register_envs(module)
            return


def gym_make(env_id: str, **kwargs) -> gym.Env:
    """``gym.make`` after registering valex's own ids and those of the extra ``env_id`` needs;
    ``ValueError`` for an id or kwargs Gymnasium refuses."""
    register_envs()
    register_extra(env_id)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"cannot make environment {env_id!r}: {e}") from None


def success(info: dict) -> bool | None:
    """An episode's success from its last step's info, where the env reports it (``SUCCESS_KEYS``)."""
    for key in SUCCESS_KEYS:
        if key in info:
            return bool(info[key])
    return None


def _escape(name) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", lambda m: "".join(f"%{b:02X}" for b in m.group().encode()), str(name))


def _leaves(space: gym.Space, path: tuple):
    if isinstance(space, gym.spaces.Dict):
        for key, sub in space.spaces.items():
            yield from _leaves(sub, (*path, _escape(key)))
    elif isinstance(space, gym.spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            yield from _leaves(sub, (*path, str(i)))
    else:
        shape = space.shape if isinstance(space, gym.spaces.Box) else (gym.spaces.flatdim(space),)
        yield ".".join(path), shape


def obs_layout(space: gym.Space) -> str:
    """Where ``gymnasium.spaces.flatten`` puts each leaf of a Dict / Tuple space, as Hello's
    ``obs_layout`` carries it (protocol/src/layout.rs has the format): ``path:shape`` per leaf in
    flatten order, joined by ``,``, e.g. ``achieved_goal:2,desired_goal:2,observation:4``; a path
    joins Dict keys (bytes outside ``A-Z a-z 0-9 _ -`` as ``%XX``) and Tuple indices with ``.``, a
    shape joins dims with ``x`` (a Box's shape, empty when 0-d; ``n`` for a Discrete's one-hot).
    Empty for a Box."""
    if isinstance(space, gym.spaces.Box):
        return ""
    return ",".join(f"{path}:{'x'.join(str(int(d)) for d in shape)}" for path, shape in _leaves(space, ()))


def obs_slices(layout: str) -> dict:
    """``{path: (slice, shape)}``: where each leaf of ``layout`` lies in the flat observation
    (``obs[..., s].reshape(*obs.shape[:-1], *shape)`` is the leaf's value); empty for a Box.
    ``ValueError`` for a string that is not a layout."""
    out, start = {}, 0
    for path, shape in parse_layout(layout):
        size = int(np.prod(shape, dtype=np.int64))
        out[path] = (slice(start, start + size), shape)
        start += size
    return out


def _check_spaces(env_id: str, obs_space, act_space) -> None:
    if isinstance(obs_space, (gym.spaces.Dict, gym.spaces.Tuple)):
        if not obs_space.is_np_flattenable:
            raise ValueError(
                f"{env_id}: observation space {obs_space} does not flatten to a Box "
                "(gymnasium.spaces.flatten_space); valex flattens Dict / Tuple spaces of Box, Discrete, "
                "MultiBinary and MultiDiscrete leaves"
            )
    elif not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(
            f"{env_id}: observation space {obs_space} is not a Box, Dict or Tuple; valex handles Box "
            "observations and Dict / Tuple spaces that flatten to one"
        )
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(
            f"{env_id}: action space {act_space} is not a Box; valex handles continuous (Box) actions only"
        )
    if len(act_space.shape) != 1:
        raise ValueError(f"{env_id}: action space {act_space} is not 1-D; valex handles flat action vectors only")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise ValueError(f"{env_id}: action space {act_space} is unbounded; the actor clips actions to finite bounds")


def flatten_structured(env: gym.Env) -> gym.Env:
    """``env`` with a Dict / Tuple observation flattened by Gymnasium's ``FlattenObservation``
    (others as they are); :func:`layout_of` tells where each leaf went."""
    if isinstance(env.observation_space, (gym.spaces.Dict, gym.spaces.Tuple)):
        return FlattenObservation(env)
    return env


def layout_of(env: gym.Env) -> str:
    """:func:`obs_layout` of the space a :func:`make_env` env flattened ("" for a Box)."""
    return obs_layout(env.env.observation_space) if isinstance(env, FlattenObservation) else ""


def make_env(env_id: str, **kwargs) -> gym.Env:
    """One environment, its observation flattened to 1-D when it is not already (a Dict, a Tuple, a
    Box of other rank). valex's own ids (``valex/Roundabout…``) are registered by the package,
    the extras' ids (:data:`EXTRA_IDS`) when one is asked for; registering again is a no-op."""
    env = gym_make(env_id, **kwargs)
    try:
        _check_spaces(env_id, env.observation_space, env.action_space)
    except ValueError:
        env.close()
        raise
    env = flatten_structured(env)
    if not (isinstance(env.observation_space, gym.spaces.Box) and len(env.observation_space.shape) == 1):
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
    episode ended; ``is_success`` holds whichever of :data:`SUCCESS_KEYS` the env reports."""

    def __init__(self, envs: list):
        self.envs = envs
        self.num_envs = k = len(envs)
        self.single_observation_space, self.single_action_space = envs[0].observation_space, envs[0].action_space
        self.obs_layout = layout_of(envs[0])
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
        infos: dict = {}
        for i, env in enumerate(self.envs):
            obs, reward[i], terminated[i], truncated[i], info = step = env.step(actions[i])
            if step[2] or step[3]:
                if not infos:
                    infos = self._episode_end_infos()
                infos["final_obs"][i], infos["_final_obs"][i], infos["_final_info"][i] = obs, True, True
                ok = success(info)
                if ok is not None:
                    infos["final_info"]["is_success"][i] = ok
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
# Gymnasium's dynamics, rewards and terminations (bench/repro/envpool_equivalence.py measures them).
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
        self.obs_layout = ""  # EnvPool's MuJoCo tasks have Box observations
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
    envs: EnvPoolVectorEnv | SameStepVectorEnv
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
        obs_layout=envs.obs_layout,
    )
