"""Vector envs on `valex serve-env` against the same envs in this process (docs/design.md §4
"Environment server"). Needs Stable-Baselines3 (not a valex dependency):

    PYTHONPATH=actor-py SB3_PYTHON bench/perf/env_server_vector.py [--envs 8] [--out FILE]

SB3_PYTHON: an interpreter with stable-baselines3 (and torch), valex (``pip install --no-deps -e
actor-py``) and eclipse-zenoh.

One server (``python -m valex.envserver --num-envs K``, this interpreter) serves K Hopper-v5 envs
to one session. ``gym_vector_*``: steps per second of ``valex.RemoteVectorEnv`` and of a local
``gymnasium.vector.SyncVectorEnv`` of K envs, each action computed from the last observation
(``gym_vector_remote_over_local`` is their ratio). ``sb3_*``: the wall time of SB3 PPO's rollout
collection (``collect_rollouts``, timed between its rollout-start and rollout-end callbacks, not
its update) on ``valex.envserver.sb3.RemoteVecEnv`` and on a local ``DummyVecEnv`` of K envs
(``sb3_remote_over_local``: local time over remote time, so > 1 means remote is faster). The two
sides alternate, ``--rounds`` times each, and the medians are compared. ``*_workers_*``: the same
against a second server that steps the session's envs in ``--workers`` worker processes
(``serve-env --workers``), beside the local ``SyncVectorEnv`` and a local ``AsyncVectorEnv`` (one
process per env: gymnasium's own parallel vector env). ``*_threads_*``: the same against a third
server that steps the session's envs on ``--threads`` threads of its process (``serve-env
--threads``; MuJoCo releases the GIL in its step). Writes bench/results/env-server-vector.json.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import free_port, write_result  # noqa: E402

from valex.envserver.vector import RemoteVectorEnv  # noqa: E402

ENV = "Hopper-v5"
RUN = "bench"


def start_server(k: int, workers: int = 0, threads: int = 1) -> tuple[subprocess.Popen, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "valex.envserver", "--env", ENV, "--name", "vec", "--run", RUN]
    cmd += ["--num-envs", str(k), "--workers", str(workers), "--threads", str(threads), "--listen", endpoint]
    server = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    while "serving" not in (line := server.stderr.readline()):
        if not line:
            sys.exit("the env server did not start")
    return server, endpoint


def vector_sps(venv, steps: int) -> float:
    obs, _ = venv.reset(seed=0)
    act = venv.single_action_space.shape[0]
    t = time.perf_counter()
    for _ in range(steps):
        obs, *_ = venv.step(np.tanh(obs[:, :act]))
    return steps * venv.num_envs / (time.perf_counter() - t)


def rollout_seconds(venv, n_steps: int, rounds: int) -> list:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.times, self._t = [], 0.0

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.times.append(time.perf_counter() - self._t)

        def _on_step(self) -> bool:
            return True

    torch.set_num_threads(1)
    model = PPO(
        "MlpPolicy", venv, n_steps=n_steps, batch_size=n_steps * venv.num_envs, n_epochs=1, seed=0, device="cpu"
    )
    clock = Clock()
    try:
        model.learn(total_timesteps=n_steps * venv.num_envs * rounds, callback=clock)
    finally:
        venv.close()  # a remote VecEnv left open keeps its zenoh session, and the interpreter, alive
    return clock.times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=8, help="K, the envs of one session (default 8)")
    ap.add_argument("--steps", type=int, default=2000, help="vector steps per gym measurement")
    ap.add_argument("--n-steps", type=int, default=256, help="PPO n_steps: vector steps per rollout")
    ap.add_argument("--rounds", type=int, default=5, help="measurements per side, alternating")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the second server (default 2)")
    ap.add_argument("--threads", type=int, default=2, help="threads of the third server (default 2)")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/ (a trial run)")
    args = ap.parse_args()
    from stable_baselines3.common.vec_env import DummyVecEnv

    from valex.envserver.sb3 import RemoteVecEnv

    load_at_start = os.getloadavg()[0]
    k, w, t = args.envs, args.workers, args.threads
    make = [lambda: gym.make(ENV) for _ in range(k)]
    local_async = gym.vector.AsyncVectorEnv(make)  # forks: before this process runs zenoh's threads
    server, endpoint = start_server(k)
    pooled, pooled_endpoint = start_server(k, w)
    threaded, threaded_endpoint = start_server(k, threads=t)
    try:
        remote = RemoteVectorEnv(k, name="vec", connect=endpoint, run=RUN)
        remote_w = RemoteVectorEnv(k, name="vec", connect=pooled_endpoint, run=RUN)
        remote_t = RemoteVectorEnv(k, name="vec", connect=threaded_endpoint, run=RUN)
        local = gym.vector.SyncVectorEnv(make)
        gym_remote, gym_local, gym_remote_w, gym_async, gym_remote_t = [], [], [], [], []
        for _ in range(args.rounds):
            gym_remote.append(vector_sps(remote, args.steps))
            gym_local.append(vector_sps(local, args.steps))
            gym_remote_w.append(vector_sps(remote_w, args.steps))
            gym_async.append(vector_sps(local_async, args.steps))
            gym_remote_t.append(vector_sps(remote_t, args.steps))
        for venv in (remote, remote_w, remote_t, local, local_async):
            venv.close()
        sb3_remote, sb3_local, sb3_remote_w, sb3_remote_t = [], [], [], []
        for _ in range(args.rounds):  # one rollout a model: the sides alternate
            sb3_remote += rollout_seconds(RemoteVecEnv("vec", k, endpoint, RUN), args.n_steps, 1)
            sb3_local += rollout_seconds(DummyVecEnv(make), args.n_steps, 1)
            sb3_remote_w += rollout_seconds(RemoteVecEnv("vec", k, pooled_endpoint, RUN), args.n_steps, 1)
            sb3_remote_t += rollout_seconds(RemoteVecEnv("vec", k, threaded_endpoint, RUN), args.n_steps, 1)
    finally:
        for proc in (server, pooled, threaded):
            proc.terminate()
            proc.communicate(timeout=30)
    med = lambda xs: round(float(np.median(xs)), 4)  # noqa: E731
    figures = {
        "env": ENV,
        "num_envs": k,
        "gym_vector_remote_sps": med(gym_remote),
        "gym_vector_local_sps": med(gym_local),
        "gym_vector_remote_over_local": round(med(gym_remote) / med(gym_local), 3),
        "sb3_rollout_remote_s": med(sb3_remote),
        "sb3_rollout_local_s": med(sb3_local),
        "sb3_remote_over_local": round(med(sb3_local) / med(sb3_remote), 3),
        "workers": w,
        "gym_vector_workers_remote_sps": med(gym_remote_w),
        "gym_vector_async_local_sps": med(gym_async),
        "gym_vector_workers_remote_over_local": round(med(gym_remote_w) / med(gym_local), 3),
        "gym_vector_workers_remote_over_async": round(med(gym_remote_w) / med(gym_async), 3),
        "sb3_rollout_workers_remote_s": med(sb3_remote_w),
        "sb3_workers_remote_over_local": round(med(sb3_local) / med(sb3_remote_w), 3),
        "threads": t,
        "gym_vector_threads_remote_sps": med(gym_remote_t),
        "gym_vector_threads_remote_over_local": round(med(gym_remote_t) / med(gym_local), 3),
        "sb3_rollout_threads_remote_s": med(sb3_remote_t),
        "sb3_threads_remote_over_local": round(med(sb3_local) / med(sb3_remote_t), 3),
        "sb3_n_steps": args.n_steps,
        "gym_steps": args.steps,
        "rounds": args.rounds,
        "loadavg_1m_at_start": load_at_start,
    }
    write_result(
        "env-server-vector",
        figures,
        notes=f"One server process serving {k} {ENV} envs to one session over loopback TCP; the local side "
        "steps the same envs in this process (SyncVectorEnv, DummyVecEnv). *_workers_*: a second server stepping "
        f"the session's envs in {w} worker processes (serve-env --workers {w}), against the same local envs and "
        f"against a local AsyncVectorEnv ({k} processes). *_threads_*: a third server stepping the session's envs on "
        f"{t} threads of its process (serve-env --threads {t}), against the same local envs. Targets (issue 19): gym_vector_remote_over_local and "
        "sb3_remote_over_local >= 0.8, or against AsyncVectorEnv where the server uses workers.",
        path=args.out,
    )


if __name__ == "__main__":
    main()
