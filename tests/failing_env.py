"""Envs that go wrong when reset with a given seed, for the env server's tests: ``FailOnSeed``
raises in ``step``, ``HangOnSeed`` never returns from it.
``gym.make("failing_env:FailOnSeed-v0", fail_seed=13)`` (gymnasium imports this module by name, in
a worker process too)."""

import time

import gymnasium as gym
import numpy as np


class FailOnSeed(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, fail_seed: int = -1):
        self.fail_seed, self.seed = fail_seed, None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seed = seed if seed is not None else self.seed
        return np.zeros(2), {}

    def step(self, action):
        if self.seed == self.fail_seed:
            raise RuntimeError(f"seeded {self.seed}")
        return np.full(2, float(action[0])), 1.0, False, False, {}


class HangOnSeed(FailOnSeed):
    def step(self, action):
        if self.seed == self.fail_seed:
            time.sleep(3600)  # a deadlocked simulator: the server must not wait for it
        return super().step(action)


gym.register("FailOnSeed-v0", entry_point=FailOnSeed)
gym.register("HangOnSeed-v0", entry_point=HangOnSeed)
