"""M2 variants on one env: the preset with `--set` overrides, a short budget, to see which knob
moves M2 where it loses to M1 (the issue's "try λ and η before calling it").

    .venv/bin/python lab/probes/m2_probe.py --env Walker2d-v5 --total-steps 300000 --seeds 1 \\
        --variant base: --variant lam0.02:selector.lambda=0.02 --variant own:selector.policy_data=own

A variant is NAME:KEY=VALUE[,KEY=VALUE...] (empty after the colon: the preset as is). Per run:
final deterministic evaluation, last training return, mean exploit share, final σ of πi.
Results are merged into bench/results/m2-probe.json under the env id, rewritten after each run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402
from m1_vs_m2 import PRESET, run  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, choices=sorted(PRESET))
    ap.add_argument("--variant", action="append", required=True, metavar="NAME:KEY=VALUE,...")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--total-steps", type=int, default=300_000)
    ap.add_argument("--local-actors", type=int, default=2)
    a = ap.parse_args()
    opts = argparse.Namespace(
        local_actors=a.local_actors, eval_every=1_000_000, eval_episodes=10, total_steps=a.total_steps
    )
    path = ROOT / "bench" / "results" / "m2-probe.json"
    figures = json.loads(path.read_text()).get("figures", {}) if path.exists() else {}
    for spec in a.variant:
        name, _, sets = spec.partition(":")
        extra = [x for kv in sets.split(",") if kv for x in ("--set", kv)]
        runs = []
        for seed in a.seeds:
            r = run(a.env, "m2", seed, f"probe-{name}", extra, opts)
            d = ROOT / "runs/bench-m1-vs-m2" / f"{PRESET[a.env]}-probe-{name}-m2-s{seed}"
            rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
            runs.append(
                {
                    "seed": seed,
                    "final_return": round(r["final_return"], 1),
                    "train_return_last": round(
                        next(
                            (x["charts/episodic_return"] for x in reversed(rows) if "charts/episodic_return" in x),
                            float("nan"),
                        ),
                        1,
                    ),
                    "exploit_share_mean": round(sum(x["selector/exploit_share"] for x in rows) / len(rows), 3),
                    "exploit_std_last": round(rows[-1]["exploit/std"], 3),
                    "steps": r["steps"],
                }
            )
            figures.setdefault(a.env, {})[name] = {"sets": sets, "runs": runs}
            write_result(
                "m2-probe",
                figures,
                "Short M2 runs on configs/<env>-m2.toml with --set overrides (a variant's sets), 2 local actors. "
                "final_return = deterministic evaluation of πi (10 episodes) at the end; train_return_last = mean of "
                "the last 100 training episodes (behaviour policy); exploit_share_mean over iterations; "
                "exploit_std_last = πi's mean σ at the end.",
            )


if __name__ == "__main__":
    main()
