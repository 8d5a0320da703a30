"""M1 (PPO) on MuJoCo through the whole valex stack, several seeds: the learning claim of issue 4.

    .venv/bin/python bench/repro/m1_mujoco.py --env Hopper-v5 --seeds 1 2 3 [--total-steps N] [--local-actors 1]

For each seed runs `valex-learner train --config configs/<env>-m1.toml --seed S` with local
actors on loopback, then reads the run's eval.json (10 deterministic episodes of πi) and the last
training episodic return (mean of the last 100 training episodes, stochastic policy — the
figure CleanRL reports). Results are merged into bench/results/m1-mujoco.json under the env id,
rewritten after every seed so a partial sweep is never lost."""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, write_result  # noqa: E402

PRESET = {
    "Hopper-v5": "hopper",
    "HalfCheetah-v5": "halfcheetah",
    "Walker2d-v5": "walker2d",
    "MountainCarContinuous-v0": "mountaincar",
}
# CleanRL ppo_continuous_action, 1M steps, *-v4 (its published benchmark table).
CLEANRL = {
    "Hopper-v5": "2383 ± 272 (Hopper-v4)",
    "HalfCheetah-v5": "1443 ± 46 (HalfCheetah-v4)",
    "Walker2d-v5": "2288 ± 572 (Walker2d-v4)",
}


def run_seed(env_id: str, seed: int, total_steps: int | None, actors: int, backend: str = "gymnasium") -> dict:
    """One training run of the preset; ``backend`` is its env.backend (gymnasium or envpool)."""
    preset = ROOT / "configs" / f"{PRESET[env_id]}-m1.toml"
    tag = f"{PRESET[env_id]}-s{seed}" + ("" if backend == "gymnasium" else f"-{backend}")
    run_dir = ROOT / "runs" / "bench-m1" / tag
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(preset),
        "--seed",
        str(seed),
        "--local-actors",
        str(actors),
        "--run-dir",
        str(run_dir),
        "--name",
        f"bench-{tag}",
        "--env-backend",
        backend,
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--overwrite",
    ]
    if total_steps:
        cmd += ["--total-steps", str(total_steps)]
    print("+", " ".join(cmd), flush=True)
    t0 = time.time()
    subprocess.run(cmd, cwd=ROOT, check=True)
    wall = time.time() - t0
    ev = json.loads((run_dir / "eval.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    train_ret = next((r["charts/episodic_return"] for r in reversed(rows) if "charts/episodic_return" in r), None)
    return {
        "seed": seed,
        "backend": backend,
        "eval_return": ev["mean"],
        "eval_std": ev["std"],
        "train_return": train_ret,
        "steps": rows[-1]["global_step"],
        "wall_s": round(wall, 1),
        "sps": round(rows[-1]["global_step"] / wall, 1),
    }


def summarise(runs: list) -> dict:
    ev = [r["eval_return"] for r in runs]
    tr = [r["train_return"] for r in runs if r["train_return"] is not None]
    sd = lambda xs: statistics.pstdev(xs) if len(xs) > 1 else 0.0  # noqa: E731
    return {
        "returns": ev,
        "mean": round(statistics.mean(ev), 1),
        "std": round(sd(ev), 1),
        "train_returns": tr,
        "train_mean": round(statistics.mean(tr), 1) if tr else None,
        "train_std": round(sd(tr), 1) if tr else None,
        "steps": runs[0]["steps"],
        "wall_s": [r["wall_s"] for r in runs],
        "sps": [r["sps"] for r in runs],
        "seeds": [r["seed"] for r in runs],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="Hopper-v5", choices=sorted(PRESET))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--total-steps", type=int, help="override the preset's 1M (partial runs are labelled by steps)")
    ap.add_argument("--local-actors", type=int, default=2)
    a = ap.parse_args()
    path = ROOT / "bench" / "results" / "m1-mujoco.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    figures = previous.get("figures", {})
    runs = []
    for seed in a.seeds:
        runs.append(run_seed(a.env, seed, a.total_steps, a.local_actors))
        figures[a.env] = {
            **summarise(runs),
            "cleanrl_1m": CLEANRL.get(a.env),
            "command": " ".join(["python", *sys.argv]),
        }
        write_result(
            "m1-mujoco",
            figures,
            "eval = mean of 10 deterministic episodes of πi after training (eval.json); "
            "train = mean return of the last 100 training episodes (stochastic policy, CleanRL's figure). "
            "mean/std over seeds (population std). Preset configs/<env>-m1.toml (batch 2048 = 2 local actors x 1 env x 1024 steps, sync mode), on loopback.",
        )


if __name__ == "__main__":
    main()
