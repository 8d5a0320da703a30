"""The paper's Table I on highway-env: success rate over 50 deterministic trials of πi for M1,
M2 and M3 on both roundabout scenarios, several seeds, one budget.

    .venv/bin/python bench/repro/roundabout_table1.py [--scenarios one two] [--methods m1 m2 m3]
        [--seeds 1 2 3] [--total-steps 200000] [--demos-dir demos]

Each run is `valex-learner train --config configs/roundabout-<scenario>-<method>.toml --seed S`
with two local actors on loopback; M3 reads `<demos-dir>/roundabout-<scenario>.npz` (recorded
first with `valex record-expert`, 1000 autopilot episodes, successful ones kept). The figure per
run is the final evaluation's success rate (eval.json, `eval.episodes` = 50 trials). Runs go
seed-major (seed 1 of every scenario and method first), so a sweep cut short still covers every
cell. Beside the learners the file records the scenario's expert, random and no-yield success
rates and its steps/s from bench/results/roundabout-env.json, and the demonstrations' size.

Results go to bench/results/roundabout-table1.json, rewritten after every run; run folders to
runs/bench-table1/.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, dumps, free_port, run_learner, write_result  # noqa: E402

ENV = {"one": "valex/RoundaboutOneCar-v0", "two": "valex/RoundaboutTwoCars-v0"}
PAPER = {"one": {"m1": 0.0, "m2": 0.62, "m3": 1.0}, "two": {"m1": 0.0, "m2": 0.28, "m3": 0.72}}


def run(scenario: str, method: str, seed: int, a) -> dict:
    name = f"roundabout-{scenario}-{method}-s{seed}"
    run_dir = ROOT / "runs" / "bench-table1" / name
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / "configs" / f"roundabout-{scenario}-{method}.toml"),
        "--seed",
        str(seed),
        "--local-actors",
        "2",
        "--run-dir",
        str(run_dir),
        "--name",
        f"t1-{name}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--overwrite",
    ]
    if a.total_steps:
        cmd += ["--total-steps", str(a.total_steps)]
    if method == "m3":
        cmd += ["--set", f'gail.demos="{a.demos_dir / f"roundabout-{scenario}.npz"}"']
    wall, final, rows = run_learner(cmd, run_dir)
    evals = [(r["eval/global_step"], r["eval/success_rate"]) for r in rows if "eval/success_rate" in r]
    evals.append((final["global_step"], final["success_rate"]))
    return {
        "seed": seed,
        "success_rate": final["success_rate"],
        "trials": final["episodes"],
        "final_return": round(final["mean"], 3),
        "steps": rows[-1]["global_step"],
        "wall_s": round(wall, 1),
        "eval_curve": [[s, x] for s, x in evals],
        **training_figures(rows),
    }


def training_figures(rows: list) -> dict:
    """What the training episodes and the selector did, from a run's metrics.jsonl rows."""
    train = [(r["global_step"], r["charts/success_rate"]) for r in rows if "charts/success_rate" in r]
    share = [(r["global_step"], r["selector/exploit_share"]) for r in rows]
    return {
        "max_train_success_rate": max((x for _, x in train), default=None),
        "steps_to_train_success_0.9": next((s for s, x in train if x >= 0.9), None),
        "explore_share_mean": round(1 - sum(x for _, x in share) / len(share), 3),
        "train_success_curve": [[s, round(x, 3)] for s, x in train[:: max(1, len(train) // 40)]],
        "exploit_share_curve": [[s, round(x, 3)] for s, x in share[:: max(1, len(share) // 40)]],
    }


def scenario_facts(scenario: str, a) -> dict:
    """The env benchmark's figures and the demonstrations' size, where they exist."""
    out = {}
    env_bench = ROOT / "bench" / "results" / "roundabout-env.json"
    if env_bench.exists():
        figs = json.loads(env_bench.read_text())["figures"]
        key = {"one": "one_car", "two": "two_cars"}[scenario]
        for k in ("expert_success_rate", "random_success_rate", "no_yield_success_rate", "steps_per_s"):
            if key in figs.get(k, {}):
                out[k] = figs[k][key]
    demos = a.demos_dir / f"roundabout-{scenario}.npz"
    if demos.exists():
        with np.load(demos) as z:
            meta = json.loads(bytes(z["metadata"]).decode())
            out["demo_episodes"] = int(len(z["returns"]))
            out["demo_transitions"] = int(len(z["episode_starts"]))
            out["demo_recorded_episodes"] = meta.get("episodes")
            out["demo_source"] = meta.get("source")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", choices=list(ENV), default=list(ENV))
    ap.add_argument("--methods", nargs="+", choices=["m1", "m2", "m3"], default=["m1", "m2", "m3"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--total-steps", type=int, help="override the presets' budget")
    ap.add_argument("--demos-dir", type=Path, default=ROOT / "demos")
    ap.add_argument(
        "--refresh-facts",
        action="store_true",
        help="only re-read roundabout-env.json, the demonstrations and the run folders into the results file",
    )
    a = ap.parse_args()
    a.demos_dir = a.demos_dir.resolve()
    path = ROOT / "bench" / "results" / "roundabout-table1.json"
    if a.refresh_facts:
        old = json.loads(path.read_text())
        for scenario, cells in old["figures"].items():
            cells.update(scenario_facts(scenario, a))
            # Figures added to the script after the runs, recomputed from their run folders.
            for method in ("m1", "m2", "m3"):
                for r in cells.get(method, {}).get("runs", []):
                    metrics = (
                        ROOT
                        / "runs"
                        / "bench-table1"
                        / f"roundabout-{scenario}-{method}-s{r['seed']}"
                        / "metrics.jsonl"
                    )
                    if metrics.exists():
                        r.update(training_figures([json.loads(line) for line in metrics.read_text().splitlines()]))
        runs = old.get("runs_made", f"the runs were made at commit {old['commit']} by `{old['command']}`")
        out = write_result(
            "roundabout-table1", old["figures"], NOTES + " " + runs + "; scenario facts refreshed since."
        )
        result = json.loads(out.read_text())
        result["runs_made"] = runs
        out.write_text(dumps(result) + "\n")
        return
    for seed in a.seeds:
        for scenario in a.scenarios:
            for method in a.methods:
                r = run(scenario, method, seed, a)
                # Re-read before writing: another sweep may have added cells meanwhile.
                figures = json.loads(path.read_text()).get("figures", {}) if path.exists() else {}
                cell = figures.setdefault(scenario, {}).setdefault(method, {"runs": []})
                cell["runs"] = [x for x in cell["runs"] if x["seed"] != seed] + [r]
                cell["runs"].sort(key=lambda x: x["seed"])
                rates = [x["success_rate"] for x in cell["runs"]]
                cell.update(
                    {
                        "success_rates": rates,
                        "seeds": [x["seed"] for x in cell["runs"]],
                        "mean": round(statistics.mean(rates), 4),
                        "std": round(statistics.pstdev(rates), 4) if len(rates) > 1 else 0.0,
                        "steps": r["steps"],
                        "wall_s": [x["wall_s"] for x in cell["runs"]],
                        "paper_success_rate": PAPER[scenario][method],
                        "command": " ".join(["python", *sys.argv]),
                    }
                )
                figures[scenario].update(scenario_facts(scenario, a))
                figures[scenario]["env_id"] = ENV[scenario]
                write_result("roundabout-table1", figures, NOTES)


NOTES = (
    "Table I analog. Per scenario and method: success_rates = final deterministic evaluation of πi (50 "
    "trials, eval.json) per seed, mean/std over seeds (population std), steps = training budget, wall_s per "
    "run (2 local actors x 4 envs, batch 2048, sync mode, presets configs/roundabout-<scenario>-<method>.toml). "
    "eval_curve = [step, success rate of 50 trials] every 20 iterations; train_success_curve = share of the "
    "last 100 training episodes (behaviour policy) that succeeded; max_train_success_rate its maximum and "
    "steps_to_train_success_0.9 the first step it reached 0.9; explore_share_mean = share of all steps the "
    "selector gave to πe. expert/random/no_yield success rates and "
    "steps_per_s come from bench/results/roundabout-env.json; demo_episodes = successful autopilot episodes "
    "kept in the M3 demonstrations. paper_success_rate = the paper's CARLA figure for comparison."
)


if __name__ == "__main__":
    main()
