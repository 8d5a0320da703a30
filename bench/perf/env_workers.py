"""What ``serve-env --workers`` costs and saves, without the network: one step of K envs through
``EnvBatch`` (the server's own process) and through ``WorkerBatch`` with 1 and 2 worker processes,
same seeds and actions, interleaved round by round (docs/design.md §4 "Worker processes").

    .venv/bin/python bench/perf/env_workers.py [--steps 2000] [--rounds 3] [--out FILE]

``step_us``: median µs per batched step (same-step autoreset, random actions drawn in the loop)
per env and setting; ``dispatch_us_w1``: the one-worker step minus the in-process step, the
cost of handing a step to a worker and back. ``cpu_parallel_speedup``: two processes burning
pure Python beside one doing both in turn, the most two workers could save on this host.
Writes bench/results/env-workers.json."""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import write_result  # noqa: E402

from valex.envserver.batch import EnvBatch  # noqa: E402
from valex.envserver.workers import WorkerBatch  # noqa: E402

ENVS = (("Pendulum-v1", 8), ("Hopper-v5", 8))


def step_us(batch, k: int, act: int, steps: int) -> float:
    rng = np.random.default_rng(0)
    batch.reset(np.ones(k, bool), 0, None)
    for _ in range(100):  # warm: caches, the workers' first pages
        batch.step(rng.uniform(-1, 1, k * act), None, True)
    t = time.perf_counter()
    for _ in range(steps):
        batch.step(rng.uniform(-1, 1, k * act), None, True)
    return (time.perf_counter() - t) / steps * 1e6


def burn(n: int) -> float:
    t, x = time.perf_counter(), 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t


def cpu_parallel_speedup(n: int = 5_000_000) -> float:
    t = time.perf_counter()
    burn(n), burn(n)
    alone = time.perf_counter() - t
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(burn, [1000, 1000])  # started
        t = time.perf_counter()
        pool.map(burn, [n, n])
        both = time.perf_counter() - t
    return alone / both


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    ap.add_argument("--rounds", type=int, default=3, help="measurements per setting, interleaved")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    a = ap.parse_args()
    figures: dict = {"steps": a.steps, "rounds": a.rounds, "cpu_parallel_speedup": round(cpu_parallel_speedup(), 2)}
    for env_id, k in ENVS:
        probe = gym.make(env_id)
        spaces = probe.observation_space, probe.action_space
        act = int(np.prod(probe.action_space.shape))
        probe.close()
        batches = {
            "in_process": EnvBatch([gym.make(env_id) for _ in range(k)], *spaces),
            "workers_1": WorkerBatch(env_id, {}, k, 1, *spaces),
            "workers_2": WorkerBatch(env_id, {}, k, 2, *spaces),
        }
        times: dict = {name: [] for name in batches}
        try:
            for _ in range(a.rounds):
                for name, batch in batches.items():
                    times[name].append(step_us(batch, k, act, a.steps))
        finally:
            for batch in batches.values():
                batch.close()
        med = {name: round(statistics.median(ts), 1) for name, ts in times.items()}
        figures[env_id] = {
            "num_envs": k,
            "step_us": med,
            "dispatch_us_w1": round(med["workers_1"] - med["in_process"], 1),
            "workers_2_over_in_process": round(med["workers_2"] / med["in_process"], 3),
        }
    write_result(
        "env-workers",
        figures,
        "One batched step of K envs in this process (EnvBatch) and on worker processes (WorkerBatch, "
        "serve-env --workers), no network; medians over interleaved rounds. workers_2_over_in_process < 1 "
        "means two workers pay.",
        path=a.out,
    )


if __name__ == "__main__":
    main()
