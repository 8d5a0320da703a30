"""End-to-end training SPS on Hopper-v5: valex M1 and M2 (learner + local actors over zenoh) on the
gymnasium and the envpool env backends, beside Stable-Baselines3 PPO, optionally CleanRL's
ppo_continuous_action, and the raw loops: one gymnasium env in one process, and one EnvPool of K
envs on 2 threads — one script, one run, same machine.

    .venv/bin/python bench/perf/e2e_sps.py --bench-python /work/bench-venv/bin/python [--cleanrl PATH]
        [--envpool-layout 2x8] [--rounds 3] [--recommended NAME --recommended-set KEY=VALUE ...]

SB3 (and torch) are not project dependencies: install them into a separate venv,
`python3 -m venv /work/bench-venv && /work/bench-venv/bin/pip install stable-baselines3 "gymnasium[mujoco]"`,
and pass its interpreter (without --bench-python the sb3 figures are null). Every contender does
the same PPO work: batch 2048, 10 epochs x 32 minibatches (64), sync mode; the layouts (actors x
K) are stated in the figures. valex's SPS is measured between the end of its first iteration and
the end of its last (start-up and the first weights excluded); SB3's and CleanRL's over their
whole `learn`. The raw loops draw all their actions before the timed loop, so neither limit is
understated by `action_space.sample()`. Writes bench/results/e2e-sps.json."""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, write_result  # noqa: E402

ENV = "Hopper-v5"
PHASES: dict = {}  # contender -> median ms per iteration collecting and updating, episodes ended per iteration


def valex_sps(
    steps: int, actors: int, envs: int, method: str = "m1", backend: str = "gymnasium", sets: tuple = (), tag: str = ""
) -> float:
    run_dir = Path(tempfile.mkdtemp(prefix="valex-sps-"))
    cmd = [
        str(ROOT / "target/release/valex-learner"),
        "train",
        "--config",
        str(ROOT / f"configs/hopper-{method}.toml"),
        "--local-actors",
        str(actors),
        "--envs-per-actor",
        str(envs),
        "--total-steps",
        str(steps),
        "--env-backend",
        backend,
        "--rollout-mode",
        "sync",
        "--run-dir",
        str(run_dir),
        "--name",
        f"sps-{method}-{backend}-{actors}x{envs}",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        *(arg for kv in sets for arg in ("--set", kv)),
    ]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-1]
    # Where an iteration's time goes (the same rows the SPS is timed over): in sync mode the
    # actors collect, then wait while the learner updates.
    phases = {k: round(1000 * statistics.median(r[f"time/{k}_s"] for r in rows[1:]), 1) for k in ("collect", "update")}
    # Episodes ended per iteration over the same rows: a reset costs more than a step, so a
    # method whose episodes end sooner collects slower on the same envs.
    phases["episodes"] = round((last["charts/episodes"] - first["charts/episodes"]) / max(1, len(rows) - 1), 1)
    PHASES[f"{tag or method}-{backend}-{actors}x{envs}"] = phases
    return (last["global_step"] - first["global_step"]) / (last["wall_s"] - first["wall_s"])


SB3 = """
import time, gymnasium as gym, torch
from stable_baselines3 import PPO
torch.set_num_threads({threads})
model = PPO("MlpPolicy", gym.make("{env}"), n_steps=2048, batch_size=64, n_epochs=10, device="cpu", seed=1, verbose=0)
t = time.perf_counter(); model.learn(total_timesteps={steps}); dt = time.perf_counter() - t
print({steps} / dt)
"""

RAW = """
import time, gymnasium as gym, numpy as np
env = gym.make("{env}"); env.reset(seed=0); s = env.action_space
acts = np.random.default_rng(0).uniform(s.low, s.high, ({steps}, *s.shape)).astype(s.dtype)
n, t = 0, time.perf_counter()
for a in acts:
    _, _, term, trunc, _ = env.step(a); n += 1
    if term or trunc: env.reset()
print(n / (time.perf_counter() - t))
"""

# EnvPool's own loop: K envs, synchronous batches on `threads` threads, its NEXT_STEP autoreset
# (a done env's next step is its reset), every step of every env counted.
RAW_ENVPOOL = """
import time, envpool, numpy as np
env = envpool.make_gymnasium("{env}", num_envs={k}, seed=list(range({k})), num_threads={threads}); env.reset()
s = env.action_space
acts = np.random.default_rng(0).uniform(s.low, s.high, ({steps} // {k}, {k}, *s.shape)).astype(np.float32)
t = time.perf_counter()
for a in acts:
    env.step(a)
print(len(acts) * {k} / (time.perf_counter() - t))
"""


def run_py(python: str, code: str) -> float:
    out = subprocess.run([python, "-c", textwrap.dedent(code)], capture_output=True, text=True, check=True).stdout
    return float(out.strip().splitlines()[-1])


def cleanrl_sps(python: str, path: str, steps: int) -> float:
    t = time.perf_counter()
    out = subprocess.run(
        [python, path, "--env-id", ENV, "--total-timesteps", str(steps), "--no-cuda"],
        capture_output=True,
        text=True,
        check=True,
        cwd=tempfile.mkdtemp(),
    ).stdout
    sps = [float(m) for m in re.findall(r"SPS:\s*([0-9.]+)", out)]
    return sps[-1] if sps else steps / (time.perf_counter() - t)


def layout(text: str) -> tuple:
    actors, _, k = text.partition("x")
    if not (
        actors.isdigit() and k.isdigit() and int(actors) >= 1 and int(k) >= 1 and 2048 % (int(actors) * int(k)) == 0
    ):
        raise argparse.ArgumentTypeError(f"{text!r}: expected ACTORSxK with ACTORS x K dividing the batch of 2048")
    return int(actors), int(k)


def ratio(a, b, digits=2):
    return None if a is None or not b else round(a / b, digits)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench-python", help="interpreter with stable-baselines3 and torch (without it: no sb3 figures)")
    ap.add_argument("--cleanrl", help="path to CleanRL's ppo_continuous_action.py (optional)")
    ap.add_argument("--steps", type=int, default=40960, help="valex, SB3 and CleanRL steps (at least 2 batches)")
    ap.add_argument("--raw-steps", type=int, default=30000, help="steps of each raw loop")
    ap.add_argument(
        "--envpool-layout",
        type=layout,
        default=(2, 8),
        metavar="ACTORSxK",
        help="local actors x envs per actor of the envpool contenders (default 2x8); the raw "
        "EnvPool loop steps K envs on 2 threads",
    )
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        metavar="N",
        help="time the 2 actors x 1 env contenders (M1, M2, the recommended variant) N times each, "
        "interleaved with the order rotated every round; the ratios to M1 are medians of each round's "
        "ratio, so a machine whose speed drifts between runs moves both sides of a ratio alike (default 1)",
    )
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    ap.add_argument(
        "--recommended",
        metavar="NAME",
        help="also time issue 16's recommended M2 variant (bench/results/m2-variants.json figures.recommended): "
        "configs/hopper-m2.toml with the --recommended-set settings, 2 actors x 1 env, beside M1",
    )
    ap.add_argument(
        "--recommended-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="one of the variant's config settings (repeat), as in its suite's `set`",
    )
    a = ap.parse_args()
    if bool(a.recommended) != bool(a.recommended_set):
        ap.error("--recommended and --recommended-set go together")
    if bad := [kv for kv in a.recommended_set if not kv.partition("=")[0] or "=" not in kv]:
        ap.error(f"--recommended-set takes KEY=VALUE, got {bad}")
    if a.steps < 2 * 2048:
        ap.error("--steps must cover at least 2 batches of 2048 (valex's SPS is timed from the first iteration's end)")
    if a.rounds < 1:
        ap.error("--rounds must be at least 1")
    if a.cleanrl and not a.bench_python:
        ap.error("--cleanrl needs --bench-python")
    pa, pk = a.envpool_layout
    raw = run_py(sys.executable, RAW.format(env=ENV, steps=a.raw_steps))
    raw_pool = run_py(sys.executable, RAW_ENVPOOL.format(env=ENV, steps=a.raw_steps, k=pk, threads=2))
    # The 2x1 contenders, round by round: each round's ratios come from runs minutes apart at most.
    contenders = {"m1": lambda: valex_sps(a.steps, 2, 1), "m2": lambda: valex_sps(a.steps, 2, 1, "m2")}
    if a.recommended:
        contenders["rec"] = lambda: valex_sps(a.steps, 2, 1, "m2", sets=tuple(a.recommended_set), tag=a.recommended)
    names = list(contenders)
    rounds = []
    for i in range(a.rounds):
        order = names[i % len(names) :] + names[: i % len(names)]
        rounds.append({n: contenders[n]() for n in order})
    v21 = statistics.median(r["m1"] for r in rounds)
    m21 = statistics.median(r["m2"] for r in rounds)
    rec = statistics.median(r["rec"] for r in rounds) if a.recommended else None
    per_round = lambda n: [round(r[n] / r["m1"], 3) for r in rounds]  # noqa: E731
    v28 = valex_sps(a.steps, 2, 8)
    v11 = valex_sps(a.steps, 1, 1)
    m28 = valex_sps(a.steps, 2, 8, "m2")
    vpool = valex_sps(a.steps, pa, pk, "m1", "envpool")
    mpool = valex_sps(a.steps, pa, pk, "m2", "envpool")
    sb3 = run_py(a.bench_python, SB3.format(env=ENV, steps=a.steps, threads=1)) if a.bench_python else None
    sb3_2 = run_py(a.bench_python, SB3.format(env=ENV, steps=a.steps, threads=2)) if a.bench_python else None
    clean = cleanrl_sps(a.bench_python, a.cleanrl, a.steps) if a.cleanrl else None
    best_sb3 = max(sb3, sb3_2) if a.bench_python else None
    r1 = lambda x: None if x is None else round(x, 1)  # noqa: E731
    figures = {
        "valex_sps": round(v21, 1),
        "valex_sps_2x8": round(v28, 1),
        "valex_sps_1x1": round(v11, 1),
        "m2_sps": round(m21, 1),
        "m2_sps_2x8": round(m28, 1),
        "m2_over_m1": round(statistics.median(per_round("m2")), 3),
        "m2_over_m1_per_round": per_round("m2"),
        "m2_over_m1_2x8": round(m28 / v28, 3),
        "recommended": a.recommended,
        "recommended_set": a.recommended_set or None,
        "recommended_sps": r1(rec),
        "recommended_over_m1": round(statistics.median(per_round("rec")), 3) if a.recommended else None,
        "recommended_over_m1_per_round": per_round("rec") if a.recommended else None,
        "rounds": a.rounds,
        "valex_sps_envpool": round(vpool, 1),
        "m2_sps_envpool": round(mpool, 1),
        "m2_over_m1_envpool": round(mpool / vpool, 3),
        "envpool_layout": f"{pa}x{pk}",
        "sb3_sps": r1(best_sb3),
        "sb3_sps_1thread": r1(sb3),
        "sb3_sps_2threads": r1(sb3_2),
        "cleanrl_sps": r1(clean),
        "raw_env_sps": round(raw, 1),
        "raw_envpool_sps": round(raw_pool, 1),
        "raw_envpool_layout": f"1 pool x {pk} envs, 2 threads",
        "speedup_vs_sb3": ratio(v21, best_sb3),
        "speedup_vs_sb3_2x8": ratio(v28, best_sb3),
        "speedup_vs_sb3_envpool": ratio(vpool, best_sb3),
        "fraction_of_raw": round(v21 / raw, 2),
        "fraction_of_raw_2x8": round(v28 / raw, 2),
        "fraction_of_2x_raw": round(v21 / (2 * raw), 2),
        "envpool_fraction_of_raw_envpool": round(vpool / raw_pool, 2),
        "envpool_over_2x_raw_env": round(vpool / (2 * raw), 2),
        "steps": a.steps,
        "raw_steps": a.raw_steps,
        "iteration_ms": PHASES,
    }
    write_result(
        "e2e-sps",
        figures,
        "valex_sps: the presets' layout, 2 local actors x 1 env (batch 2048 = 2 x 1024 steps); _2x8: 2 actors "
        "x 8 envs x 128 steps; _1x1: one actor, one env, as CleanRL/SB3. m2_*: the same layouts with "
        "configs/hopper-m2.toml (πi and πe, ICM, selector), m2_over_m1 their ratio to M1's. The 2x1 contenders "
        "(M1, M2, recommended) ran `rounds` times interleaved, order rotated each round: their SPS are medians over "
        "the rounds, m2_over_m1 and recommended_over_m1 the medians of each round's ratio (*_per_round). recommended_*: issue 16's "
        "recommended M2 variant (hopper-m2.toml with recommended_set), 2 actors x 1 env, recommended_over_m1 its SPS "
        "over valex_sps (null without --recommended). sb3_sps is the faster of 1 and 2 "
        "torch threads (null without --bench-python). raw_env_sps: one process, one gymnasium env, actions "
        "drawn before the timed loop, env.step + reset only; fraction_of_2x_raw = valex_sps / (2 x raw_env_sps), "
        "the gymnasium limit on 2 cores. *_envpool: env.backend = envpool, envpool_layout actors x K, one "
        "EnvPool thread per actor. raw_envpool_sps: one EnvPool of K envs on 2 threads, actions drawn "
        "before the timed loop, EnvPool's own autoreset (its reset steps counted). cleanrl_sps null "
        "unless --cleanrl is given. iteration_ms: per valex contender (method-backend-layout; the 2x1 ones from their last round), the median ms "
        "an iteration spent collecting and updating, and the episodes ended per iteration (episodes). All contenders: PPO batch 2048, 10 epochs x 32 minibatches (πe's as recommended_set says), sync.",
        path=a.out,
    )


if __name__ == "__main__":
    main()
