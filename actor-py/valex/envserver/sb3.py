"""A Stable-Baselines3 ``VecEnv`` on one :class:`EnvClient` session of K served envs, so
``PPO("MlpPolicy", RemoteVecEnv("hopper", num_envs=8))`` trains on remote envs with one round trip
per step for all K. It behaves as SB3's ``DummyVecEnv`` over the same envs: float32 rewards,
``TimeLimit.truncated`` and ``terminal_observation`` in the infos, same-step resets (done on the
server, in the same round trip). SB3 is not a valex dependency: importing this module needs it."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .client import DEFAULT_TIMEOUT_S, EnvClient
from .serve import DEFAULT_LISTEN, DEFAULT_RUN
from .vector import batch_obs, seed_groups


class RemoteVecEnv(VecEnv):
    reset_infos: list[dict]  # VecEnv's, declared for the type checker: SB3 may not be installed

    def __init__(
        self,
        name: str,
        num_envs: int = 0,
        connect: Any = DEFAULT_LISTEN,
        run: str = DEFAULT_RUN,
        timeout: float = DEFAULT_TIMEOUT_S,
        zenoh_config: str | None = None,
        client: str | None = None,
    ):
        self._client = EnvClient(
            name, connect, run, num_envs=num_envs, timeout=timeout, zenoh_config=zenoh_config, client=client
        )
        self._actions: np.ndarray | None = None
        super().__init__(self._client.num_envs, self._client.observation_space, self._client.action_space)

    def reset(self):
        options = self._options[0]
        if any(o != options for o in self._options):
            raise ValueError("a remote session resets its envs with one options dict: set the same for all")
        first = self._seeds[0]
        consecutive = first is not None and self._seeds == [first + i for i in range(self.num_envs)]
        seed = first if consecutive or all(s is None for s in self._seeds) else self._seeds
        for base, mask in seed_groups(seed, self.num_envs):
            obs, infos = self._client.reset(base, mask=mask, options=options or None)
            self.reset_infos = [g if m else i for i, g, m in zip(self.reset_infos, infos, mask, strict=True)]
        self._reset_seeds()
        self._reset_options()
        return batch_obs(self.observation_space, obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait without a step_async before it")
        msg = self._client.act(self._actions.reshape(self.num_envs, -1), autoreset=True)
        term, trunc = msg.terminated.astype(bool), msg.truncated.astype(bool)
        infos = self._client.decode_infos(msg)
        done = term | trunc
        for i, info in enumerate(infos):
            info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        for row, j in enumerate(np.flatnonzero(done)):
            infos[j]["terminal_observation"] = batch_obs(self.observation_space, msg.final_obs[row : row + 1])[0]
            self.reset_infos[j] = {}  # the server keeps the reset's info to itself
        return batch_obs(self.observation_space, msg.obs), msg.rewards.astype(np.float32), done, infos

    def close(self) -> None:
        self._client.close()

    # The envs live in another process: their attributes and methods are out of reach.
    def get_attr(self, attr_name: str, indices=None) -> list:
        if attr_name == "render_mode":
            return [None] * len(self._indices(indices))
        raise AttributeError(f"{attr_name!r}: the attributes of served envs are not reachable")

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"{attr_name!r}: the attributes of served envs are not reachable")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError(f"{method_name!r}: the methods of served envs are not reachable")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
