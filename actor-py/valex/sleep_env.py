"""``valex/Sleep-v0``: an environment whose step costs a set wall time and almost no CPU, to
simulate many actor hosts on a machine with few cores (bench/perf/scaling.py, docs/design.md §3
"Scaling, simulated").

A step sleeps ``step_ms`` milliseconds (default 5, or ``$VALEX_SLEEP_STEP_MS``: the actor program
has no flag for env arguments) and moves a point towards the action: obs 4 floats, action 1 in
[−1, 1], reward −|x − a|, episodes truncated after ``max_steps``. The dynamics are trivial numpy
on purpose; only the wall time is meant to weigh."""

from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np


class SleepEnv(gym.Env):
    def __init__(self, step_ms: float | None = None, max_steps: int = 200):
        if step_ms is None:
            step_ms = float(os.environ.get("VALEX_SLEEP_STEP_MS", "5"))
        if step_ms < 0 or max_steps < 1:
            raise ValueError(f"SleepEnv: step_ms must be ≥ 0 and max_steps ≥ 1, got {step_ms}, {max_steps}")
        self.step_s, self.max_steps = step_ms / 1000.0, max_steps
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._obs = np.zeros(4, np.float32)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-1, 1, 4).astype(np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        time.sleep(self.step_s)
        a = float(np.clip(action[0], -1.0, 1.0))
        reward = -abs(float(self._obs[0]) - a)
        self._obs[1:] = self._obs[:-1]
        self._obs[0] = np.float32(0.9 * self._obs[0] + 0.1 * a)
        self._t += 1
        return self._obs.copy(), reward, False, self._t >= self.max_steps, {}
