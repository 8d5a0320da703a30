"""The roundabout scenarios (docs/design.md §6): how fast they step and how well the autopilot,
its no-yield variant and random actions do.

    PYTHONPATH=actor-py .venv/bin/python bench/perf/roundabout_env.py [--expert-episodes 1000]

Figures, per scenario (one_car = valex/RoundaboutOneCar-v0, two_cars = valex/RoundaboutTwoCars-v0):
``steps_per_s`` of env.step + reset with the autopilot's and with uniform random actions (the
process pinned to one core; the autopilot's own cost included, it is part of recording demos),
median of ``--rounds`` rounds of ``--seconds`` each; ``expert_success_rate`` over
``--expert-episodes`` episodes (seeds 0, 1, …), ``no_yield_success_rate`` and
``random_success_rate`` likewise, with each outcome's count and the mean episode length.
Writes bench/results/roundabout-env.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import write_result  # noqa: E402

import valex  # noqa: E402,F401  (registers the ids)
from valex.scenarios.autopilot import Autopilot  # noqa: E402

SCENARIOS = {"one_car": "valex/RoundaboutOneCar-v0", "two_cars": "valex/RoundaboutTwoCars-v0"}


def _policies():
    rng = np.random.default_rng(0)
    return {
        "autopilot": Autopilot(),
        "no_yield": Autopilot(yield_=False),
        "random": lambda e: rng.uniform(-1, 1, 2).astype(np.float32),
    }


def steps_per_s(env_id: str, act, seconds: float) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    steps, seed, t0 = 0, 0, time.perf_counter()
    while True:
        _, _, term, trunc, _ = env.step(act(env))
        steps += 1
        if term or trunc:
            seed += 1
            env.reset(seed=seed)
        if steps % 64 == 0 and time.perf_counter() - t0 >= seconds:
            return steps / (time.perf_counter() - t0)


def outcomes(env_id: str, act, episodes: int) -> dict:
    env = gym.make(env_id)
    count, lengths = Counter(), []
    for seed in range(episodes):
        env.reset(seed=seed)
        n = 0
        while True:
            _, _, term, trunc, info = env.step(act(env))
            n += 1
            if term or trunc:
                break
        count[info["outcome"]] += 1
        lengths.append(n)
    return {
        "episodes": episodes,
        "success_rate": count["success"] / episodes,
        "outcomes": dict(sorted(count.items())),
        "mean_length": float(np.mean(lengths)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--expert-episodes", type=int, default=1000)
    ap.add_argument("--no-yield-episodes", type=int, default=500)
    ap.add_argument("--random-episodes", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    figures = {
        "steps_per_s": {},
        "expert_success_rate": {},
        "no_yield_success_rate": {},
        "random_success_rate": {},
        "detail": {},
    }
    for name, env_id in SCENARIOS.items():
        pols = _policies()
        rates = {k: [] for k in ("autopilot", "random")}
        for _ in range(args.rounds):  # interleaved, so load from other processes hits both alike
            for k in rates:
                rates[k].append(steps_per_s(env_id, pols[k], args.seconds))
        figures["steps_per_s"][name] = {k: round(statistics.median(v)) for k, v in rates.items()}
        detail = {"steps_per_s_rounds": {k: [round(x) for x in v] for k, v in rates.items()}}
        for key, pol, n in (
            ("expert", "autopilot", args.expert_episodes),
            ("no_yield", "no_yield", args.no_yield_episodes),
            ("random", "random", args.random_episodes),
        ):
            r = outcomes(env_id, _policies()[pol], n)
            figures[f"{key}_success_rate"][name] = r["success_rate"]
            detail[key] = r
            print(name, key, r, file=sys.stderr, flush=True)
        figures["detail"][name] = detail
    write_result(
        "roundabout-env",
        figures,
        notes=(
            "5 Hz policy on a 15 Hz simulation, 25 s limit; episode i reset with seed i. steps_per_s: env.step + reset "
            "+ the action's own cost, one process pinned to one core, median of rounds. expert = valex.scenarios.autopilot "
            "(route steering, IDM at 9 m/s, yield at the merge); no_yield = the same without the yield rule, which shows "
            "that the scenarios need interaction; random = uniform actions in [-1, 1]^2. highway-env's own roundabout-v0 "
            "ran ~35 steps/s here (docs/design.md §7)."
        ),
    )


if __name__ == "__main__":
    main()
