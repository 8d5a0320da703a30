"""``valex.RemoteVectorEnv``: a gymnasium ``VectorEnv`` of K served envs over one
:class:`EnvClient` session, one round trip per step for all K (docs/design.md §4 "Environment
server"). ``gymnasium.make_vec("valex/Remote-v0", num_envs=K, name=…)`` makes one."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .client import DEFAULT_TIMEOUT_S, EnvClient
from .serve import DEFAULT_LISTEN, DEFAULT_RUN


def batch_obs(space: gym.Space, flat: np.ndarray) -> np.ndarray:
    """``(K, obs size)`` wire rows as the batched observation space's array (its dtype and shape)."""
    if isinstance(space, gym.spaces.Box):
        return flat.reshape((flat.shape[0], *space.shape)).astype(space.dtype)
    return flat[:, 0].astype(np.int64)  # a Discrete space's: the server serves these two


def seed_groups(seed, k: int) -> list[tuple[int | None, np.ndarray]]:
    """Gymnasium's ``seed`` (None, an int: env i gets seed + i, or a list of K) as resets the
    server can do, ``(base seed, mask)`` with env i of the mask getting base + i: one for None or
    an int, one per env for a list."""
    if seed is None or isinstance(seed, (int, np.integer)):
        return [(None if seed is None else int(seed), np.ones(k, bool))]
    seeds = list(seed)
    if len(seeds) != k:
        raise ValueError(f"{len(seeds)} seeds for {k} envs")
    return [(None if s is None else int(s) - i, np.arange(k) == i) for i, s in enumerate(seeds)]


_SCALARS = (float, int, bool)


def _same_scalar_infos(infos: list) -> dict | None:
    """Gymnasium's vector infos (``VectorEnv._add_info`` over every env) built a key at a time
    for each step's usual case, every env's info holding the same keys, each a float, int or bool
    of one type (MuJoCo's); None for anything else, which takes ``_add_info``."""
    first = infos[0]
    if not first:
        return None
    keys = first.keys()
    if any(info.keys() != keys for info in infos):
        return None
    out: dict = {}
    k = len(infos)
    for key in keys:
        column = [info[key] for info in infos]
        kind = type(column[0])
        if kind not in _SCALARS or any(type(v) is not kind for v in column):
            return None
        out[key], out[f"_{key}"] = np.array(column, dtype=kind), np.ones(k, np.bool_)
    return out


class RemoteVectorEnv(VectorEnv):
    """K envs of ``valex serve-env --name NAME --num-envs K'`` (K ≤ K') stepped as one batch,
    with gymnasium's autoreset modes: next-step (the default, as ``SyncVectorEnv``), same-step
    (``final_obs`` and ``final_info`` in the infos; the reset's own info is not returned) or
    disabled. Same seeds give the same trajectories as a local ``SyncVectorEnv``."""

    def __init__(
        self,
        num_envs: int = 1,
        *,
        name: str,
        connect: Any = DEFAULT_LISTEN,
        run: str = DEFAULT_RUN,
        timeout: float = DEFAULT_TIMEOUT_S,
        zenoh_config: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        client: str | None = None,
    ):
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self._client = EnvClient(
            name, connect, run, num_envs=num_envs, timeout=timeout, zenoh_config=zenoh_config, client=client
        )
        self.num_envs = self._client.num_envs
        self.single_observation_space = self._client.observation_space
        self.single_action_space = self._client.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"render_modes": [], "autoreset_mode": self.autoreset_mode}
        self.remote_env_id = self._client.spec.env_id
        self._autoreset = np.zeros(self.num_envs, bool)

    def _vector_infos(self, infos: list, extra: dict | None = None) -> dict:
        if not extra:
            same = _same_scalar_infos(infos)
            if same is not None:
                return same
        out: dict = {}
        for i, info in enumerate(infos):
            if info:
                out = self._add_info(out, info, i)
        for i, info in (extra or {}).items():
            out = self._add_info(out, info, i)
        return out

    def reset(self, *, seed=None, options: dict | None = None):
        # This object's np_random; Gymnasium takes a Python int only.
        super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
        options = dict(options or {})
        only = options.pop("reset_mask", None)
        if only is not None and (np.asarray(only).shape != (self.num_envs,) or not np.asarray(only).any()):
            raise ValueError(f"options['reset_mask'] must be a ({self.num_envs},) bool array with a True value")
        infos: list[dict] = [{}] * self.num_envs
        for base, mask in seed_groups(seed, self.num_envs):
            if only is not None:
                mask = mask & np.asarray(only, bool)
            if not mask.any():
                continue
            obs, got = self._client.reset(base, mask=mask, options=options or None)
            infos = [g if m else i for i, g, m in zip(infos, got, mask, strict=True)]
        self._autoreset[only if only is not None else slice(None)] = False
        return batch_obs(self.single_observation_space, obs), self._vector_infos(infos)

    def step(self, actions):
        rows = np.asarray(actions).reshape(self.num_envs, -1)
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        msg = self._client.act(
            rows, reset=self._autoreset if next_step and self._autoreset.any() else None, autoreset=same_step
        )
        term, trunc = msg.terminated.astype(bool), msg.truncated.astype(bool)
        infos = self._client.decode_infos(msg)
        extra = {}
        if same_step:
            space = self.single_observation_space
            for row, i in enumerate(np.flatnonzero(term | trunc)):
                extra[int(i)] = {"final_obs": batch_obs(space, msg.final_obs[row : row + 1])[0], "final_info": infos[i]}
                infos[i] = {}
        self._autoreset = term | trunc
        obs = batch_obs(self.single_observation_space, msg.obs)
        return obs, msg.rewards.copy(), term, trunc, self._vector_infos(infos, extra)

    def close_extras(self, **kwargs) -> None:
        self._client.close()
