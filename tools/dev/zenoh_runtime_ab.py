"""zenoh's default runtimes against one single-thread runtime, on the env server's fast path
(docs/design.md §4 "Environment server"):

    PYTHONPATH=actor-py .venv/bin/python tools/dev/zenoh_runtime_ab.py [--rounds 5] [--steps 2000]
        [--zenoh-config FILE] [--out FILE]

zenoh runs its work on tokio runtimes of its own (rx with 2 threads, tx, acc, net and app with
one each); a round trip crosses threads of them at both ends. ``ZENOH_RUNTIME`` (read once per
process) can hand every runtime over to one single-thread ``app`` runtime (``SINGLE`` below).
Each round starts a ``valex serve-env`` of MountainCarContinuous-v0 and a Python ``EnvClient``
process stepping it at K = 1 (each action from the last observation) three times: with the
default runtimes at both ends (``default``), with ``SINGLE`` on the server only (``server``) and
on both ends (``both``), the order rotating; per arm the medians of the rounds' p50 and p99, and
``<arm>_over_default``, the median of the rounds' p50 ratios to the default. The link is
otherwise valex's default, zenoh's low-latency transport (serve-env offers it, EnvClient asks);
``--zenoh-config`` gives both ends a zenoh config file as well, e.g. bench/zenoh-lowlatency.json5.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import free_port, write_result  # noqa: E402

from valex.transport import SINGLE_RUNTIME as SINGLE  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
VALEX = Path(sys.executable).parent / "valex"
ENV = "MountainCarContinuous-v0"
CLIENT = """
import json, sys, time
import numpy as np
from valex.envserver import EnvClient
endpoint, steps, config = sys.argv[1], int(sys.argv[2]), sys.argv[3] or None
client = EnvClient("ab", [endpoint], "bench", num_envs=1, zenoh_config=config)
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


ARMS = ("default", "server", "both")


def round_trip(arm: str, steps: int, config: Path | None) -> list:
    """p50 and p99 of one client's round trips, ``arm`` saying which ends run ``SINGLE``."""
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    single = dict(env, ZENOH_RUNTIME=SINGLE)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [str(VALEX), "serve-env", "--env", ENV, "--name", "ab", "--run", "bench", "--listen", endpoint]
        + ["--zenoh-runtime", "single" if arm != "default" else "default"]
        + (["--zenoh-config", str(config)] if config else []),
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        while "serving" not in (line := server.stderr.readline()):
            if not line:
                sys.exit("serve-env did not start")
        out = subprocess.run(
            [sys.executable, "-c", CLIENT, endpoint, str(steps), str(config or "")],
            capture_output=True,
            text=True,
            env=single if arm == "both" else env,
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
    ap.add_argument("--rounds", type=int, default=5, help="rounds, each arm once per round (default 5)")
    ap.add_argument("--steps", type=int, default=2000, help="timed round trips per arm and round")
    ap.add_argument("--zenoh-config", type=Path, help="a zenoh config file for both ends (default: none)")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    args = ap.parse_args()
    load_at_start = os.getloadavg()[0]
    got: dict = {arm: [] for arm in ARMS}
    for r in range(args.rounds):
        for arm in ARMS[r % 3 :] + ARMS[: r % 3]:
            got[arm].append(round_trip(arm, args.steps, args.zenoh_config))
            print(arm, got[arm][-1], flush=True)
    med = lambda xs: round(float(np.median(xs)), 1)  # noqa: E731
    figures = {"env": ENV}
    for arm, rows in got.items():
        figures[f"{arm}_k1_p50_us"] = med([p50 for p50, _ in rows])
        figures[f"{arm}_k1_p99_us"] = med([p99 for _, p99 in rows])
    for arm in ARMS[1:]:
        ratios = [a[0] / d[0] for a, d in zip(got[arm], got["default"], strict=True)]
        figures[f"{arm}_over_default"] = round(float(np.median(ratios)), 3)
    figures |= {
        "per_round_p50_us": {arm: [round(p50, 1) for p50, _ in rows] for arm, rows in got.items()},
        "zenoh_runtime_single": SINGLE,
        "zenoh_config": str(args.zenoh_config) if args.zenoh_config else None,
        "rounds": args.rounds,
        "steps": args.steps,
        "loadavg_1m_at_start": load_at_start,
    }
    write_result(
        "zenoh-runtime-ab",
        figures,
        notes="MountainCar K = 1 fast-path round trips from a Python EnvClient to valex serve-env over loopback TCP: "
        "default = zenoh's default runtimes at both ends (serve-env --zenoh-runtime default), server = the server on "
        "one single-thread runtime (--zenoh-runtime single), both = the client too (ZENOH_RUNTIME=zenoh_runtime_single "
        "in its environment); the order rotating round by round; figures are medians over rounds.",
        path=args.out,
    )


if __name__ == "__main__":
    main()
