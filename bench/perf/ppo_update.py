#!/usr/bin/env python3
"""Benchmark: one PPO minibatch update (policy + value, 64-64 tanh, obs 17, act 6) in valex
(Rust example `bench_ppo_update`) and in PyTorch on CPU, at minibatch 64 and 2048.

One update = forward of both MLPs, clipped/dual-clipped surrogate + clipped value loss +
entropy, backward, global grad-norm clip 0.5, one Adam step — the same work on both sides.
Samples/s = minibatch size × updates / wall time; the median of several timed windows.

Run:  /work/bench-venv/bin/python bench/perf/ppo_update.py [--extra-note TEXT]     (torch is not a project dependency;
      without torch the torch figures are null). Writes bench/results/ppo-update.json.
"""

import datetime
import json
import os
import pathlib
import shlex
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))
from common import machine  # noqa: E402

OBS, ACT, HIDDEN = 17, 6, 64
MBS = (64, 2048)


def run_valex(seconds, repeats):
    cmd = [
        "cargo",
        "run",
        "--quiet",
        "--release",
        "-p",
        "valex-learner",
        "--example",
        "bench_ppo_update",
        "--",
        "--mb",
        ",".join(map(str, MBS)),
        "--seconds",
        str(seconds),
        "--repeats",
        str(repeats),
        "--zeroupper",
        "both",
    ]
    out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def torch_rates(threads, seconds, repeats):
    import torch
    from torch import nn

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    # CleanRL's Normal, without argument validation (it only adds checks, not maths): the
    # fastest honest torch form of the same update.
    torch.distributions.Distribution.set_default_validate_args(False)

    def mlp(out):
        return nn.Sequential(
            nn.Linear(OBS, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, out)
        )

    actor, critic = mlp(ACT), mlp(1)
    logstd = nn.Parameter(torch.zeros(1, ACT))
    params = list(actor.parameters()) + [logstd] + list(critic.parameters())
    opt = torch.optim.Adam(params, lr=3e-4, eps=1e-5)
    clip, dual, vf_coef, ent_coef, max_norm = 0.2, 3.0, 0.5, 0.0, 0.5

    def step(obs, act, blogp, adv, ret, oldv):
        mu = actor(obs)
        std = logstd.expand_as(mu).exp()
        dist = torch.distributions.Normal(mu, std)
        logp = dist.log_prob(act).sum(1)
        ent = dist.entropy().sum(1)
        v = critic(obs).view(-1)
        logratio = logp - blogp
        ratio = logratio.exp()
        with torch.no_grad():
            approx_kl = ((ratio - 1) - logratio).mean()
            clipfrac = ((ratio - 1.0).abs() > clip).float().mean()
        a = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = torch.max(-a * ratio, -a * torch.clamp(ratio, 1 - clip, 1 + clip))
        pg = torch.where(a < 0, torch.min(pg, -dual * a), pg).mean()
        vu = (v - ret) ** 2
        vc = oldv + torch.clamp(v - oldv, -clip, clip)
        vloss = 0.5 * torch.max(vu, (vc - ret) ** 2).mean()
        loss = pg - ent_coef * ent.mean() + vf_coef * vloss
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(params, max_norm)
        opt.step()
        return approx_kl, clipfrac

    rates = {}
    for mb in MBS:
        g = torch.Generator().manual_seed(mb)
        obs, act = torch.randn(mb, OBS, generator=g), torch.randn(mb, ACT, generator=g)
        blogp = torch.randn(mb, generator=g) - 8.0
        adv, ret, oldv = (torch.randn(mb, generator=g) for _ in range(3))
        t0 = time.perf_counter()
        warm = 0
        while time.perf_counter() - t0 < 0.3:
            step(obs, act, blogp, adv, ret, oldv)
            warm += 1
        steps = max(3, int(warm / 0.3 * seconds))
        windows = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(steps):
                step(obs, act, blogp, adv, ret, oldv)
            windows.append(steps * mb / (time.perf_counter() - t))
        rates[mb] = (sorted(windows)[len(windows) // 2], windows)
    return rates, torch.__version__


def main():
    seconds, repeats = 1.0, 5
    extra_note = ""
    if "--extra-note" in sys.argv:
        extra_note = " " + sys.argv[sys.argv.index("--extra-note") + 1]
    load_before = os.getloadavg()
    valex = run_valex(seconds, repeats)
    try:
        t1, version = torch_rates(1, seconds, repeats)
        t2, _ = torch_rates(2, seconds, repeats)
    except ImportError:
        t1 = t2 = None
        version = None
    load_after = os.getloadavg()

    v = {mb: valex[f"mb{mb}_zeroupper_on"]["samples_per_s"] for mb in MBS}
    v_off = {mb: valex[f"mb{mb}_zeroupper_off"]["samples_per_s"] for mb in MBS}
    figures = {}
    for mb in MBS:
        figures[f"valex_samples_per_s_mb{mb}"] = round(v[mb])
        figures[f"torch_samples_per_s_mb{mb}"] = round(t1[mb][0]) if t1 else None
    for mb in MBS:
        figures[f"speedup_mb{mb}"] = round(v[mb] / t1[mb][0], 2) if t1 else None
    extra = {
        "valex_zeroupper_off_samples_per_s": {str(mb): round(v_off[mb]) for mb in MBS},
        "torch_2_threads_samples_per_s": {str(mb): round(t2[mb][0]) for mb in MBS} if t2 else None,
        "torch_version": version,
        "load_average_before_after": [round(load_before[0], 2), round(load_after[0], 2)],
    }
    notes = (
        f"Median of {repeats} windows of ~{seconds}s per figure. valex: faer Par::Seq f32, portable x86-64 build "
        f"(no target-cpu), vzeroupper after each faer GEMM on. torch {version} CPU, 1 thread (the headline figures) "
        f"and 2 threads, torch.distributions.Normal as CleanRL (validation off), torch.optim.Adam default (foreach). Same update both sides: 17-64-64-6 policy + 17-64-64-1 value, dual-clip surrogate, clipped "
        f"value loss, grad-norm clip 0.5, Adam. 1-minute load average before/after: {extra['load_average_before_after']} "
        f"(2 cores shared with another engineer's builds). Extra: {json.dumps(extra)}.{extra_note}"
    )
    result = {
        "name": "ppo-update",
        "command": shlex.join([sys.executable] + sys.argv),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "figures": figures,
        "notes": notes,
    }
    out = ROOT / "bench" / "results" / "ppo-update.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
