"""Numbers that pass the decoder but would poison training (issue 35, docs/design.md §2 "Bad
numbers"): per method and stream, one run with one extreme finite value and one with a NaN,
injected by bench/ops/poison_env.py (an env wrapper, or for behavior_logp a crafted chunk) once per
actor, against a clean run of the same seed; and per method one broken env that returns 1e25 at
every step from then on, which must stop the run. Each case either survives (exit 0, a finite final metrics row, and
its evaluation return ≥ 0.8 of the clean run's) or stops with an error within 60 s of the
injection. Writes bench/results/poison.json.

    .venv/bin/python bench/ops/poison.py                       # M1, M2, M3 × every actor-side stream
    .venv/bin/python bench/ops/poison.py --methods m1 --streams observation reward --total-steps 8192

The intrinsic and GAIL rewards are made by the learner from admitted observations, so no actor
can inject them: the observation cases of M2 and M3 are what reaches them, and the learner's
unit tests feed their scalers 1e30 and NaN directly.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

LEARNER = ROOT / "target" / "release" / "valex-learner"
CONFIG = ROOT / "tests" / "configs" / "hopper-e2e.toml"
ENV_ID = "poison_env:Poison-v0"
EXTREME = {"observation": 1e25, "reward": 1e30, "behavior_logp": -1e30}
STREAMS = list(EXTREME)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def random_demos(path: Path, episodes: int = 4) -> Path:
    """M3 needs demonstrations of the run's env id; their quality does not matter here."""
    import gymnasium as gym
    import numpy as np

    from valex.demos import DemoWriter

    env, w, rng = gym.make("Hopper-v5"), DemoWriter(), np.random.default_rng(0)
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        o, a, n, ret, done = [], [], [], 0.0, False
        while not done:
            act = rng.uniform(-1, 1, 3).astype(np.float32)
            nxt, r, term, trunc, _ = env.step(act)
            o.append(obs), a.append(act), n.append(nxt)
            ret, obs, done = ret + r, nxt, term or trunc
        w.add_episode(o, a, n, ret)
    return w.save(path, env_id=ENV_ID, source="uniform random", episodes=episodes, success_rate=None, kept="all")


def run(a, work: Path, method: str, stream: str, value: float, repeat: bool = False) -> dict:
    name = f"{method}-{stream}-{value}{'-repeat' if repeat else ''}".replace("+", "")
    run_dir, log = work / name, work / f"{name}.injected"
    log.unlink(missing_ok=True)
    extra = ["--set", f'gail.demos="{a.demos}"', "--set", "reward.gail_weight=1.0"] if method == "m3" else []
    cmd = [
        str(LEARNER), "train", "--config", str(CONFIG), "--run-dir", str(run_dir), "--name", name, "--overwrite",
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--method", method, "--seed", str(a.seed),
        "--total-steps", str(a.total_steps), "--set", f'env.id="{ENV_ID}"', "--set", "eval.episodes=5", *extra,
    ]  # fmt: skip
    env = {
        **os.environ,
        "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python"),
        "PYTHONPATH": os.pathsep.join([str(ROOT / "bench" / "ops"), os.environ.get("PYTHONPATH", "")]),
        "POISON_STREAM": stream,
        "POISON_VALUE": repr(value),
        "POISON_STEP": str(a.step),
        "POISON_LOG": str(log),
        "POISON_REPEAT": "1" if repeat else "0",
    }
    t0 = time.time()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout, cwd=ROOT, env=env)
        code, stderr = r.returncode, r.stderr
    except subprocess.TimeoutExpired as e:
        code, stderr = None, (e.stderr or b"").decode(errors="replace") if isinstance(e.stderr, bytes) else e.stderr
    end = time.time()
    injected = [float(x) for x in log.read_text().split()] if log.exists() else []
    rows = (
        [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
        if (run_dir / "metrics.jsonl").exists()
        else []
    )
    last = rows[-1] if rows else {}
    bad = sorted(k for k, v in last.items() if v is None or (isinstance(v, float) and not math.isfinite(v)))
    ev = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").exists() else None
    errors = [x for x in (stderr or "").splitlines() if x.lower().startswith("error")]
    since = min(injected) if injected else t0
    out = {
        "method": method.upper(),
        "stream": stream,
        "value": "nan" if math.isnan(value) else value,
        "injected": "every step from --step on (a broken env)" if repeat else "once per actor process",
        "exit": code,
        "injections": len(injected),
        "eval_return": ev["mean"] if ev else None,
        "refused": {k: v for k, v in last.items() if k.startswith("guard/")},
        "seconds_to_outcome": round(end - since, 1),
        "wall_s": round(end - t0, 1),
    }
    if code == 0 and not bad:
        out["outcome"] = "survived with final metrics finite"
    elif code == 0:
        out["outcome"] = f"finished, final metrics not finite: {bad}"
    else:
        out["outcome"] = "stopped"
        out["error"] = errors[-1] if errors else (stderr or "")[-2000:]
    print(json.dumps(out), flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", nargs="+", default=["m1", "m2", "m3"], choices=["m1", "m2", "m3"])
    ap.add_argument("--streams", nargs="+", default=STREAMS, choices=STREAMS)
    ap.add_argument("--total-steps", type=int, default=20480)
    ap.add_argument("--step", type=int, default=3000, help="env step of each actor process at which to inject")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--timeout", type=float, default=900)
    ap.add_argument("--work", type=Path, default=Path("/tmp/valex-poison"))
    ap.add_argument("--out", type=Path, default=None, help="results file (default bench/results/poison.json)")
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    a.demos = random_demos(a.work / "demos.npz") if "m3" in a.methods else None
    cases, clean = [], {}
    for method in a.methods:
        c = run(a, a.work, method, "none", float("nan"))
        clean[method.upper()] = c
        for stream in a.streams:
            for value in (EXTREME[stream], float("nan")):
                case = run(a, a.work, method, stream, value)
                base = c["eval_return"]
                if case["outcome"].startswith("survived") and case["eval_return"] is not None and base:
                    case["return_ratio_to_clean"] = round(case["eval_return"] / base, 3)
                cases.append(case)
        if "observation" in a.streams:
            cases.append(run(a, a.work, method, "observation", EXTREME["observation"], repeat=True))
    ok = all(
        (x["outcome"] == "stopped" and x["seconds_to_outcome"] <= 60)
        or (x["outcome"].startswith("survived") and x.get("return_ratio_to_clean", 0) >= 0.8)
        for x in cases
    )
    figures = {"cases": cases, "clean": clean, "all_pass": ok, "total_steps": a.total_steps, "inject_at_step": a.step}
    notes = (
        "Hopper-v5 (tests/configs/hopper-e2e.toml, 2 local actors, sync) wrapped by bench/ops/poison_env.py; each "
        "actor process injects once at its env step --step. return_ratio_to_clean: eval return (5 deterministic "
        "episodes) over the clean run's of the same seed; a refused chunk changes what the run trains on, so "
        "at short budgets the ratio is noisy."
    )
    write_result("poison", figures, notes, a.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
