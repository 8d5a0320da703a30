"""Deterministic evaluation episodes (Control::Evaluate): πi's mean action, clipped to the bounds,
on a separate single environment so the training envs' episodes are not disturbed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .envs import EnvSpec, make_env, success
from .policy import Behaviour


def eval_seed(seed: int, request_id: int) -> int:
    """Distinct per request and per run seed, and reproducible from both."""
    return int(np.random.SeedSequence([seed, request_id, 0xE7A1]).generate_state(1)[0])


class Evaluator:
    """Owns the evaluation env (made on first use, kept for later requests)."""

    def __init__(self, env_id: str, spec: EnvSpec):
        self.env_id, self.spec = env_id, spec
        self.env: gym.Env | None = None

    def run(self, behaviour: Behaviour, episodes: int, seed: int):
        """Yields ``(return, length, success or None)`` per episode (``valex.envs.success``); the
        first reset uses ``seed``."""
        if self.env is None:
            self.env = make_env(self.env_id)
        obs, _ = self.env.reset(seed=seed)
        for _ in range(episodes):
            ret, length, info = 0.0, 0, {}
            done = False
            while not done:
                x = np.asarray(obs, np.float32).reshape(1, self.spec.obs_dim)
                a = np.clip(behaviour.mean_action(x)[0], self.spec.act_low, self.spec.act_high)
                obs, r, term, trunc, info = self.env.step(a)
                ret += float(r)
                length += 1
                done = term or trunc
            yield ret, length, success(info)
            obs, _ = self.env.reset()

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
