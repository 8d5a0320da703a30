"""Issue 16's figures from the run folders of a suite whose experiments are named <task>.<method>
(lab/suites/m2-screen.toml): per task and method the per-seed figure, its interquartile mean
and 95 % bootstrap CI over seeds, and the task's own measures.

    .venv/bin/python bench/repro/m2_variants.py runs/experiments/m2-screen [--recommended NAME]

With ``--recommended NAME`` naming a variant file (configs/variants/NAME.toml), its settings are
recorded as ``figures.recommended_settings``. Each figure lists the seeds it covers (``seeds``).

The figure of a run:
- roundabout_*: the final success rate (eval.json: deterministic trials of πi); beside it
  `success_rate` (mean over seeds), and per seed the best training success rate (share of the
  last 100 training episodes, behaviour policy), `steps_to_train_success_0.9` (also over seeds:
  per seed and the median, a seed that never got there counting as never; the IQM and its CI
  when every seed got there), `steps_to_first_train_success` (when a training episode first
  succeeded; null: none ever did),
  `steps_to_eval_success_0.9` (the first periodic evaluation of πi at 90 % or more; as the
  training figure, per seed and over seeds: training success counts the behaviour policy's
  episodes, which πe's share holds down), `steps_to_mean_episode_length_124` (the first step the
  mean training episode lasted 124 of the
  125 allowed steps: the policy waits out the time limit), `train_curve` (every 6th iteration:
  step, training success rate, self-imitation positives) and `eval_curve` (periodic evaluations);
- mcc_*: the final evaluation's mean return; `solved` counts seeds whose final evaluation reached
  the flag in every episode (min return > 0), `median_steps_to_goal` is the median over seeds of
  the first periodic evaluation where every episode reached the flag (a seed that never did
  counts as never, so the median is null when half the seeds never did);
- any other task (MuJoCo): the final evaluation's mean return.
Every run also records `exploit_std_final` (πi's σ in the last metrics row, mean over action
dimensions) and, for M2 and M3, `exploit_share_mean`; with `selector.stuck_share`,
`stuck_fraction` (the share of iterations the schedule aimed at the lower share); with
`[improving]`, `improving_fraction` (the share of updates after which its replacements were in
force) and `steps_to_first_improving` (when the progress test first read progress).
A folder without eval.json is an unfinished run: listed, left out of the figures. The results
file is merged seed by seed: a run in the folder replaces the same task, method and seed, and the
seeds, methods and tasks the folder lacks are kept (each run names its `source` suite), so seeds
run in different suites make one figure. `--table1` adds the M1 and M2 roundabout runs of
bench/results/roundabout-table1.json as `m1` and `m2_paper` (source "roundabout-table1") where the
folder has no run of that seed.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
from pathlib import Path

import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, machine, write_result  # noqa: E402

from valex.report.stats import iqm, stratified_bootstrap_ci  # noqa: E402

RUN = re.compile(r"^(?P<task>[A-Za-z0-9_-]+)\.(?P<method>[A-Za-z0-9_]+)-m[123]-s(?P<seed>\d+)$")


def first_at(curve, level: float):
    """The first step of a [step, value] curve whose value reached ``level``; None: never."""
    return next((s for s, x in curve if x >= level), None)


def rows(run: Path) -> list:
    path = run / "metrics.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def one_run(run: Path, task: str) -> dict | None:
    """The figures of one finished run, or None."""
    try:
        final = json.loads((run / "eval.json").read_text())
    except (OSError, ValueError):
        return None
    metrics = rows(run)
    out = {"steps": int(final["global_step"]), "return": float(final["mean"])}
    if task.startswith("roundabout"):
        train = [(r["global_step"], r["charts/success_rate"]) for r in metrics if "charts/success_rate" in r]
        out["figure"] = out["success_rate"] = float(final["success_rate"])
        out["max_train_success_rate"] = max((x for _, x in train), default=None)
        out["steps_to_train_success_0.9"] = first_at(train, 0.9)
        out["steps_to_first_train_success"] = next((s for s, x in train if x > 0), None)  # None: never one
        # The roundabouts' time limit is 125 steps: a mean training episode this long means the ego
        # waits out the clock (neither success nor failure ends the episodes any more).
        out["steps_to_mean_episode_length_124"] = next(
            (r["global_step"] for r in metrics if (r.get("charts/episodic_length") or 0) >= 124), None
        )
        # How training went, every 6th iteration: [step, success rate, self-imitation positives].
        out["train_curve"] = [
            [r["global_step"], r["charts/success_rate"], r.get("sil/positive")]
            for r in metrics[::6]
            if "charts/success_rate" in r
        ]
        out["eval_curve"] = [[r["global_step"], r["eval/success_rate"]] for r in metrics if "eval/success_rate" in r]
        out["steps_to_eval_success_0.9"] = first_at(out["eval_curve"], 0.9)
    elif task.startswith("mcc"):
        out["figure"] = out["return"]
        out["final_min"] = min(final["returns"])
        out["steps_to_goal"] = next(
            (r["eval/global_step"] for r in metrics if "eval/return_min" in r and r["eval/return_min"] > 0), None
        )
    else:
        out["figure"] = out["return"]
    # πi's σ at the end of training (mean over action dimensions): whether it still explores.
    stds = [r["exploit/std"] for r in metrics if "exploit/std" in r]
    out["exploit_std_final"] = round(stds[-1], 3) if stds else None
    shares = [r["selector/exploit_share"] for r in metrics if "selector/exploit_share" in r]
    if shares and any("icm/forward_loss" in r for r in metrics):
        out["exploit_share_mean"] = round(statistics.mean(shares), 3)
    # [improving]: how much of the run the progress test read as progress, and from when.
    readings = [(r["global_step"], r["selector/improving"]) for r in metrics if "selector/improving" in r]
    if readings:
        out["improving_fraction"] = round(sum(on for _, on in readings) / len(readings), 3)
        out["steps_to_first_improving"] = next((step for step, on in readings if on), None)
    # Explore when stuck (selector.stuck_share): the share of iterations the schedule read as stuck.
    targets = [r["selector/target_share"] for r in metrics if "selector/target_share" in r]
    if targets and not readings:
        stuck = tomllib.loads((run / "config.toml").read_text())["selector"]["stuck_share"]
        out["stuck_fraction"] = round(sum(t == stuck for t in targets) / len(targets), 3)
    return out


def task_key(name: str) -> str:
    """The figure's key for an experiment's task: its own name, or for a dm_control task the
    Gymnasium id its folder name spells with "-" for the "/" (``dm_control-cartpole-swingup_sparse-v0``)."""
    return name.replace("dm_control-", "dm_control/", 1) if name.startswith("dm_control-") else name


def table1_runs(path: Path) -> dict:
    """{(task, method): {seed: run figures}} from roundabout-table1.json's M1 and M2 runs."""
    found = {}
    for which, task in (("one", "roundabout_one"), ("two", "roundabout_two")):
        for method, name in (("m1", "m1"), ("m2", "m2_paper")):
            for r in json.loads(path.read_text())["figures"].get(which, {}).get(method, {}).get("runs", []):
                train = r.get("train_success_curve", [])
                found.setdefault((task, name), {})[int(r["seed"])] = {
                    "steps": int(r["steps"]),
                    "return": float(r["final_return"]),
                    "figure": float(r["success_rate"]),
                    "success_rate": float(r["success_rate"]),
                    "max_train_success_rate": max((x for _, x in train), default=None),
                    "steps_to_train_success_0.9": first_at(train, 0.9),
                    "eval_curve": r.get("eval_curve", []),
                    "steps_to_eval_success_0.9": first_at(r.get("eval_curve", []), 0.9),
                    "source": "roundabout-table1",
                }
    return found


def summarise(task: str, runs: dict) -> dict:
    """`runs`: seed → figures of one run (each naming its `source`)."""
    per_seed = {str(s): r["figure"] for s, r in sorted(runs.items())}
    values = list(per_seed.values())
    lo, hi = stratified_bootstrap_ci({task: values})
    out = {
        "per_seed": per_seed,
        "iqm": iqm(values),
        "ci95": [lo, hi],
        "steps": min(r["steps"] for r in runs.values()),
        "seeds": sorted(int(x) for x in runs),
        "runs": {str(s): r for s, r in sorted(runs.items())},
        "source": sorted({r["source"] for r in runs.values()}),
    }
    if task.startswith("roundabout"):
        out["success_rate"] = statistics.mean(values)
        # M3 against GAIL alone: how soon training success (the behaviour policy's episodes)
        # first reached 90 %, and how soon an evaluation of πi did, per seed and over seeds.
        for key in ("steps_to_train_success_0.9", "steps_to_eval_success_0.9"):
            out[key] = first_reached(task, {str(s): r.get(key) for s, r in sorted(runs.items())})
    if task.startswith("mcc"):
        out["solved"] = sum(r["final_min"] > 0 for r in runs.values())
        out["median_steps_to_goal"] = median_or_never(r["steps_to_goal"] for r in runs.values())
    return out


def first_reached(task: str, firsts: dict) -> dict:
    """Per seed, the median (a seed that never got there counting as never) and, when every seed
    got there, the IQM and its CI."""
    reached = [x for x in firsts.values() if x is not None]
    every = len(reached) == len(firsts)
    return {
        "per_seed": firsts,
        "median": median_or_never(firsts.values()),
        "iqm": iqm(reached) if every else None,
        "ci95": list(stratified_bootstrap_ci({task: reached})) if every else None,
    }


def median_or_never(steps) -> float | None:
    """Median of first-reached steps, None (never) counted as later than any; None when half never did."""
    med = statistics.median(sorted(math.inf if s is None else s for s in steps))
    return None if math.isinf(med) else med


def variant_settings(name: str | None) -> dict | None:
    """The keys variant ``name`` sets (configs/variants/<name>.toml, flattened), if it is a file."""
    path = ROOT / "configs" / "variants" / f"{name}.toml"
    if name is None or not path.is_file():
        return None
    out = {}

    def walk(prefix, table):
        for k, v in table.items():
            (walk(f"{prefix}{k}.", v) if isinstance(v, dict) else out.__setitem__(f"{prefix}{k}", v))

    walk("", tomllib.loads(path.read_text()))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="a suite's run folder, e.g. runs/experiments/m2-screen")
    ap.add_argument("--recommended", help="the variant the presets recommend (figures.recommended)")
    ap.add_argument("--table1", type=Path, help="also roundabout-table1.json's M1 and M2 runs (seeds the folder lacks)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "m2-variants.json")
    a = ap.parse_args()
    if not a.folder.is_dir():
        sys.exit(f"error: {a.folder} is not a folder of runs")
    found, unfinished = {}, []
    cpu = machine()
    here = f"{cpu['cpu']} (family {cpu['cpu_family']} model {cpu['cpu_model']})"
    for run in sorted(p for p in a.folder.iterdir() if p.is_dir()):
        m = RUN.match(run.name)
        if not m:
            continue
        r = one_run(run, m["task"])
        if r is None:
            unfinished.append(run.name)
            continue
        r["source"] = a.folder.name
        r["machine"] = here  # recorded where the suite ran: the runs of one suite share a machine
        found.setdefault(task_key(m["task"]), {}).setdefault(m["method"], {})[int(m["seed"])] = r
    if a.table1:
        for (task, method), runs in table1_runs(a.table1).items():
            mine = found.setdefault(task, {}).setdefault(method, {})
            mine.update({s: r for s, r in runs.items() if s not in mine})
    old = json.loads(a.out.read_text()).get("figures", {}) if a.out.exists() else {}
    figures = {k: v for k, v in old.items() if k not in ("recommended", "recommended_settings", "unfinished")}
    # Every method with recorded runs is summarised again (the folder's runs replacing their seeds),
    # so all figures follow this script's definitions.
    for task in sorted(set(found) | set(figures)):
        for method in sorted(set(found.get(task, {})) | set(figures.get(task, {}))):
            before = figures.get(task, {}).get(method, {})
            if "runs" not in before and method not in found.get(task, {}):
                continue  # a figure without its runs: kept as it is
            # Runs recorded before runs named their source carry their summary's (then one name).
            src = before.get("source")
            src = ",".join(src) if isinstance(src, list) else (src or "unrecorded")
            kept = {int(s): {"source": src, **r} for s, r in before.get("runs", {}).items()}
            for r in kept.values():  # recorded before the figure was: from the recorded curve
                if "eval_curve" in r and "steps_to_eval_success_0.9" not in r:
                    r["steps_to_eval_success_0.9"] = first_at(r["eval_curve"], 0.9)
            kept.update(found.get(task, {}).get(method, {}))
            figures.setdefault(task, {})[method] = summarise(task, kept)
    figures["recommended"] = a.recommended or old.get("recommended")
    settings = variant_settings(figures["recommended"])
    if settings is not None:
        figures["recommended_settings"] = settings
    figures["unfinished"] = unfinished
    write_result(
        "m2-variants",
        figures,
        "Merged seed by seed over suite folders (each run's `source`: the suite, configs/suites/ or lab/suites/<source>.toml, "
        "or roundabout-table1.json; `machine`, where recorded: the CPU the suite ran on), the last "
        f"one {a.folder}: experiments named <task>.<method>. per_seed = final "
        "success rate (roundabouts, deterministic πi) or final mean eval return (others); iqm = interquartile mean "
        "over seeds; ci95 = 95 % percentile bootstrap over seeds (2000 replicates, seeded); mcc solved = seeds whose "
        "final evaluation reached the flag in every episode, median_steps_to_goal = median first periodic "
        "evaluation with every episode at the flag. m2_paper = today's M2 presets.",
        path=a.out,
    )


if __name__ == "__main__":
    main()
