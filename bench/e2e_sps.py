"""End-to-end training SPS on Hopper-v5: valex M1 and M2 (learner + local actors over zenoh) beside
Stable-Baselines3 PPO, optionally CleanRL's ppo_continuous_action, and the raw single-process
gymnasium loop with random actions — one script, one run, same machine.

    .venv/bin/python bench/e2e_sps.py --bench-python /work/bench-venv/bin/python [--cleanrl PATH]

SB3 (and torch) are not project dependencies: install them into a separate venv,
`python3 -m venv /work/bench-venv && /work/bench-venv/bin/pip install stable-baselines3 "gymnasium[mujoco]"`,
and pass its interpreter. Every contender does PPO with batch 2048, 10 epochs, minibatch 64.
valex's SPS is measured between the end of its first iteration and the end of its last
(start-up and the first weights excluded); SB3's and CleanRL's over their whole `learn`.
Writes bench/results/e2e-sps.json."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, free_port, write_result  # noqa: E402

ENV = "Hopper-v5"


def valex_sps(steps: int, actors: int, envs: int, method: str = "m1") -> float:
    run_dir = Path(tempfile.mkdtemp(prefix="valex-sps-"))
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / f"configs/hopper-{method}.toml"),
        "--local-actors",
        str(actors),
        "--envs-per-actor",
        str(envs),
        "--total-steps",
        str(steps),
        "--run-dir",
        str(run_dir),
        "--name",
        f"sps-{actors}x{envs}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
    ]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-1]
    return (last["global_step"] - first["global_step"]) / (last["wall_s"] - first["wall_s"])


SB3 = """
import time, gymnasium as gym, torch
from stable_baselines3 import PPO
torch.set_num_threads({threads})
model = PPO("MlpPolicy", gym.make("{env}"), n_steps=2048, batch_size=64, n_epochs=10, device="cpu", seed=1, verbose=0)
t = time.perf_counter(); model.learn(total_timesteps={steps}); dt = time.perf_counter() - t
print({steps} / dt)
"""

RAW = """
import time, gymnasium as gym
env = gym.make("{env}"); env.reset(seed=0); a = env.action_space; a.seed(0)
n, t = 0, time.perf_counter()
while n < {steps}:
    _, _, term, trunc, _ = env.step(a.sample()); n += 1
    if term or trunc: env.reset()
print(n / (time.perf_counter() - t))
"""


def run_py(python: str, code: str) -> float:
    out = subprocess.run([python, "-c", textwrap.dedent(code)], capture_output=True, text=True, check=True).stdout
    return float(out.strip().splitlines()[-1])


def cleanrl_sps(python: str, path: str, steps: int) -> float:
    t = time.perf_counter()
    out = subprocess.run(
        [python, path, "--env-id", ENV, "--total-timesteps", str(steps), "--no-cuda"],
        capture_output=True,
        text=True,
        check=True,
        cwd=tempfile.mkdtemp(),
    ).stdout
    sps = [float(m) for m in re.findall(r"SPS:\s*([0-9.]+)", out)]
    return sps[-1] if sps else steps / (time.perf_counter() - t)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench-python", required=True, help="interpreter with stable-baselines3 and torch")
    ap.add_argument("--cleanrl", help="path to CleanRL's ppo_continuous_action.py (optional)")
    ap.add_argument("--steps", type=int, default=40960)
    a = ap.parse_args()
    raw = run_py(sys.executable, RAW.format(env=ENV, steps=30000))
    v21 = valex_sps(a.steps, 2, 1)
    v28 = valex_sps(a.steps, 2, 8)
    v11 = valex_sps(a.steps, 1, 1)
    m21 = valex_sps(a.steps, 2, 1, "m2")
    m28 = valex_sps(a.steps, 2, 8, "m2")
    sb3 = run_py(a.bench_python, SB3.format(env=ENV, steps=a.steps, threads=1))
    sb3_2 = run_py(a.bench_python, SB3.format(env=ENV, steps=a.steps, threads=2))
    clean = cleanrl_sps(a.bench_python, a.cleanrl, a.steps) if a.cleanrl else None
    best_sb3 = max(sb3, sb3_2)
    figures = {
        "valex_sps": round(v21, 1),
        "valex_sps_2x8": round(v28, 1),
        "valex_sps_1x1": round(v11, 1),
        "m2_sps": round(m21, 1),
        "m2_sps_2x8": round(m28, 1),
        "m2_over_m1": round(m21 / v21, 3),
        "m2_over_m1_2x8": round(m28 / v28, 3),
        "sb3_sps": round(best_sb3, 1),
        "sb3_sps_1thread": round(sb3, 1),
        "sb3_sps_2threads": round(sb3_2, 1),
        "cleanrl_sps": None if clean is None else round(clean, 1),
        "raw_env_sps": round(raw, 1),
        "speedup_vs_sb3": round(v21 / best_sb3, 2),
        "speedup_vs_sb3_2x8": round(v28 / best_sb3, 2),
        "fraction_of_raw": round(v21 / raw, 2),
        "fraction_of_raw_2x8": round(v28 / raw, 2),
        "steps": a.steps,
    }
    write_result(
        "e2e-sps",
        figures,
        "valex_sps: the presets' layout, 2 local actors x 1 env (batch 2048 = 2 x 1024 steps); _2x8: 2 actors "
        "x 8 envs x 128 steps; _1x1: one actor, one env, as CleanRL/SB3. m2_*: the same layouts with "
        "configs/hopper-m2.toml (πi and πe, ICM, selector), m2_over_m1 their ratio to M1's. sb3_sps is the faster of 1 and 2 "
        "torch threads. raw_env_sps: one process, random actions, env.step + reset only. cleanrl_sps null "
        "unless --cleanrl is given.",
    )


if __name__ == "__main__":
    main()
