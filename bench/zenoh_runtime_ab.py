"""zenoh's default runtimes against one single-thread runtime, on the env server's fast path
(docs/design.md §4 "Environment server"):

    PYTHONPATH=actor-py .venv/bin/python bench/zenoh_runtime_ab.py [--rounds 5] [--steps 2000] [--out FILE]

zenoh runs its work on tokio runtimes of its own (rx with 2 threads, tx, acc, net and app with
one each); a round trip crosses threads of them at both ends. ``ZENOH_RUNTIME`` (read once per
process) can hand every runtime over to one single-thread ``app`` runtime (``SINGLE`` below).
Each round starts a ``valex serve-env`` of MountainCarContinuous-v0 and a Python ``EnvClient``
process stepping it at K = 1 (each action from the last observation), once with the default
runtimes and once with ``SINGLE`` on both ends, the order alternating; per side the medians of
the rounds' p50 and p99, and ``single_over_default``, the median of the rounds' p50 ratios.
Writes bench/results/zenoh-runtime-ab.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import free_port, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
VALEX = Path(sys.executable).parent / "valex"
ENV = "MountainCarContinuous-v0"
SINGLE = (
    "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"
)
CLIENT = """
import json, sys, time
import numpy as np
from valex.envserver import EnvClient
endpoint, steps = sys.argv[1], int(sys.argv[2])
client = EnvClient("ab", [endpoint], "bench", num_envs=1)
obs, _ = client.reset(0)
rtt = []
for i in range(steps + 200):
    t = time.perf_counter()
    reply = client.act(np.tanh(obs[:, :1]))
    if i >= 200:
        rtt.append((time.perf_counter() - t) * 1e6)
    obs = reply.obs
    if reply.terminated.any() or reply.truncated.any():
        obs, _ = client.reset(None)
client.close()
print(json.dumps([float(np.percentile(rtt, 50)), float(np.percentile(rtt, 99))]))
"""


def round_trip(single: bool, steps: int) -> list:
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    if single:
        env["ZENOH_RUNTIME"] = SINGLE
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [str(VALEX), "serve-env", "--env", ENV, "--name", "ab", "--run", "bench", "--listen", endpoint],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        while "serving" not in (line := server.stderr.readline()):
            if not line:
                sys.exit("serve-env did not start")
        out = subprocess.run(
            [sys.executable, "-c", CLIENT, endpoint, str(steps)],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        if out.returncode:
            sys.exit(f"the client failed:\n{out.stderr[-3000:]}")
        return json.loads(out.stdout)
    finally:
        server.terminate()
        server.communicate(timeout=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5, help="rounds, each side once per round (default 5)")
    ap.add_argument("--steps", type=int, default=2000, help="timed round trips per side and round")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    args = ap.parse_args()
    load_at_start = os.getloadavg()[0]
    default, single = [], []
    for r in range(args.rounds):
        for side in (False, True) if r % 2 == 0 else (True, False):
            (single if side else default).append(round_trip(side, args.steps))
            print("single" if side else "default", (single if side else default)[-1], flush=True)
    med = lambda xs: round(float(np.median(xs)), 1)  # noqa: E731
    figures = {
        "env": ENV,
        "default_k1_p50_us": med([d[0] for d in default]),
        "default_k1_p99_us": med([d[1] for d in default]),
        "single_k1_p50_us": med([s[0] for s in single]),
        "single_k1_p99_us": med([s[1] for s in single]),
        "single_over_default": round(float(np.median([s[0] / d[0] for s, d in zip(single, default)])), 3),
        "per_round_p50_us": {"default": [round(d[0], 1) for d in default], "single": [round(s[0], 1) for s in single]},
        "zenoh_runtime_single": SINGLE,
        "rounds": args.rounds,
        "steps": args.steps,
        "loadavg_1m_at_start": load_at_start,
    }
    write_result(
        "zenoh-runtime-ab",
        figures,
        notes="MountainCar K = 1 fast-path round trips from a Python EnvClient to valex serve-env over loopback TCP, "
        "with zenoh's default runtimes and with ZENOH_RUNTIME=zenoh_runtime_single on both ends, the order alternating "
        "round by round; figures are medians over rounds.",
        path=args.out,
    )


if __name__ == "__main__":
    main()
