"""Step round trips of `valex serve-env` on loopback, beside the local step time
(docs/design.md §4 "Environment server").

    PYTHONPATH=actor-py .venv/bin/python bench/env_server_rtt.py [--steps 5000]

Per env (MountainCarContinuous-v0, whose step costs little, so the figures are mostly transport;
and Hopper-v5): ``local_step_us``, the median time of one ``env.step`` of a ``gymnasium.make``
env in this process; ``handle_k{1,16}_us``, the server's own cost of one step request of K envs
(decode, K env steps, encode) called in process; and per client (the Python ``EnvClient`` that
``RemoteEnv`` uses, and the learner's Rust client, ``learner/examples/env_rtt.rs``) the p50 and
p99 of ``--steps`` step round trips at K = 1 and K = 16 against a server in another process.
``zenoh_floor_p50_us`` is a query answered at once by a bare Python queryable: the part of a
round trip no env server can save. ``server_k{1,16}_handling_{p50,p99}_us`` is the same
work as ``handle_k*_us`` timed by the server itself inside its query callback, between requests
that arrive one round trip apart (its caches and the core have gone cold by then). Each figure is measured twice: with zenoh's default unicast
transport and, prefixed ``lowlatency_``, with its low-latency one on both ends
(bench/zenoh-lowlatency.json5). The top-level figures are MountainCarContinuous-v0's with the
Python client and the default transport. Writes bench/results/env-server-rtt.json.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import free_port, write_result  # noqa: E402

from valex import protocol as p  # noqa: E402
from valex.envserver import EnvClient  # noqa: E402
from valex.envserver.server import EnvServer  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
VALEX = Path(sys.executable).parent / "valex"
RUST_CLIENT = ROOT / "target" / "release" / "examples" / "env_rtt"
ENVS = ["MountainCarContinuous-v0", "Hopper-v5"]
RUN = "bench"
LOWLATENCY = str(Path(__file__).resolve().parent / "zenoh-lowlatency.json5")
TRANSPORTS = {"": None, "lowlatency_": LOWLATENCY}

FLOOR_SERVER = """
import sys, time, zenoh
from valex.transport import open_session
s = open_session((), mode="router", listen=[sys.argv[1]], config_file=sys.argv[2] or None)
def reply(q):
    q.reply(q.key_expr, b"x" * 64)
    q.drop()
q = s.declare_queryable("bench/floor", reply)
print("ready", flush=True)
time.sleep(3600)
"""


def pct(xs, q) -> float:
    return round(float(np.percentile(xs, q)), 1)


def local_step_us(env_id: str, steps: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        times.append(time.perf_counter() - t)
        if term or trunc:
            env.reset()
    return round(float(np.median(times)) * 1e6, 2)


def handle_us(env_id: str, k: int, steps: int) -> float:
    server = EnvServer(env_id, "bench", num_envs=k)
    ok, raw = server.handle("spec", p.encode(p.EnvOpen("bench", k)))
    sid = p.decode_any(raw).session
    reset = p.encode(p.EnvReset(sid, 0, np.zeros(0, np.uint8), ""))
    server.handle("reset", reset)
    step = p.encode(p.EnvStep(sid, np.zeros(k * server.act_size)))
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        ok, raw = server.handle("step", step)
        times.append(time.perf_counter() - t)
        reply = p.decode_any(raw)
        if reply.terminated.any() or reply.truncated.any():
            server.handle("reset", reset)
    server.close()
    return round(float(np.median(times)) * 1e6, 2)


def python_rtt(endpoint: str, name: str, k: int, steps: int, config) -> list:
    client = EnvClient(name, [endpoint], RUN, num_envs=k, zenoh_config=config)
    client.reset(seed=0)
    actions = np.zeros((k, int(np.prod(client.action_space.shape))))
    times = []
    for i in range(steps + 200):
        t = time.perf_counter()
        _, _, term, trunc, _ = client.step(actions)
        if i >= 200:
            times.append((time.perf_counter() - t) * 1e6)
        done = term | trunc
        if done.any():
            client.reset(mask=done)
    client.close()
    return times


def rust_rtt(endpoint: str, name: str, k: int, steps: int, config) -> list:
    out = subprocess.run(
        [str(RUST_CLIENT), endpoint, RUN, name, str(k), str(steps), *([config] if config else [])],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return json.loads(out.stdout)["rtt_us"]


def zenoh_floor(steps: int, config) -> float:
    from valex.transport import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-c", FLOOR_SERVER, endpoint, config or ""], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        s = open_session([endpoint], config_file=config)
        times = []
        for i in range(steps + 200):
            t = time.perf_counter()
            s.get("bench/floor", payload=b"y" * 64, timeout=5.0).recv()
            if i >= 200:
                times.append((time.perf_counter() - t) * 1e6)
        s.close()
        return pct(times, 50)
    finally:
        proc.kill()
        proc.wait()


HANDLING = re.compile(r"handling time p50 ([0-9.]+) us, p99 ([0-9.]+) us")


def serve(env_id: str, k: int, config, work) -> tuple:
    """Runs ``work(endpoint)`` against `valex serve-env --num-envs K`; returns the server's own
    p50 / p99 handling time per request (in its query callback), which it logs when stopped."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [
            str(VALEX),
            "serve-env",
            "--env",
            env_id,
            "--name",
            "bench",
            "--run",
            RUN,
            "--num-envs",
            str(k),
            "--listen",
            endpoint,
            *(["--zenoh-config", config] if config else []),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        while "serving" not in (line := server.stderr.readline()):
            if not line:
                sys.exit(f"serve-env did not start for {env_id}")
        work(endpoint)
    finally:
        server.terminate()
        log = server.communicate(timeout=30)[1]
    found = HANDLING.search(log)
    return (float(found[1]), float(found[2])) if found else (None, None)


def measure_clients(row: dict, prefix: str, endpoint: str, env_id: str, k: int, steps: int, config) -> None:
    for client, measure in (("python", python_rtt), ("rust", rust_rtt)):
        rtt = measure(endpoint, "bench", k, steps, config)
        name = f"{prefix}{client}_k{k}"
        row[f"{name}_p50_us"], row[f"{name}_p99_us"] = pct(rtt, 50), pct(rtt, 99)
        print(env_id, name, row[f"{name}_p50_us"], row[f"{name}_p99_us"], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="timed step round trips per client and K")
    args = ap.parse_args()
    if not RUST_CLIENT.exists():
        sys.exit(f"{RUST_CLIENT} is missing: cargo build --release --example env_rtt")
    per_env = {
        env_id: {
            "local_step_us": local_step_us(env_id, args.steps),
            **{f"handle_k{k}_us": handle_us(env_id, k, min(args.steps, 2000)) for k in (1, 16)},
        }
        for env_id in ENVS
    }
    floors = {}
    for prefix, config in TRANSPORTS.items():
        floors[f"{prefix}zenoh_floor_p50_us"] = zenoh_floor(args.steps, config)
        for env_id in ENVS:
            row = per_env[env_id]
            for k in (1, 16):
                handling = serve(
                    env_id,
                    k,
                    config,
                    lambda endpoint: measure_clients(row, prefix, endpoint, env_id, k, args.steps, config),
                )
                row[f"{prefix}server_k{k}_handling_p50_us"], row[f"{prefix}server_k{k}_handling_p99_us"] = handling
    head = per_env[ENVS[0]]
    figures = {
        "env": ENVS[0],
        "client": "python",
        "local_step_us": head["local_step_us"],
        **{f"k{k}_{q}_us": head[f"python_k{k}_{q}_us"] for k in (1, 16) for q in ("p50", "p99")},
        **floors,
        "steps": args.steps,
        "per_env": per_env,
    }
    print(json.dumps(figures, indent=2))
    write_result(
        "env-server-rtt",
        figures,
        notes="Server and client on one host over loopback TCP, neither pinned; target p50 <= 200 us at K = 1.",
    )


if __name__ == "__main__":
    main()
