"""The ICM's stop-gradient switch, measured: M2 on MountainCarContinuous-v0 with the forward
loss's target φ(s') held fixed (`icm.forward_target_grad = false`, the default) and with it
trained through (`true`), same seeds and budget.

    .venv/bin/python lab/probes/icm_stopgrad.py [--seeds 1 2 3] [--total-steps 300000]

Per run: the final deterministic evaluation, and along training the ICM's feature scale
(`icm/feature_rms`, RMS of φ(s) over the batch), forward loss and raw intrinsic reward — a
collapsing encoder shows as features and reward shrinking together. Writes
bench/results/icm-stopgrad.json; run folders in runs/bench-icm-stopgrad/.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402
from m1_vs_m2 import free_port  # noqa: E402

KEYS = ("icm/feature_rms", "icm/forward_loss", "icm/reward_raw_mean", "selector/exploit_share")


def run(seed: int, target_grad: bool, total_steps: int) -> dict:
    tag = "through" if target_grad else "stopped"
    run_dir = ROOT / "runs" / "bench-icm-stopgrad" / f"{tag}-s{seed}"
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / "configs/mountaincar-m2.toml"),
        "--seed",
        str(seed),
        "--local-actors",
        "1",
        "--run-dir",
        str(run_dir),
        "--name",
        f"sg-{tag}-{seed}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--overwrite",
        "--total-steps",
        str(total_steps),
        "--set",
        f"icm.forward_target_grad={str(target_grad).lower()}",
    ]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    final = json.loads((run_dir / "eval.json").read_text())
    n = len(rows)
    at = {"first": rows[0], "quarter": rows[n // 4], "half": rows[n // 2], "last": rows[-1]}
    return {
        "seed": seed,
        "final_return": round(final["mean"], 2),
        **{k.split("/")[1]: {w: round(r[k], 4) for w, r in at.items()} for k in KEYS},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--total-steps", type=int, default=300_000)
    a = ap.parse_args()
    figures = {}
    for target_grad in (False, True):
        key = "target_grad" if target_grad else "stop_gradient"
        runs = []
        for seed in a.seeds:
            runs.append(run(seed, target_grad, a.total_steps))
            figures[key] = {
                "final_returns": [r["final_return"] for r in runs],
                "mean_final_return": round(statistics.mean(r["final_return"] for r in runs), 2),
                "feature_rms_last_over_first": [
                    round(r["feature_rms"]["last"] / r["feature_rms"]["first"], 3) for r in runs
                ],
                "reward_raw_last": [r["reward_raw_mean"]["last"] for r in runs],
                "runs": runs,
            }
            write_result(
                "icm-stopgrad",
                figures,
                "M2 on MountainCarContinuous-v0 (configs/mountaincar-m2.toml) with icm.forward_target_grad false "
                "(stop_gradient, the default) and true (target_grad), same seeds and budget. Per run, at the "
                "first, quarter, half and last iteration: feature_rms = RMS of φ(s) over the batch, forward_loss, "
                "reward_raw_mean (η/2‖φ̂' − φ'‖² before scaling), exploit_share; final_return = deterministic "
                "evaluation of πi (10 episodes).",
            )


if __name__ == "__main__":
    main()
