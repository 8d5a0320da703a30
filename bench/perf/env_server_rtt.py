"""Step round trips of `valex serve-env` on loopback, beside the local step time, and where a
round trip goes (docs/design.md §4 "Environment server").

    PYTHONPATH=actor-py .venv/bin/python bench/perf/env_server_rtt.py [--steps 5000] [--out FILE]

Per env (MountainCarContinuous-v0, whose step costs little, so the figures are mostly transport;
and Hopper-v5): ``local_step_us``, the median time of one ``env.step`` of a ``gymnasium.make``
env in this process, and ``local_k16_step_us``, of stepping 16 such envs one after the other;
``handle_k{1,16}_us``, the server's own cost of one step request of K envs (decode, K env steps,
encode) called in process; and per client (the Python ``EnvClient`` that ``RemoteEnv`` uses, and
the learner's Rust client, ``learner/examples/env_rtt.rs``) the p50 and p99 of ``--steps`` step
round trips at K = 1 and K = 16 against a server in another process, each action computed from
the observation the step before returned. Steps take the fast path (a publication each way);
``query_python_k*`` is the same Python client on the query path (a query per step, as before the
fast path). ``server_k{1,16}_handling_{p50,p99}_us`` is what the server measures inside its
zenoh callback, from the request's payload to its reply sent, and ``server_k*_overhead_*_us`` that
time beyond the envs' own step calls: ``server_overhead_k1_us`` is MountainCar's p50.
``k16_interleaved``: the K = 16 targets' ratios (``server_k16_handling_over_local``,
``python_k16_over_local``) from one more server, whose Python round trips alternate with local
16-env steps in blocks of 50, since the VM's speed drifts between measurements minutes apart;
``k16_threads2_interleaved`` and ``threads2_*_over_local``: the same with ``serve-env --threads 2``.
``zenoh_floor_p50_us`` is a query answered at once by a bare Python queryable (these three on the
low-latency transport, which serve-env offers and EnvClient asks for),
``zenoh_pubsub_fifo_floor_p50_us`` a publication answered at once by a bare Python subscriber,
the answer taken by a blocking FifoChannel receive as EnvClient takes it
(``zenoh_pubsub_floor_p50_us``: by a callback and a queue, as EnvClient did before): the parts
of a round trip no env server can save. ``rust_zenoh_pubsub_floor_p50_us`` is the same
publication round trip with Rust at both ends (``learner/examples/zenoh_floor.rs``): what a
server without Python would pay; ``tcp_floor_p50_us`` 64 bytes to an echo over a bare loopback
TCP socket: the host's own cost, under any transport. ``shm_floors.{plain,shm}_{64,8k}_p50_us``:
the publication round trip of 64 bytes and of 8 KiB each way, as plain payloads and in zenoh's
shared memory (the shared-memory option for a client on the server's host, measured bare). ``breakdown_k1_us`` splits MountainCar's K = 1 Python round trip into those parts.
Each round trip is measured twice: with the defaults and, prefixed ``lowlatency_``, with
bench/zenoh-lowlatency.json5 on both ends (zenoh's low-latency transport, for the Rust client
too). The top-level figures are MountainCarContinuous-v0's
with the Python client and the defaults (low latency where both ends ask: the Python client
always, the Rust client only with the ``lowlatency_`` config). ``rust_zenoh_pubsub_floor_p50_us``
and ``shm_floors`` are on zenoh's usual transport. Writes bench/results/env-server-rtt.json.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import queue
import re
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import free_port, write_result  # noqa: E402

from valex import protocol as p  # noqa: E402
from valex.envserver import EnvClient  # noqa: E402
from valex.envserver.server import EnvServer  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
VALEX = Path(sys.executable).parent / "valex"
RUST_CLIENT = ROOT / "target" / "release" / "examples" / "env_rtt"
RUST_FLOOR = ROOT / "target" / "release" / "examples" / "zenoh_floor"
ENVS = ["MountainCarContinuous-v0", "Hopper-v5"]
RUN = "bench"
LOWLATENCY = str(ROOT / "bench" / "zenoh-lowlatency.json5")
TRANSPORTS = {"": None, "lowlatency_": LOWLATENCY}
WARMUP = 200

FLOOR_SERVER = """
import sys, time, zenoh
from valex.transport import open_session
from valex.envserver.serve import fast_publisher
s = open_session((), mode="router", listen=[sys.argv[1]], config_file=sys.argv[2] or None, lowlatency=True)
def reply(q):
    q.reply(q.key_expr, b"x" * 64)
    q.drop()
q = s.declare_queryable("bench/floor", reply)
pub = fast_publisher(s, "bench/pong")
sub = s.declare_subscriber("bench/ping", zenoh.handlers.Callback(lambda sample: pub.put(b"x" * 64), indirect=False))
print("ready", flush=True)
time.sleep(3600)
"""


def pct(xs, q) -> float:
    return round(float(np.percentile(xs, q)), 1)


def policy(obs: np.ndarray, act_size: int) -> np.ndarray:
    """An action from the observation, as a policy's would be (no shortcut of a constant action)."""
    return np.tanh(obs[:, np.arange(act_size) % obs.shape[1]])


def local_step_us(env_id: str, steps: int, k: int = 1) -> float:
    """Median time of stepping ``k`` local envs one after the other (ended ones reset outside it)."""
    envs = [gym.make(env_id) for _ in range(k)]
    obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)]).astype(np.float64)
    act_size = int(np.prod(envs[0].action_space.shape))
    times = []
    for _ in range(max(steps // k, 200)):
        actions = policy(obs, act_size).astype(envs[0].action_space.dtype)
        done = np.zeros(k, bool)
        t = time.perf_counter()
        for i, env in enumerate(envs):
            obs[i], _, term, trunc, _ = env.step(actions[i])
            done[i] = term or trunc
        times.append(time.perf_counter() - t)
        for i in np.flatnonzero(done):
            obs[i] = envs[i].reset()[0]
    for env in envs:
        env.close()
    return round(float(np.median(times)) * 1e6, 2)


def handle_us(env_id: str, k: int, steps: int) -> float:
    server = EnvServer(env_id, "bench", num_envs=k)
    ok, raw = server.handle("spec", p.encode(p.EnvOpen("bench", k)))
    sid = p.decode_any(raw).session
    reset = p.encode(p.EnvReset(sid, 0, np.zeros(0, np.uint8), ""))
    obs = p.decode_any(server.handle("reset", reset)[1]).obs
    times = []
    for seq in range(steps):
        step = p.encode(p.EnvAct(sid, seq, np.zeros(0, np.uint8), False, policy(obs, server.act_size)))
        t = time.perf_counter()
        ok, raw = server.handle("act", step, key_session=sid)
        times.append(time.perf_counter() - t)
        reply = p.decode_any(raw)
        obs = reply.obs
        if reply.terminated.any() or reply.truncated.any():
            obs = p.decode_any(server.handle("reset", reset)[1]).obs
    server.close()
    return round(float(np.median(times)) * 1e6, 2)


def python_rtt(endpoint: str, name: str, k: int, steps: int, config, fast: bool = True) -> list:
    client = EnvClient(name, [endpoint], RUN, num_envs=k, zenoh_config=config, fast=fast)
    obs, _ = client.reset(seed=0)
    act_size = int(np.prod(client.action_space.shape))
    times = []
    for i in range(steps + WARMUP):
        t = time.perf_counter()
        obs, _, term, trunc, _ = client.step(policy(obs, act_size))
        if i >= WARMUP:
            times.append((time.perf_counter() - t) * 1e6)
        done = term | trunc
        if done.any():
            obs, _ = client.reset(mask=done)
    client.close()
    return times


def interleaved_k16(endpoint: str, name: str, env_id: str, steps: int, config, block: int = 50) -> dict:
    """Served and local K = 16 steps in alternating blocks of ``block`` steps, the same policy on
    both sides, resets outside the timed calls: the VM's speed drifts by half over minutes (Zen 4,
    2026-12-24: the same local loop took 2.4 ms in one 300-step window and 4.1 ms in another), so
    a ratio of two figures measured minutes apart says more about the drift than the server."""
    k = 16
    client = EnvClient(name, [endpoint], RUN, num_envs=k, zenoh_config=config)
    envs = [gym.make(env_id) for _ in range(k)]
    act_size = int(np.prod(envs[0].action_space.shape))
    dtype = envs[0].action_space.dtype
    served_obs, _ = client.reset(seed=0)
    local_obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)]).astype(np.float64)
    served, local = [], []
    for n in range(steps + WARMUP):
        t = time.perf_counter()
        served_obs, _, term, trunc, _ = client.step(policy(served_obs, act_size))
        if n >= WARMUP:
            served.append((time.perf_counter() - t) * 1e6)
        done = term | trunc
        if done.any():
            served_obs, _ = client.reset(mask=done)
        if (n + 1) % block == 0:  # then as many local steps
            for _ in range(block):
                actions = policy(local_obs, act_size).astype(dtype)
                ended = np.zeros(k, bool)
                t = time.perf_counter()
                for i, env in enumerate(envs):
                    local_obs[i], _, term_i, trunc_i, _ = env.step(actions[i])
                    ended[i] = term_i or trunc_i
                if n >= WARMUP:
                    local.append((time.perf_counter() - t) * 1e6)
                for i in np.flatnonzero(ended):
                    local_obs[i] = envs[i].reset()[0]
    client.close()
    for env in envs:
        env.close()
    return {"python_k16_p50_us": pct(served, 50), "local_k16_step_us": pct(local, 50), "steps": steps}


def rust_rtt(endpoint: str, name: str, k: int, steps: int, config) -> list:
    out = subprocess.run(
        [str(RUST_CLIENT), endpoint, RUN, name, str(k), str(steps), *([config] if config else [])],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return json.loads(out.stdout)["rtt_us"]


def zenoh_floors(steps: int, config) -> tuple[float, float, float]:
    """p50 of a bare query round trip, of a bare publication answered by a publication (the reply
    taken by a callback and a queue) and of the same with a blocking FifoChannel receive (as
    EnvClient takes it)."""
    import zenoh

    from valex.envserver.serve import fast_publisher
    from valex.transport import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-c", FLOOR_SERVER, endpoint, config or ""], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        s = open_session([endpoint], config_file=config, lowlatency=True)  # as serve-env and EnvClient
        query = []
        for i in range(steps + WARMUP):
            t = time.perf_counter()
            s.get("bench/floor", payload=b"y" * 64, timeout=5.0).recv()
            if i >= WARMUP:
                query.append((time.perf_counter() - t) * 1e6)
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        sub = s.declare_subscriber(
            "bench/pong", zenoh.handlers.Callback(lambda sample: inbox.put(sample.payload.to_bytes()), indirect=False)
        )
        pub = fast_publisher(s, "bench/ping")
        s.get("bench/floor", payload=b"y", timeout=5.0).recv()  # the declarations have arrived
        pubsub = []
        for i in range(steps + WARMUP):
            t = time.perf_counter()
            pub.put(b"y" * 64)
            inbox.get(timeout=5.0)
            if i >= WARMUP:
                pubsub.append((time.perf_counter() - t) * 1e6)
        sub.undeclare()
        # The same with the reply taken by a blocking FifoChannel receive on this thread instead
        # of a callback handing it over through a queue (one thread wake-up less), as EnvClient.
        fifo_sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
        s.get("bench/floor", payload=b"y", timeout=5.0).recv()
        fifo = []
        for i in range(steps + WARMUP):
            t = time.perf_counter()
            pub.put(b"y" * 64)
            fifo_sub.recv()
            if i >= WARMUP:
                fifo.append((time.perf_counter() - t) * 1e6)
        fifo_sub.undeclare()
        s.close()
        return pct(query, 50), pct(pubsub, 50), pct(fifo, 50)
    finally:
        proc.kill()
        proc.wait()


TCP_ECHO = """
import socket, sys
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
while data := s.recv(64):
    s.sendall(data)
"""


SHM_FLOOR_SERVER = """
import sys, time, zenoh
from valex.transport import open_session
from valex.envserver.serve import fast_publisher
s = open_session((), mode="router", listen=[sys.argv[1]])
provider = zenoh.shm.ShmProvider.default_backend(1 << 22)
policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
q = s.declare_queryable("bench/floor", lambda q: (q.reply(q.key_expr, b"x"), q.drop()))
pub = fast_publisher(s, "bench/pong")
def answer(sample):  # as many bytes as the request, in shared memory if it came in shared memory
    n = len(sample.payload)
    if sample.payload.as_shm() is None:
        pub.put(b"x" * n)
        return
    buf = provider.alloc(n, policy)
    buf[0:n] = b"x" * n
    pub.put(zenoh.ZBytes(buf))
sub = s.declare_subscriber("bench/ping", zenoh.handlers.Callback(answer, indirect=False))
print("ready", flush=True)
time.sleep(3600)
"""


def shm_floors(steps: int) -> dict:
    """p50 of a bare publication round trip (answered by a publication, taken by a blocking
    FifoChannel receive) of 64 bytes and of 8 KiB (about a 16-env Hopper reply with its infos),
    each as plain payloads and in zenoh's shared memory (both ends on this host, Python's zenoh):
    whether shared memory would make the fast path cheaper."""
    import zenoh

    from valex.envserver.serve import fast_publisher
    from valex.transport import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-c", SHM_FLOOR_SERVER, endpoint], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        s = open_session([endpoint])
        provider = zenoh.shm.ShmProvider.default_backend(1 << 22)
        policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
        sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
        pub = fast_publisher(s, "bench/ping")
        s.get("bench/floor", payload=b"y", timeout=5.0).recv()  # the declarations have arrived
        out = {}
        for size, label in ((64, "64"), (8192, "8k")):
            data = b"y" * size
            for shm in (False, True):
                rtt = []
                for i in range(steps + WARMUP):
                    t = time.perf_counter()
                    if shm:
                        buf = provider.alloc(size, policy)
                        buf[0:size] = data
                        pub.put(zenoh.ZBytes(buf))
                    else:
                        pub.put(data)
                    reply = sub.recv()
                    if shm and reply.payload.as_shm() is None:
                        raise RuntimeError("the shared-memory floor's answer came as a plain payload")
                    bytes(reply.payload)  # as a client reads its reply
                    if i >= WARMUP:
                        rtt.append((time.perf_counter() - t) * 1e6)
                out[f"{'shm' if shm else 'plain'}_{label}_p50_us"] = pct(rtt, 50)
        s.close()
        return out
    finally:
        proc.kill()
        proc.wait()


def rust_zenoh_floor(steps: int) -> list:
    """Round trips of a bare publication answered by a publication with Rust at both ends
    (learner/examples/zenoh_floor.rs): zenoh's own cost, no Python anywhere."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    echo = subprocess.Popen([str(RUST_FLOOR), "echo", endpoint], stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == "ready"
        out = subprocess.run(
            [str(RUST_FLOOR), "ping", endpoint, str(steps)], capture_output=True, text=True, check=True, timeout=600
        )
        return json.loads(out.stdout)["rtt_us"]
    finally:
        echo.kill()
        echo.wait()


def tcp_floor(steps: int) -> list:
    """Round trips of 64 bytes over a bare loopback TCP socket to an echo in another Python
    process: what this host's kernel and scheduler cost a round trip, under any transport."""
    import socket

    with socket.create_server(("127.0.0.1", 0)) as listener:
        echo = subprocess.Popen([sys.executable, "-c", TCP_ECHO, str(listener.getsockname()[1])])
        listener.settimeout(30)
        try:
            conn, _ = listener.accept()
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                rtt = []
                for i in range(steps + WARMUP):
                    t = time.perf_counter()
                    conn.sendall(b"y" * 64)
                    got = 0
                    while got < 64:
                        chunk = conn.recv(64 - got)
                        if not chunk:
                            raise RuntimeError("the TCP echo closed its socket")
                        got += len(chunk)
                    if i >= WARMUP:
                        rtt.append((time.perf_counter() - t) * 1e6)
        finally:
            echo.wait(timeout=30)
    return rtt


def codec_us(env_id: str, k: int, reps: int = 5000) -> dict:
    """The Python client's own share of a step, in process: encoding the request, decoding and
    checking the reply (with its K info dicts)."""
    server = EnvServer(env_id, "bench", num_envs=k)
    sid = p.decode_any(server.handle("spec", p.encode(p.EnvOpen("bench", k)))[1]).session
    obs = p.decode_any(server.handle("reset", p.encode(p.EnvReset(sid, 0, np.zeros(0, np.uint8), "")))[1]).obs
    actions = policy(obs, server.act_size)
    request = p.encode(p.EnvAct(sid, 1, np.zeros(0, np.uint8), False, actions))
    reply = server.handle("act", request, key_session=sid)[1]
    server.close()

    def median_us(fn) -> float:
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return round(float(np.median(times)) * 1e6, 2)

    return {
        "client_encode": median_us(lambda: p.encode(p.EnvAct(sid, 1, np.zeros(0, np.uint8), False, actions))),
        "client_decode": median_us(lambda: [json.loads(i) for i in p.decode_any(reply).infos]),
    }


HANDLING = re.compile(
    r"handling time p50 ([0-9.]+) us, p99 ([0-9.]+) us; steps beyond the envs' own calls "
    r"p50 ([0-9.na]+) us, p99 ([0-9.na]+) us"
)


def serve(env_id: str, k: int, config, work, extra: tuple = ()) -> tuple:
    """Runs ``work(endpoint)`` against `valex serve-env --num-envs K`; returns the server's own
    p50 / p99 handling time per request and p50 / p99 beyond the envs' step calls, as it logs
    them when stopped."""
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
            *extra,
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
    return tuple(float(found[i]) for i in range(1, 5)) if found else (None,) * 4


def measure_clients(row: dict, prefix: str, endpoint: str, env_id: str, k: int, steps: int, config) -> None:
    clients = [("python", python_rtt), ("rust", rust_rtt)]
    if not prefix:
        clients.append(("query_python", lambda *a: python_rtt(*a, fast=False)))
    for client, measure in clients:
        rtt = measure(endpoint, "bench", k, steps, config)
        name = f"{prefix}{client}_k{k}"
        row[f"{name}_p50_us"], row[f"{name}_p99_us"] = pct(rtt, 50), pct(rtt, 99)
        print(env_id, name, row[f"{name}_p50_us"], row[f"{name}_p99_us"], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="timed step round trips per client and K")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    args = ap.parse_args()
    for example in (RUST_CLIENT, RUST_FLOOR):
        if not example.exists():
            sys.exit(f"{example} is missing: cargo build --release -p valex-learner --examples")
    load_at_start = os.getloadavg()[0]
    per_env = {
        env_id: {
            "local_step_us": local_step_us(env_id, args.steps),
            "local_k16_step_us": local_step_us(env_id, args.steps, 16),
            **{f"handle_k{k}_us": handle_us(env_id, k, min(args.steps, 2000)) for k in (1, 16)},
        }
        for env_id in ENVS
    }
    floors = {}
    floors["rust_zenoh_pubsub_floor_p50_us"] = pct(rust_zenoh_floor(args.steps), 50)
    floors["tcp_floor_p50_us"] = pct(tcp_floor(args.steps), 50)
    floors["shm_floors"] = shm_floors(args.steps)
    for prefix, config in TRANSPORTS.items():
        (
            floors[f"{prefix}zenoh_floor_p50_us"],
            floors[f"{prefix}zenoh_pubsub_floor_p50_us"],
            floors[f"{prefix}zenoh_pubsub_fifo_floor_p50_us"],
        ) = zenoh_floors(args.steps, config)
        for env_id in ENVS:
            row = per_env[env_id]
            for k in (1, 16):
                handling = serve(
                    env_id,
                    k,
                    config,
                    functools.partial(
                        measure_clients, row, prefix, env_id=env_id, k=k, steps=args.steps, config=config
                    ),
                )
                for name, value in zip(
                    ("handling_p50", "handling_p99", "overhead_p50", "overhead_p99"), handling, strict=True
                ):
                    row[f"{prefix}server_k{k}_{name}_us"] = value
    for env_id, row in per_env.items():  # the K = 16 targets, as ratios to stepping 16 local envs
        local = row["local_k16_step_us"]
        row["rust_k16_over_local"] = round(row["rust_k16_p50_us"] / local, 3)
        # The two targets' ratios from one server's requests interleaved with the local steps.
        found = {}
        handling = serve(
            env_id,
            16,
            None,
            lambda e, found=found, env_id=env_id: found.update(interleaved_k16(e, "bench", env_id, args.steps, None)),
        )
        found["server_k16_handling_p50_us"] = handling[0]
        row["k16_interleaved"] = found
        row["server_k16_handling_over_local"] = round(handling[0] / found["local_k16_step_us"], 3)
        row["python_k16_over_local"] = round(found["python_k16_p50_us"] / found["local_k16_step_us"], 3)
        print(env_id, "interleaved", found, flush=True)
        # The same against a server stepping the envs on 2 threads (serve-env --threads 2).
        threaded = {}
        handling = serve(
            env_id,
            16,
            None,
            lambda e, threaded=threaded, env_id=env_id: threaded.update(
                interleaved_k16(e, "bench", env_id, args.steps, None)
            ),
            ("--threads", "2"),
        )
        threaded["server_k16_handling_p50_us"] = handling[0]
        row["k16_threads2_interleaved"] = threaded
        row["threads2_server_k16_handling_over_local"] = round(handling[0] / threaded["local_k16_step_us"], 3)
        row["threads2_python_k16_over_local"] = round(threaded["python_k16_p50_us"] / threaded["local_k16_step_us"], 3)
        print(env_id, "threads 2, interleaved", threaded, flush=True)
    head = per_env[ENVS[0]]
    codec = codec_us(ENVS[0], 1)
    breakdown = {
        **codec,
        "zenoh_pubsub_fifo_floor": floors["zenoh_pubsub_fifo_floor_p50_us"],
        "server_handling": head["server_k1_handling_p50_us"],
        "of_which_env_step": round(head["server_k1_handling_p50_us"] - head["server_k1_overhead_p50_us"], 1),
    }
    breakdown["unaccounted"] = round(
        head["python_k1_p50_us"]
        - breakdown["client_encode"]
        - breakdown["client_decode"]
        - breakdown["zenoh_pubsub_fifo_floor"]
        - breakdown["server_handling"],
        1,
    )
    figures = {
        "env": ENVS[0],
        "client": "python",
        "local_step_us": head["local_step_us"],
        **{f"k{k}_{q}_us": head[f"python_k{k}_{q}_us"] for k in (1, 16) for q in ("p50", "p99")},
        "server_overhead_k1_us": head["server_k1_overhead_p50_us"],
        **floors,
        "breakdown_k1_us": breakdown,
        "steps": args.steps,
        "loadavg_1m_at_start": load_at_start,
        "per_env": per_env,
    }
    print(json.dumps(figures, indent=2))
    write_result(
        "env-server-rtt",
        figures,
        notes="Server and client on one host over loopback TCP, neither pinned; steps on the fast path "
        "(a publication each way). Targets (issue 19): MountainCar K = 1 p50 <= 250 us from Python, <= 150 us "
        "from Rust, p99 <= 2 x p50, server_overhead_k1_us <= 30; Hopper K = 16 server handling <= 1.15 x and "
        "round trip <= 1.3 x the local 16-env step: server_k16_handling_over_local and python_k16_over_local come "
        "from k16_interleaved, a separate server whose K = 16 round trips alternate with local 16-env steps in "
        "blocks of 50 (the VM's speed drifts over minutes), threads2_*: the same server with --threads 2; rust_k16_over_local is over the sequential "
        "local_k16_step_us.",
        path=args.out,
    )


if __name__ == "__main__":
    main()
