"""M1 (PPO) against M2 (+ πe on the ICM reward + the Policy Selector) through the whole valex
stack, several seeds, same budget: the learning claims of the M2 issue.

    .venv/bin/python bench/repro/m1_vs_m2.py mcc [--seeds 1 .. 10] [--total-steps 300000]
    .venv/bin/python bench/repro/m1_vs_m2.py mujoco --env Hopper-v5 [--seeds 1 2 3] [--total-steps 1000000]

Each run is `valex-learner train --config configs/<env>-<method>.toml --seed S` with local actors
on loopback and a deterministic evaluation of πi every `--eval-every` iterations; the final
figure is the run's eval.json (10 deterministic episodes). `mcc` runs two settings: `standard`
(the presets: observation and reward normalisation) and `no_reward_norm` (`--set
reward.normalize=false`, where plain PPO is known to learn to stand still). MountainCar counts a
seed as solved when every episode of its final evaluation reached the flag (return > 0: the
+100 at the flag always exceeds the action cost, at most 0.1 · 999), and its steps-to-goal is
the env step of the first evaluation whose every episode reached the flag.

Results go to bench/results/mcc-m1-vs-m2.json or mujoco-m1-vs-m2.json (by env id), rewritten
after every run so a partial sweep is never lost; run folders to runs/bench-m1-vs-m2/.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, run_learner, write_result  # noqa: E402

PRESET = {
    "Hopper-v5": "hopper",
    "HalfCheetah-v5": "halfcheetah",
    "Walker2d-v5": "walker2d",
    "MountainCarContinuous-v0": "mountaincar",
}
MCC_SETTINGS = {"standard": [], "no_reward_norm": ["--set", "reward.normalize=false"]}


def run(env_id: str, method: str, seed: int, tag: str, extra: list, a) -> dict:
    name = f"{PRESET[env_id]}-{tag}-{method}-s{seed}"
    run_dir = ROOT / "runs" / "bench-m1-vs-m2" / name
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / "configs" / f"{PRESET[env_id]}-{method}.toml"),
        "--seed",
        str(seed),
        "--local-actors",
        str(a.local_actors),
        "--run-dir",
        str(run_dir),
        "--name",
        f"b-{name}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--overwrite",
        "--set",
        f"eval.every_iterations={a.eval_every}",
        "--set",
        f"eval.episodes={a.eval_episodes}",
        *extra,
    ]
    if a.total_steps:
        cmd += ["--total-steps", str(a.total_steps)]
    wall, final, rows = run_learner(cmd, run_dir)
    evals = [
        (r["eval/global_step"], r["eval/return_mean"], r["eval/return_min"]) for r in rows if "eval/global_step" in r
    ]
    evals.append((final["global_step"], final["mean"], min(final["returns"])))
    train = [(r["global_step"], r["charts/episodic_return"]) for r in rows if "charts/episodic_return" in r]
    share = [(r["global_step"], r["selector/exploit_share"]) for r in rows]
    return {
        "seed": seed,
        "final_return": final["mean"],
        "final_min": min(final["returns"]),
        "steps": rows[-1]["global_step"],
        "wall_s": round(wall, 1),
        "eval_curve": [[s, round(m, 2)] for s, m, _ in evals],
        "first_all_reached": next((s for s, _, lo in evals if lo > 0), None),
        "train_curve": [[s, round(x, 2)] for s, x in train[:: max(1, len(train) // 50)]],
        "exploit_share_curve": [[s, round(x, 3)] for s, x in share[:: max(1, len(share) // 50)]],
    }


def summarise(runs: list, mcc: bool) -> dict:
    ret = [r["final_return"] for r in runs]
    out = {
        "returns": [round(x, 2) for x in ret],
        "mean": round(statistics.mean(ret), 2),
        "std": round(statistics.pstdev(ret), 2) if len(ret) > 1 else 0.0,
        "steps": runs[0]["steps"],
        "seeds": [r["seed"] for r in runs],
        "wall_s": [r["wall_s"] for r in runs],
    }
    if mcc:
        firsts = [r["first_all_reached"] for r in runs]
        out["solved"] = sum(r["final_min"] > 0 for r in runs)
        out["reached_goal_at_some_eval"] = sum(f is not None for f in firsts)
        # Seeds that never reached the goal count as later than any that did.
        ordered = sorted(f if f is not None else float("inf") for f in firsts)
        med = statistics.median(ordered)
        out["median_steps_to_goal"] = None if med == float("inf") else med
        out["steps_to_goal"] = firsts
    out["runs"] = runs
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("suite", choices=["mcc", "mujoco"])
    ap.add_argument("--env", default="Hopper-v5", help="mujoco: the env id")
    ap.add_argument("--seeds", type=int, nargs="+")
    ap.add_argument("--methods", nargs="+", default=["m1", "m2"])
    ap.add_argument("--settings", nargs="+", default=list(MCC_SETTINGS), help="mcc: which settings")
    ap.add_argument("--total-steps", type=int, help="override the presets' budget")
    ap.add_argument("--eval-every", type=int, help="iterations between evaluations (mcc 5, mujoco 25)")
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--local-actors", type=int, help="mcc 1, mujoco 2")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every run (e.g. selector.lambda=0.02); needs --variant",
    )
    ap.add_argument(
        "--variant",
        help="name under which runs are recorded, <method>:<variant>: required with --set, "
        "and a label for any other departure (e.g. another seed set)",
    )
    a = ap.parse_args()
    if a.set and not a.variant:
        ap.error("--set needs --variant: a variant is recorded beside the presets' runs")
    mcc = a.suite == "mcc"
    env_id = "MountainCarContinuous-v0" if mcc else a.env
    a.seeds = a.seeds or (list(range(1, 11)) if mcc else [1, 2, 3])
    a.eval_every = a.eval_every or (5 if mcc else 25)
    a.local_actors = a.local_actors or (1 if mcc else 2)
    if mcc:
        a.total_steps = a.total_steps or 300_000
    name = "mcc-m1-vs-m2" if mcc else "mujoco-m1-vs-m2"
    path = ROOT / "bench" / "results" / f"{name}.json"
    settings = {k: MCC_SETTINGS[k] for k in a.settings} if mcc else {env_id: []}
    sets = [x for kv in a.set for x in ("--set", kv)]
    for tag, extra in settings.items():
        for method in a.methods:
            runs = []
            key = f"{method}:{a.variant}" if a.variant else method
            for seed in a.seeds:
                runs.append(
                    run(
                        env_id,
                        method,
                        seed,
                        (tag if mcc else "mj") + (f"-{a.variant}" if a.variant else ""),
                        extra + sets,
                        a,
                    )
                )
                # Re-read before writing: sweeps of other envs or variants may run beside this one.
                figures = json.loads(path.read_text()).get("figures", {}) if path.exists() else {}
                figures.setdefault(tag, {})[key] = {
                    **summarise(runs, mcc),
                    **({"sets": a.set} if a.set else {}),
                    "command": " ".join(["python", *sys.argv]),
                }
                write_result(name, figures, NOTES_MCC if mcc else NOTES_MUJOCO)


NOTES_MCC = (
    "MountainCarContinuous-v0, presets configs/mountaincar-m1.toml and mountaincar-m2.toml (CleanRL PPO "
    "settings, 1 local actor x 1 env, batch 2048, sync mode); standard = observation and reward "
    "normalisation, no_reward_norm = --set reward.normalize=false (M2's intrinsic stream keeps its own scaler). "
    "returns = final deterministic evaluation (10 episodes) per seed; solved = seeds whose final evaluation "
    "reached the flag in every episode; steps_to_goal = env step of the first periodic evaluation (5 episodes "
    "every 5 iterations) reaching the flag in every episode, median over seeds with never = infinity. "
    "Curves: eval_curve [step, mean], train_curve [step, mean of the last 100 training episodes], "
    "exploit_share_curve [step, share of steps the selector gave to πi]."
)
NOTES_MUJOCO = (
    "By env id: M1 vs M2 with presets configs/<env>-m1.toml and <env>-m2.toml (2 local actors x 1 env, "
    "batch 2048, sync mode). returns = final deterministic evaluation (10 episodes of πi) per seed, "
    "mean/std over seeds (population std); eval_curve = [step, mean of 5 deterministic episodes] every 25 "
    "iterations; train_curve = [step, mean of the last 100 training episodes (behaviour policy)]."
)


if __name__ == "__main__":
    main()
