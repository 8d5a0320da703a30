"""What was tried to make M3 learn valex/RoundaboutOneCar-v0: one seed per variant of
configs/roundabout-one-m3.toml (or -m1, -m2), the overrides of each written below.

The variants without a `v2-` prefix ran on the first observation (world coordinates of the ego
and the other cars only, 12 numbers), up to commit 33f35db; at later commits the observation has
the route block (docs/design.md §6), so they are recorded (`--collect`) but cannot be re-run as
they were. `v2-` variants run at the current commit.

    .venv/bin/python lab/probes/roundabout_probe.py [VARIANT ...] [--demos demos/roundabout-one.npz]
    .venv/bin/python lab/probes/roundabout_probe.py --collect [VARIANT ...]   # record finished runs only

Each run is `valex-learner train --config configs/roundabout-one-m3.toml --seed 1 --local-actors 2
--set gail.demos=… <overrides>` into runs/trials/<variant>/. Per variant the file records the
final success rate of πi (eval.json), the training success rate and episode length of the last
iterations, the discriminator's accuracies and the policies' σ, and how the deterministic πi's
episodes ended on 30 fresh seeds (success, crash, offroad, wrong_way, wrong_exit, timeout).
Writes bench/results/roundabout-m3-probe.json.
"""

from __future__ import annotations

import argparse
import collections
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, write_result  # noqa: E402


def variant(steps, reward="positive", data="all", log_std=0.0, *extra):
    """Every knob the probe varies is set explicitly, so a variant does not change with the preset."""
    return steps, [f'gail.reward="{reward}"', f'selector.policy_data="{data}"', f"ppo.init_log_std={log_std}", *extra]


VARIANTS = {
    # world-coordinate observation (commit 33f35db and before)
    "m3-preset": variant(200_000),  # the preset as first shipped: −log(1 − D), "all", σ = 1
    "m3-logit": variant(200_000, "logit"),
    "m3-logit-own": variant(200_000, "logit", "own"),
    "m3-logit-ls1": variant(200_000, "logit", "all", -1.0),
    "m3-pos-ls1": variant(200_000, "positive", "all", -1.0),
    "A-logit-own-ls1": variant(600_000, "logit", "own", -1.0),
    "B-pos-own-ls1": variant(600_000, "positive", "own", -1.0),
    "C-logit-own-ls2": variant(400_000, "logit", "own", -2.0),
    "D-logit-own-ls1-w5": variant(400_000, "logit", "own", -1.0, "reward.gail_weight=5.0"),
    "E-A-glr1e-4": variant(400_000, "logit", "own", -1.0, "gail.learning_rate=1e-4"),
    "F-A-plr1e-3": variant(400_000, "logit", "own", -1.0, "ppo.learning_rate=1e-3"),
    # with the route block
    "v2-m3-positive": variant(400_000, "positive", "all", -1.0),
    "v2-m3-logit": variant(400_000, "logit", "all", -1.0),
}
V1 = [name for name in VARIANTS if not name.startswith("v2-")]


def command(name: str, demos: Path) -> list:
    steps, sets = VARIANTS[name]
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / "configs/roundabout-one-m3.toml"),
        "--seed",
        "1",
        "--local-actors",
        "2",
        "--run-dir",
        str(ROOT / "runs/trials" / name),
        "--name",
        f"tr-{name}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--overwrite",
        "--total-steps",
        str(steps),
        "--set",
        f'gail.demos="{demos}"',
    ]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def outcomes(policy_dir: Path, episodes: int = 30) -> dict:
    """How the deterministic πi's episodes end, on seeds none of the training used (only for
    policies of the current observation)."""
    import gymnasium as gym

    import valex  # noqa: F401  (registers the ids)
    from valex.exported import load_policy

    pol = load_policy(policy_dir)
    env = gym.make(pol.env_id)
    ends, speeds = collections.Counter(), []
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + ep)
        done = False
        while not done:
            a = np.clip(pol.mean_action(obs[None].astype(np.float32))[0], -1, 1)
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
            speeds.append(float(np.hypot(obs[2], obs[3]) * 20))
        ends[info.get("outcome")] += 1
    env.close()
    return {"outcomes": dict(ends), "mean_speed_m_s": round(float(np.mean(speeds)), 2)}


def summary(name: str, demos: Path) -> dict:
    run_dir = ROOT / "runs/trials" / name
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    last = rows[-10:]
    avg = lambda k: round(float(np.mean([r[k] for r in last if k in r])), 3)  # noqa: E731
    final = json.loads((run_dir / "eval.json").read_text())
    return {
        "overrides": VARIANTS[name][1],
        "steps": rows[-1]["global_step"],
        "command": " ".join(command(name, demos)),
        "eval_success_rate": final["success_rate"],
        "train_success_rate_last10": avg("charts/success_rate"),
        "episode_length_last10": avg("charts/episodic_length"),
        "gail_expert_accuracy": avg("gail/expert_accuracy"),
        "gail_agent_accuracy": avg("gail/agent_accuracy"),
        "exploit_share": avg("selector/exploit_share"),
        "exploit_std": avg("exploit/std"),
        "observation": "world coordinates (12)" if name in V1 else "with the route block (20)",
        "deterministic_pi_i": None if name in V1 else outcomes(run_dir / "policy"),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", help=f"default: all of {', '.join(VARIANTS)}")
    ap.add_argument("--demos", type=Path, default=ROOT / "demos/roundabout-one.npz")
    ap.add_argument("--collect", action="store_true", help="record finished runs without running anything")
    a = ap.parse_args()
    path = ROOT / "bench/results/roundabout-m3-probe.json"
    for name in a.variants or list(VARIANTS):
        if not a.collect:
            if name in V1:
                sys.exit(
                    f"{name} ran on the world-coordinate observation of commit 33f35db: check that out to re-run it"
                )
            subprocess.run(command(name, a.demos.resolve()), cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        if not (ROOT / "runs/trials" / name / "eval.json").exists():
            print(f"{name}: no finished run in runs/trials/{name}, skipped", file=sys.stderr)
            continue
        figures = json.loads(path.read_text()).get("figures", {}) if path.exists() else {}
        figures[name] = summary(name, a.demos.resolve())
        write_result("roundabout-m3-probe", figures, NOTES)


NOTES = (
    "One seed per variant of configs/roundabout-one-m3.toml (M3 on valex/RoundaboutOneCar-v0, 2 local actors x 4 "
    "envs, batch 2048, demonstrations: 1000 autopilot episodes). gail.reward: positive = -log(1-D) (the "
    "default), logit = log D - log(1-D) (the roundabout presets' choice since). policy_data own: each policy learns only from the steps it chose. init_log_std: "
    "log sigma at initialisation (0 at first, -1 in the presets since). Figures over the last 10 iterations; deterministic_pi_i = how 30 "
    "fresh episodes of the exported pi_i's mean action ended (v2 variants only). Runs D, E and F were stopped at "
    "160k-350k steps (no eval.json) and are not recorded; their training success was 0 throughout (D, with w_gail = 5, "
    "ended every episode within 3-5 steps: the logit reward paid for ending early). v2-m3-logit is the "
    "roundabout_table1.py sweep's one-car M3 seed-1 run (the same config: the preset), copied here."
)


if __name__ == "__main__":
    main()
