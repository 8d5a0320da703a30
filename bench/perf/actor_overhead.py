"""What the actor costs on top of the bare environment: Hopper-v5 steps/s of (i) the raw
single-process Gymnasium loop with random actions (env.step + reset) and (ii) the actor's
collection loop (valex.collector, Rollout encode, zenoh publish to a router session opened here,
which counts what it receives), for K = 1 and K = 8 (per env-step), with M1 weights (a 64-64 tanh
πi) and with M2 weights (πi and an independently drawn πe of the same shape, λ at the median
selector KL over the states πi visits, so that both policies act).

    PYTHONPATH=actor-py .venv/bin/python bench/perf/actor_overhead.py [--seconds S]

Rounds alternate raw / M1 K=1 / M1 K=8 / M2 K=1 / M2 K=8 so that load from other processes hits
all alike; each figure is the median over rounds. Writes bench/results/actor-overhead.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import write_result  # noqa: E402

from valex import protocol as p  # noqa: E402
from valex.collector import Collector  # noqa: E402
from valex.envs import env_spec_summary, make_vector_env  # noqa: E402
from valex.policy import Behaviour, Mlp, Normalizer, kl_divergence  # noqa: E402
from valex.protocol import keys  # noqa: E402
from valex.transport import open_session, reliable_publisher  # noqa: E402

ENV, T, RUN = "Hopper-v5", 256, "bench"


def policy(rng: np.random.Generator, d: int, a: int) -> p.PolicyParams:
    def dense(i, o, act):
        return p.Dense(i, o, act, rng.normal(0, 1 / np.sqrt(i), (o, i)).astype(np.float32), np.zeros(o, np.float32))

    return p.PolicyParams(
        [dense(d, 64, p.Activation.TANH), dense(64, 64, p.Activation.TANH), dense(64, a, p.Activation.IDENTITY)],
        # σ = 1/√3, the std of the raw loop's uniform [-1, 1] actions: similar falls, so
        # both loops pay for about as many resets.
        np.full(a, -0.5 * np.log(3.0), np.float32),
    )


def m1_weights(d: int, a: int, low, high) -> p.Weights:
    return p.Weights(
        1,
        p.Method.M1,
        0.0,
        1,
        d,
        a,
        low,
        high,
        p.ObsNorm(np.zeros(d, np.float32), np.ones(d, np.float32), 1e-8, 10.0),
        p.RolloutPlan(T, True),
        policy(np.random.default_rng(0), d, a),
        None,
    )


def m2_weights(d: int, a: int, low, high) -> p.Weights:
    """πi as for M1, πe drawn independently; λ = the median of D = KL(πi ‖ πe) over states that πi's
    own episodes visit."""
    w = m1_weights(d, a, low, high)
    w.method, w.explore = p.Method.M2, policy(np.random.default_rng(1), d, a)
    envs, obs = make_vector_env(ENV, 1, 1)
    rollout = Collector(envs, obs, env_spec_summary(envs), "lambda", 1, lambda e: None).collect(Behaviour(w), 2048)
    envs.close()
    x = Normalizer(w.obs_norm)(rollout.obs.reshape(-1, d))
    w.lambda_ = float(
        np.median(kl_divergence(Mlp(w.exploit)(x), w.exploit.log_std, Mlp(w.explore)(x), w.explore.log_std))
    )
    return w


def raw_sps(seconds: float, sample: bool = False):
    """env.step + reset with uniform random actions, drawn in advance (the strict baseline: only the
    env is timed) or by ``action_space.sample()`` per step (the usual random-agent loop).
    Returns steps/s and the mean episode length."""
    env = gym.make(ENV)
    env.reset(seed=0)
    env.action_space.seed(0)
    space = env.action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, (4096, *space.shape)).astype(space.dtype)
    n, episodes, start = 0, 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for i in range(256):
            _, _, term, trunc, _ = env.step(space.sample() if sample else actions[(n + i) % 4096])
            if term or trunc:
                env.reset()
                episodes += 1
        n += 256
    rate = n / (time.perf_counter() - start)
    env.close()
    return rate, n / max(episodes, 1)


class ActorLoop:
    """The actor's collection path, minus waiting for weights (one Behaviour throughout)."""

    def __init__(self, k: int, weights: p.Weights, client: zenoh.Session):
        name = f"{weights.method.name.lower()}-k{k}"
        self.envs, obs = make_vector_env(ENV, k, 0)
        spec = env_spec_summary(self.envs)
        self.behaviour = Behaviour(weights)
        rollout_pub = reliable_publisher(client, keys.rollout(RUN, name))
        episode_pub = reliable_publisher(client, keys.episode(RUN, name))
        self.episode_lengths, self.explored, self.steps = [], 0, 0

        def on_episode(e: p.EpisodeStats):
            self.episode_lengths.append(e.length)
            episode_pub.put(p.encode(e))

        self.collector = Collector(self.envs, obs, spec, name, 0, on_episode)
        self.publish = rollout_pub.put
        self.k = k

    def sps(self, seconds: float) -> float:
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            rollout = self.collector.collect(self.behaviour, T)
            self.publish(p.encode(rollout))
            self.explored += int(rollout.selected.sum())
            n += T * self.k
        self.steps += n
        return n / (time.perf_counter() - start)


def profile(loops: dict, raw_env_sps: float) -> dict:
    """µs per env-step at K = 1: inference (Behaviour.decide on one row, plus finish's log-probs for
    a chunk spread over its steps) for M1 and M2, the vector env's step (Hopper's own step
    included, random actions), and encode + publish of a chunk spread over its steps."""
    rng, n, f32 = np.random.default_rng(0), 5000, np.float32
    out = {"raw_step_us": round(1e6 / raw_env_sps, 1)}
    d, a = loops["m1", 1].collector.spec.obs_dim, loops["m1", 1].collector.spec.act_dim
    obs, z = rng.normal(0, 1, (1, d)).astype(f32), rng.standard_normal((1, a), dtype=f32)
    row = (np.zeros((1, a), f32), np.zeros(1, np.uint8), np.zeros(1, f32))
    chunk = (
        rng.standard_normal((T, 1, a), dtype=f32),
        np.zeros((T, 1), np.uint8),
        np.zeros((T, 1), f32),
        np.zeros((T, 1), f32),
    )
    for key, loop in (("inference_us", loops["m1", 1]), ("inference_m2_us", loops["m2", 1])):
        beh = loop.behaviour
        start = time.perf_counter()
        for _ in range(n):
            beh.decide(obs, z, row)
        decide_us = (time.perf_counter() - start) / n * 1e6
        start = time.perf_counter()
        for _ in range(50):
            beh.finish(*chunk)
        out[key] = round(decide_us + (time.perf_counter() - start) / 50 / T * 1e6, 1)
    envs = loops["m1", 1].envs
    a = rng.uniform(-1, 1, (n, 1, 3)).astype(np.float32)
    start = time.perf_counter()
    for i in range(n):
        envs.step(a[i])
    out["vector_env_step_us"] = round((time.perf_counter() - start) / n * 1e6, 1)
    loop = loops["m1", 1]
    rollout = loop.collector.collect(loop.behaviour, T)
    start = time.perf_counter()
    for _ in range(50):
        loop.publish(p.encode(rollout))
    out["encode_publish_us_per_step"] = round((time.perf_counter() - start) / 50 / T * 1e6, 2)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="length of each measurement")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()

    port = __import__("socket").socket()
    port.bind(("127.0.0.1", 0))
    endpoint = f"tcp/127.0.0.1:{port.getsockname()[1]}"
    port.close()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(conf)
    received = {"bytes": 0, "chunks": 0}

    def count(sample):
        received["bytes"] += len(sample.payload)
        received["chunks"] += 1

    sub = router.declare_subscriber(f"valex/{RUN}/rollout/*", count)
    client = open_session([endpoint])
    try:  # an open zenoh session keeps the process alive: close both whatever happens
        envs, _ = make_vector_env(ENV, 1, 0)
        spec = env_spec_summary(envs)
        envs.close()
        weights = {
            "m1": m1_weights(spec.obs_dim, spec.act_dim, spec.act_low, spec.act_high),
            "m2": m2_weights(spec.obs_dim, spec.act_dim, spec.act_low, spec.act_high),
        }
        loops = {(m, k): ActorLoop(k, weights[m], client) for m in ("m1", "m2") for k in (1, 8)}
        for loop in loops.values():
            loop.sps(0.5)  # warm-up: first chunk, zenoh routes
            loop.episode_lengths.clear()
            loop.explored = loop.steps = 0
        raw, raw_sample = [], []
        actor = {key: [] for key in loops}
        for _ in range(args.rounds):
            rate, raw_episode_length = raw_sps(args.seconds)
            raw.append(rate)
            raw_sample.append(raw_sps(args.seconds / 2, sample=True)[0])
            for key, loop in loops.items():
                actor[key].append(loop.sps(args.seconds))
        raw_env_sps = statistics.median(raw)
        sps = {key: statistics.median(x) for key, x in actor.items()}
        prof = profile(loops, raw_env_sps)
        for key, m in (("collector_us", "m1"), ("collector_m2_us", "m2")):
            prof[key] = round(
                1e6 / sps[m, 1]
                - prof["vector_env_step_us"]
                - prof[key.replace("collector", "inference")]
                - prof["encode_publish_us_per_step"],
                1,
            )
        time.sleep(0.5)
        sub.undeclare()
    finally:
        client.close()
        router.close()

    m2 = [loops["m2", k] for k in (1, 8)]
    figures = {
        "ratio": round(sps["m1", 1] / raw_env_sps, 3),
        "ratio_k8": round(sps["m1", 8] / raw_env_sps, 3),
        "ratio_m2": round(sps["m2", 1] / raw_env_sps, 3),
        "ratio_m2_k8": round(sps["m2", 8] / raw_env_sps, 3),
        "raw_env_sps": round(raw_env_sps),
        "raw_env_sps_action_space_sample": round(statistics.median(raw_sample)),
        "actor_sps_k1": round(sps["m1", 1]),
        "actor_sps_k8": round(sps["m1", 8]),
        "actor_sps_m2_k1": round(sps["m2", 1]),
        "actor_sps_m2_k8": round(sps["m2", 8]),
        "m2_lambda": round(weights["m2"].lambda_, 4),
        "m2_exploit_share": round(1 - sum(x.explored for x in m2) / sum(x.steps for x in m2), 3),
        "chunk_steps": T,
        "raw_mean_episode_length": round(raw_episode_length, 1),
        "actor_mean_episode_length_k1": round(float(np.mean(loops["m1", 1].episode_lengths)), 1),
        "actor_mean_episode_length_m2_k1": round(float(np.mean(loops["m2", 1].episode_lengths)), 1),
        "rounds_raw_sps": [round(x) for x in raw],
        **{f"rounds_actor_sps_{m}_k{k}": [round(x) for x in actor[m, k]] for m, k in loops},
        "chunks_received": received["chunks"],
        **prof,
    }
    notes = (
        f"ratio = M1 actor K=1 / raw, K=1 being valex-actor's default --num-envs; ratio_k8 = per-env-step "
        "rate of K=8 / raw; ratio_m2 and ratio_m2_k8 the same with M2 weights. raw_env_sps: Hopper-v5 env.step "
        "+ reset with uniform random actions drawn in advance (only the env timed); "
        "raw_env_sps_action_space_sample: the same with action_space.sample() per step. "
        f"Actor: 64-64 tanh policies, T={T} steps per chunk, rollouts published through a client session over "
        "loopback TCP to a router session in this process, which counted every chunk. M2: πe drawn independently "
        "of πi (same shapes, so both run as one stacked forward), λ = m2_lambda, the median of KL(πi ‖ πe) "
        "over states πi visits; m2_exploit_share is the share of M2 steps that acted with πi. "
        f"Profile at K=1, µs per env-step: raw Hopper {prof['raw_step_us']}; valex's SameStepVectorEnv step "
        f"incl. Hopper {prof['vector_env_step_us']}; inference (normalise, MLP, selector, log-prob) M1 "
        f"{prof['inference_us']}, M2 {prof['inference_m2_us']}; collector bookkeeping (buffer writes, clipping, "
        f"episode ends) M1 {prof['collector_us']}, M2 {prof['collector_m2_us']}; encode+publish "
        f"{prof['encode_publish_us_per_step']} (collector = actor time per step minus the other three, so it "
        "also holds the extra resets of the actor's shorter episodes, and the cache misses the env's step and "
        "the policy inflict on each other: inference is timed hot here and costs more inside the loop). "
        "A numpy call costs ≈0.3 µs hot when its operands have one shape and are contiguous, "
        "≈0.8 µs when it broadcasts, so at K=1 the overhead is the number of calls per step (9 in M1 "
        "inference, 12 in M2, 2 plus the row writes in the collector), shared by the K envs at K=8. Against the "
        "action_space.sample() loop the M1 K=1 ratio is "
        f"{sps['m1', 1] / statistics.median(raw_sample):.2f}. Shared 2-core machine (other engineers building "
        "and testing): rounds listed to show the spread."
    )
    write_result("actor-overhead", figures, notes)


if __name__ == "__main__":
    main()
