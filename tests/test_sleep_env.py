"""valex/Sleep-v0 (bench/perf/scaling.py's simulated actor host): a valid Gymnasium env whose step
costs its set wall time and next to no CPU, with the step cost taken from the argument or
$VALEX_SLEEP_STEP_MS."""

import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import valex  # noqa: F401  (registers valex/Sleep-v0)


def test_check_env_passes():
    check_env(gym.make("valex/Sleep-v0", step_ms=0).unwrapped)


def test_a_step_costs_wall_time_not_cpu(monkeypatch):
    monkeypatch.setenv("VALEX_SLEEP_STEP_MS", "4")
    env = gym.make("valex/Sleep-v0", max_steps=50)
    env.reset(seed=0)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(50):
        *_, truncated, _ = env.step(np.zeros(1, np.float32))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    assert truncated
    assert wall >= 50 * 0.004
    assert cpu < wall / 4, (cpu, wall)


def test_a_negative_step_cost_is_refused():
    with pytest.raises(ValueError, match="step_ms"):
        gym.make("valex/Sleep-v0", step_ms=-1)
