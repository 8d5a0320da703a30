"""Issue 16's diagnosis on a roundabout: how the autopilot, M1 and M2 runs drive, episode by
episode, with the selector as the actors run it.

    .venv/bin/python lab/probes/m2_diagnosis.py RUN [RUN ...] [--episodes 20] [--out docs/results]

Each RUN is a finished run folder (its exported `policy/`). Per source, `--episodes` episodes
from seeds 10_000.. of the run's env: the autopilot (valex.scenarios.autopilot); each run's
behaviour as in training (the selector's rule on the exported λ: πi where D = KL(πi ‖ πe) > λ,
else πe, the chosen policy's Gaussian sampled); and each run's deterministic πi (as evaluated).
Recorded per step: the ego's position (the observation's first two numbers × 100 m), D, who
acted, ‖μe − μi‖, the route share done (the observation's last number). Writes
`<out>/m2_diagnosis.png` (trajectories coloured by who acted, D along the episodes with λ, the
outcomes) and bench/results/m2-diagnosis.json (per source: outcomes, route share reached,
explore share, hand-overs per episode, ‖μe − μi‖ where each policy acted, D quantiles).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

import valex  # noqa: E402, F401  (registers the scenarios)
from valex.exported import load_policy  # noqa: E402
from valex.policy import kl_divergence  # noqa: E402
from valex.scenarios.roundabout import OUTCOMES  # noqa: E402

POS_SCALE = 100.0  # the roundabouts' observation holds the ego's x, y in metres / 100


class Driver:
    """One source's per-step choice: ``(action, record)``."""

    def __init__(self, run: Path | None, mode: str, rng: np.random.Generator):
        self.mode, self.rng = mode, rng
        if run is None:
            from valex.scenarios.autopilot import Autopilot

            self.autopilot, self.pi, self.pe = Autopilot(), None, None
            return
        self.autopilot = None
        self.pi = load_policy(run / "policy")
        meta = self.pi.meta
        self.lam = float(meta["lambda"])
        self.pe = load_policy(run / "policy", "explore") if meta.get("explore_activations") else None

    def __call__(self, env, obs: np.ndarray):
        if self.autopilot is not None:
            return self.autopilot(env), {}
        mu_i = self.pi.mean_action(obs[None])[0]
        if self.mode == "deterministic":
            return mu_i, {}
        rec, mu, log_std = {}, mu_i, self.pi.pi.log_std
        if self.pe is not None:
            mu_e = self.pe.mean_action(obs[None])[0]
            d = float(kl_divergence(mu_i, self.pi.pi.log_std, mu_e, self.pe.pi.log_std))
            explore = d <= self.lam
            rec = {"kl": d, "explore": explore, "gap": float(np.linalg.norm(mu_e - mu_i))}
            if explore:
                mu, log_std = mu_e, self.pe.pi.log_std
        return mu + np.exp(log_std) * self.rng.standard_normal(mu.shape).astype(np.float32), rec


def episodes(env_id: str, driver: Driver, n: int) -> list:
    env = gym.make(env_id)
    out = []
    for ep in range(n):
        obs, _ = env.reset(seed=10_000 + ep)
        steps, outcome = [], None
        while outcome is None:
            action, rec = driver(env.unwrapped, obs)
            rec |= {"x": float(obs[0]) * POS_SCALE, "y": float(obs[1]) * POS_SCALE, "route": float(obs[-1])}
            steps.append(rec)
            obs, _, term, trunc, info = env.step(np.clip(action, env.action_space.low, env.action_space.high))
            if term or trunc:
                outcome = info.get("outcome") or ("timeout" if trunc else "ended")
        out.append({"outcome": outcome, "steps": steps})
    env.close()
    return out


def summary(eps: list) -> dict:
    steps = [s for e in eps for s in e["steps"]]
    out = {
        "episodes": len(eps),
        "outcomes": dict(Counter(e["outcome"] for e in eps)),
        "route_share_reached_mean": float(np.mean([max(s["route"] for s in e["steps"]) for e in eps])),
        "length_mean": float(np.mean([len(e["steps"]) for e in eps])),
    }
    if steps and "kl" in steps[0]:
        kl = np.array([s["kl"] for s in steps])
        explore = np.array([s["explore"] for s in steps])
        gap = np.array([s["gap"] for s in steps])
        out["explore_share"] = float(explore.mean())
        out["handovers_per_episode"] = float(
            np.mean([np.count_nonzero(np.diff([s["explore"] for s in e["steps"]])) for e in eps])
        )
        out["kl_quantiles_10_50_90"] = [float(q) for q in np.quantile(kl, [0.1, 0.5, 0.9])]
        out["action_gap_where_pi_e_acted"] = float(gap[explore].mean()) if explore.any() else None
        out["action_gap_where_pi_i_acted"] = float(gap[~explore].mean()) if (~explore).any() else None
    return out


def draw(sources: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(sources), 3, figsize=(15, 3.6 * len(sources)), squeeze=False)
    # One frame for every source, so where each drives compares at a glance.
    xs = [s["x"] for eps, _ in sources.values() for e in eps for s in e["steps"]]
    ys = [s["y"] for eps, _ in sources.values() for e in eps for s in e["steps"]]
    frame = (min(xs) - 5, max(xs) + 5, max(ys) + 5, min(ys) - 5)
    for row, (name, (eps, lam)) in zip(axes, sources.items(), strict=True):
        ax = row[0]
        for e in eps:
            xs, ys = [s["x"] for s in e["steps"]], [s["y"] for s in e["steps"]]
            ax.plot(xs, ys, color="0.7", lw=0.6)
            if "explore" in e["steps"][0]:
                who = np.array([s["explore"] for s in e["steps"]])
                ax.scatter(np.array(xs)[who], np.array(ys)[who], s=3, color="tab:orange")
                ax.scatter(np.array(xs)[~who], np.array(ys)[~who], s=3, color="tab:blue")
        ax.set_aspect("equal")
        ax.set_xlim(frame[0], frame[1])
        ax.set_ylim(frame[2], frame[3])  # y points south in the env's frame: north up
        ax.set_xlabel("ego x (m, east)")
        ax.set_ylabel(f"{name}\nego y (m, south)", fontsize=8)
        ax.set_title("trajectories (blue: πi acted, orange: πe)", fontsize=9)
        ax = row[1]
        if lam is not None and "kl" in eps[0]["steps"][0]:
            for e in eps[:10]:
                ax.plot([max(s["kl"], 1e-8) for s in e["steps"]], lw=0.7)
            ax.axhline(max(lam, 1e-8), color="k", ls="--", label=f"λ = {lam:g}")
            ax.set_yscale("log")
            ax.legend(fontsize=7)
            ax.set_title("D = KL(πi ‖ πe) along 10 episodes (πi acts above λ)", fontsize=9)
            ax.set_xlabel("step of the episode")
        else:
            ax.axis("off")
        ax = row[2]
        counts = Counter(e["outcome"] for e in eps)
        names = [o for o in OUTCOMES if counts.get(o)] + [o for o in counts if o not in OUTCOMES]
        ax.bar(names, [counts[o] for o in names], color="tab:gray")
        ax.set_title(f"outcomes of {len(eps)} episodes", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=90, format="png")
    plt.close(fig)
    # 256 colours, as valex report's figures: nothing visible is lost and the file is committed.
    Image.open(buf).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders with policy/")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results", help="folder of the PNG")
    ap.add_argument("--no-autopilot", action="store_true")
    a = ap.parse_args()
    env_ids = set()
    for run in a.runs:
        if not (run / "policy" / "policy.json").is_file():
            sys.exit(f"error: {run} has no policy/policy.json (is it a finished run folder?)")
        env_ids.add(json.loads((run / "policy" / "policy.json").read_text())["env_id"])
    if len(env_ids) != 1 or not next(iter(env_ids)).startswith("valex/Roundabout"):
        sys.exit(f"error: the runs must share one roundabout env, not {sorted(env_ids)}")
    env_id = env_ids.pop()
    rng = np.random.default_rng(0)
    sources = {} if a.no_autopilot else {"autopilot": (episodes(env_id, Driver(None, "", rng), a.episodes), None)}
    for run in a.runs:
        for mode in ("behaviour", "deterministic"):
            d = Driver(run, mode, rng)
            sources[f"{run.name} {mode}"] = (episodes(env_id, d, a.episodes), getattr(d, "lam", None))
    a.out.mkdir(parents=True, exist_ok=True)
    draw(sources, a.out / "m2_diagnosis.png")
    figures = {"env_id": env_id, "sources": {k: summary(eps) for k, (eps, _) in sources.items()}}
    write_result(
        "m2-diagnosis",
        figures,
        "behaviour: the selector's rule on the exported λ, the chosen Gaussian sampled (as the actors act in "
        "training); deterministic: πi's mean action (as evaluated). Episodes from seeds 10000 on. "
        "route_share_reached_mean: the largest share of the route (south entry to the north exit) reached per "
        "episode, mean; action_gap: ‖μe − μi‖ on the visited states where each policy acted.",
    )


if __name__ == "__main__":
    main()
