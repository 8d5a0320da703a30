"""How the Policy Selector's threshold λ shapes M2 on MountainCarContinuous-v0: the preset
(configs/mountaincar-m2.toml, 300k steps) with `--set selector.lambda=λ` for a few λ and seeds.

    .venv/bin/python lab/probes/lambda_probe.py [--lambdas 0.01 0.03 0.1 0.5] [--seeds 1 2]

Per λ: final deterministic evaluation per seed, the exploit share over training and the
largest batch-mean D seen. Writes bench/results/mcc-lambda-probe.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402
from m1_vs_m2 import run  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lambdas", type=float, nargs="+", default=[0.01, 0.03, 0.1, 0.5])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args()
    opts = argparse.Namespace(local_actors=1, eval_every=5, eval_episodes=5, total_steps=300_000)
    figures = {}
    for lam in a.lambdas:
        runs = []
        for seed in a.seeds:
            tag = f"lambda{lam:g}"
            r = run("MountainCarContinuous-v0", "m2", seed, tag, ["--set", f"selector.lambda={lam}"], opts)
            rows = [
                json.loads(line)
                for line in (ROOT / "runs/bench-m1-vs-m2" / f"mountaincar-{tag}-m2-s{seed}" / "metrics.jsonl")
                .read_text()
                .splitlines()
            ]
            shares = [x["selector/exploit_share"] for x in rows]
            runs.append(
                {
                    "seed": seed,
                    "final_return": round(r["final_return"], 2),
                    "steps_to_goal": r["first_all_reached"],
                    "exploit_share_mean": round(sum(shares) / len(shares), 3),
                    "exploit_share_max": round(max(shares), 3),
                    "kl_mean_max": round(max(x["selector/kl_mean"] for x in rows), 4),
                    "eval_curve": r["eval_curve"],
                }
            )
            figures[f"{lam:g}"] = {"final_returns": [x["final_return"] for x in runs], "runs": runs}
            write_result(
                "mcc-lambda-probe",
                figures,
                "M2 on MountainCarContinuous-v0, configs/mountaincar-m2.toml with --set selector.lambda=λ, "
                "300k steps, 1 local actor. final_returns = deterministic evaluation of πi (10 episodes); "
                "steps_to_goal = first periodic evaluation (5 episodes every 5 iterations) reaching the flag in "
                "every episode; exploit_share_* over the iterations; kl_mean_max = largest batch mean of D.",
            )


if __name__ == "__main__":
    main()
