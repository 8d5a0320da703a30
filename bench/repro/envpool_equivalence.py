"""EnvPool against Gymnasium on Hopper-v5, HalfCheetah-v5 and Walker2d-v5 (issue 20): spaces,
one-step agreement from the same state, return distributions under a fixed policy, and M1's
returns trained on each env backend.

    .venv/bin/python bench/repro/envpool_equivalence.py [--envs Hopper-v5 ...] [--seeds 1 2 3]
        [--total-steps 1000000] [--agreement-steps 3000] [--episodes 100] [--local-actors 2]

Step agreement: EnvPool's state cannot be set, but these tasks' observation is (qpos[1:], qvel)
and EnvPool's info carries qpos[0] (``x_position``), so Gymnasium's env is set to EnvPool's state
(``set_state``) before each step and both take the same action; reward, termination and the next
observation are compared. A state is recoverable only when no velocity is at the observation's
clip (Hopper, Walker2d clip qvel to ±10): those steps are stepped but not compared, and counted.
Return distributions: ``--episodes`` episodes per backend through valex's own vector envs
(``make_vector_env``, K = 1) under uniform random actions from one seeded generator.
M1 returns: ``valex-learner train --config configs/<env>-m1.toml --env-backend B --seed S`` per
backend and seed (bench/repro/m1_mujoco.py's runner), the final deterministic evaluation of πi (which
steps Gymnasium's env under both backends) and the last training episodes' return. Writes
bench/results/envpool-equivalence.json after every training run; run again, it keeps the runs
already there (same budget and layout) and trains only the missing ones."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402
from m1_mujoco import run_seed, summarise  # noqa: E402

from valex.envs import ENVPOOL_IDS, env_spec_summary, import_envpool, make_vector_env  # noqa: E402

VEL_CLIP = 10.0  # Hopper-v5 / Walker2d-v5 clip qvel in the observation; HalfCheetah does not


def box(space) -> dict:
    return {
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": np.asarray(space.low).tolist(),
        "high": np.asarray(space.high).tolist(),
    }


def spaces(env_id: str) -> dict:
    """Both backends' spaces, and whether they agree in shape and bounds (dtypes listed apart)."""
    g = gym.make(env_id)
    e = import_envpool().make_gymnasium(env_id, num_envs=1, seed=0, num_threads=1)
    try:
        out = {
            "gymnasium": {"obs": box(g.observation_space), "act": box(g.action_space)},
            "envpool": {"obs": box(e.observation_space), "act": box(e.action_space)},
            "max_episode_steps": {
                "gymnasium": g.spec.max_episode_steps,
                "envpool": int(e.spec.config.max_episode_steps),
            },
        }
    finally:
        g.close(), e.close()
    out["shapes_and_bounds_agree"] = all(
        out["gymnasium"][s][f] == out["envpool"][s][f] for s in ("obs", "act") for f in ("shape", "low", "high")
    )
    out["dtypes_differ"] = sorted(
        s for s in ("obs", "act") if out["gymnasium"][s]["dtype"] != out["envpool"][s]["dtype"]
    )
    return out


def step_agreement(env_id: str, steps: int, seed: int = 0) -> dict:
    """``steps`` EnvPool steps under uniform random actions; before each, Gymnasium's env is set to
    EnvPool's state where the observation determines it, and both step with the same action."""
    pool = import_envpool().make_gymnasium(env_id, num_envs=1, seed=[seed], num_threads=1)
    ref = gym.make(env_id).unwrapped  # no TimeLimit: truncation is compared apart (elapsed_step)
    ref.reset(seed=seed)
    nq, clips = ref.model.nq, env_id != "HalfCheetah-v5"
    rng = np.random.default_rng(seed)
    obs, info = pool.reset()
    compared = skipped = episodes = term_agree = 0
    dr = dobs = 0.0
    max_reward = 0.0
    for _ in range(steps):
        qvel = obs[0][nq - 1 :]
        recoverable = not (clips and np.abs(qvel).max() >= VEL_CLIP)
        if recoverable:
            ref.set_state(np.r_[info["x_position"][0], obs[0][: nq - 1]], qvel)
        a = rng.uniform(-1, 1, (1, *pool.action_space.shape)).astype(np.float32)
        nxt, r, term, trunc, info = pool.step(a)
        if recoverable:
            go, gr, gterm, _, _ = ref.step(a[0])
            compared += 1
            term_agree += bool(term[0]) == bool(gterm)
            dr = max(dr, abs(float(r[0]) - gr))
            max_reward = max(max_reward, abs(gr))
            dobs = max(dobs, float(np.abs(nxt[0] - go).max()))
        else:
            skipped += 1
        if term[0] or trunc[0]:
            episodes += 1
            nxt, info = pool.reset(env_id=np.array([0], np.int32))
        obs = nxt
    pool.close(), ref.close()
    return {
        "steps": steps,
        "compared": compared,
        "skipped_clipped_velocity": skipped,
        "episodes": episodes,
        "termination_agreement": term_agree / max(compared, 1),
        "max_abs_reward_diff": dr,
        "max_abs_gymnasium_reward": max_reward,
        "max_abs_obs_diff": dobs,
        "note": "EnvPool's reward is float32, Gymnasium's float64: differences near 1e-7 are that rounding",
    }


def returns_under_random_actions(env_id: str, backend: str, episodes: int, seed: int) -> list:
    """Episode returns and lengths through valex's vector env (K = 1), uniform random actions."""
    envs, _ = make_vector_env(env_id, 1, seed, backend)
    spec = env_spec_summary(envs)
    rng = np.random.default_rng(seed)
    out, ret, length = [], 0.0, 0
    try:
        while len(out) < episodes:
            a = rng.uniform(spec.act_low, spec.act_high, (1, spec.act_dim)).astype(np.float32)
            _, r, term, trunc, _ = envs.step(a)
            ret, length = ret + float(r[0]), length + 1
            if term[0] or trunc[0]:
                out.append((ret, length))
                ret, length = 0.0, 0
    finally:
        envs.close()
    return out


def ks_statistic(x, y) -> float:
    """Two-sample Kolmogorov–Smirnov statistic: the largest gap between the empirical CDFs."""
    x, y = np.sort(x), np.sort(y)
    grid = np.r_[x, y]
    return float(np.abs(np.searchsorted(x, grid, "right") / len(x) - np.searchsorted(y, grid, "right") / len(y)).max())


def return_distributions(env_id: str, episodes: int, seed: int) -> dict:
    by = {b: returns_under_random_actions(env_id, b, episodes, seed) for b in ("gymnasium", "envpool")}
    out = {}
    for b, eps in by.items():
        rets, lens = [r for r, _ in eps], [n for _, n in eps]
        out[b] = {
            "episodes": len(eps),
            "return_mean": statistics.mean(rets),
            "return_std": statistics.pstdev(rets),
            "length_mean": statistics.mean(lens),
        }
    g, e = ([r for r, _ in by[b]] for b in ("gymnasium", "envpool"))
    se = (statistics.pvariance(g) / len(g) + statistics.pvariance(e) / len(e)) ** 0.5
    out["mean_diff_in_se"] = (statistics.mean(e) - statistics.mean(g)) / se if se > 0 else 0.0
    out["ks_statistic"] = ks_statistic(g, e)
    # 5% critical value of the two-sample KS test (asymptotic).
    out["ks_critical_5pct"] = 1.358 * ((len(g) + len(e)) / (len(g) * len(e))) ** 0.5
    return out


def within_spread(gym_runs: dict, pool_runs: dict) -> bool | None:
    """The envpool backend's mean eval return within the gymnasium backend's seed range
    (min..max over seeds) widened by one std: "within the seed spread"."""
    if not gym_runs or not pool_runs:
        return None
    lo, hi = min(gym_runs["returns"]) - gym_runs["std"], max(gym_runs["returns"]) + gym_runs["std"]
    return lo <= pool_runs["mean"] <= hi


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", nargs="+", default=list(ENVPOOL_IDS), choices=ENVPOOL_IDS)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--total-steps", type=int, default=1_000_000, help="M1 budget per run (0: no training)")
    ap.add_argument("--agreement-steps", type=int, default=3000)
    ap.add_argument("--episodes", type=int, default=100, help="random-action episodes per backend")
    ap.add_argument("--local-actors", type=int, default=2)
    ap.add_argument(
        "--backends",
        nargs="+",
        default=["envpool", "gymnasium"],
        choices=["envpool", "gymnasium"],
        help="backends to train M1 on, in this order, each over every env",
    )
    ap.add_argument("--fresh", action="store_true", help="ignore the runs already in the results file")
    ap.add_argument(
        "--reference",
        type=Path,
        help="an earlier results file of bench/repro/m1_mujoco.py (gymnasium backend, same presets): envs without "
        "gymnasium runs here are compared against its seeds instead, recorded as m1_gymnasium_reference",
    )
    a = ap.parse_args()
    path = ROOT / "bench" / "results" / "envpool-equivalence.json"
    old = {} if a.fresh or not path.exists() else json.loads(path.read_text()).get("figures", {})
    if old.get("total_steps") != a.total_steps or old.get("local_actors") != a.local_actors:
        old = {}  # runs of another budget or layout are not these runs
    figures = {"envs": {}, "total_steps": a.total_steps, "seeds": a.seeds, "local_actors": a.local_actors}

    def save():
        write_result(
            "envpool-equivalence",
            figures,
            "step_agreement: Gymnasium's env set to EnvPool's state (qpos from x_position and the "
            "observation, qvel from the observation) before each EnvPool step, same action; steps from a "
            "velocity at the observation's ±10 clip are not compared. return_distributions: uniform random "
            "actions, K = 1, valex's vector env per backend. m1: configs/<env>-m1.toml with --env-backend, "
            "eval = 10 deterministic episodes of πi on Gymnasium's env after training, train = last 100 "
            "training episodes; m1_envpool_within_gymnasium_spread: the envpool mean within the gymnasium "
            "seeds' min..max widened by their std (m1_envpool_within_reference_spread: the same against an earlier "
            "gymnasium run, m1_gymnasium_reference, where this file has none). Resumable: the runs already in the file (same budget "
            "and layout) are kept when the command is run again.",
        )

    for env_id in a.envs:
        prev = old.get("envs", {}).get(env_id, {})
        figures["envs"][env_id] = {
            "spaces": prev.get("spaces") or spaces(env_id),
            "step_agreement": prev.get("step_agreement") or step_agreement(env_id, a.agreement_steps),
            "return_distributions": prev.get("return_distributions") or return_distributions(env_id, a.episodes, 0),
            "m1": {},
        }
        save()
    for backend in a.backends if a.total_steps > 0 else []:
        for env_id in a.envs:
            fig = figures["envs"][env_id]
            prev = old.get("envs", {}).get(env_id, {}).get("m1", {}).get(backend, {})
            done = {r["seed"]: r for r in prev.get("runs", [])}
            runs = []
            for seed in a.seeds:
                runs.append(done.get(seed) or run_seed(env_id, seed, a.total_steps, a.local_actors, backend))
                fig["m1"][backend] = {**summarise(runs), "runs": runs}
                fig["m1_envpool_within_gymnasium_spread"] = within_spread(
                    fig["m1"].get("gymnasium"), fig["m1"].get("envpool")
                )
                save()
    if a.reference:
        compare_to_reference(figures, a.reference)
        save()


def compare_to_reference(figures: dict, path: Path) -> None:
    """For envs without gymnasium runs in this file: the envpool mean within the seed spread of
    an earlier gymnasium run of the same preset (another commit and perhaps another CPU, named)."""
    ref = json.loads(path.read_text())
    for env_id, fig in figures["envs"].items():
        if "gymnasium" in fig["m1"] or env_id not in ref["figures"]:
            continue
        r = ref["figures"][env_id]
        fig["m1_gymnasium_reference"] = {
            "file": str(path.resolve().relative_to(ROOT) if path.resolve().is_relative_to(ROOT) else path),
            "commit": ref["commit"],
            "date": ref["date"],
            "machine": ref["machine"],
            **{k: r[k] for k in ("returns", "mean", "std", "seeds", "steps")},
        }
        fig["m1_envpool_within_reference_spread"] = within_spread(r, fig["m1"].get("envpool"))


if __name__ == "__main__":
    main()
