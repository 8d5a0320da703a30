"""End to end on loopback with M3: M2 plus the GAIL discriminator trained on demonstrations that
Python wrote and Rust read (MountainCarContinuous-v0, a scripted energy-pumping expert)."""

import gymnasium as gym
import numpy as np
from test_train_e2e import CONFIGS, metrics, train, untimed

from valex.demos import DemoWriter

CFG = CONFIGS / "mountaincar-m3-short.toml"


def pumping_demos(path, episodes=6, env_id="MountainCarContinuous-v0"):
    """Push along the velocity: reaches the flag in ~100-120 steps from any start."""
    env, w = gym.make(env_id), DemoWriter()
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        o, a, n, ret, done = [], [], [], 0.0, False
        while not done:
            act = np.array([1.0 if obs[1] >= 0 else -1.0], np.float32)
            nxt, r, term, trunc, _ = env.step(act)
            o.append(obs), a.append(act), n.append(nxt)
            ret, obs, done = ret + r, nxt, term or trunc
        w.add_episode(o, a, n, ret)
    env.close()
    return w.save(path, env_id=env_id, source="scripted pumping", episodes=episodes, success_rate=1.0, kept="all")


def demos_arg(path):
    return ["--set", f'gail.demos="{path}"']


def test_m3_short_run_trains_the_discriminator_and_is_reproducible(learner_bin, tmp_path):
    demos = pumping_demos(tmp_path / "demos.npz")
    r = train(learner_bin, CFG, tmp_path / "a", *demos_arg(demos))
    assert "training M3 on MountainCarContinuous-v0" in r.stderr and "final evaluation" in r.stdout
    rows = metrics(tmp_path / "a")
    assert [x["iteration"] for x in rows] == list(range(1, 9)) and rows[-1]["global_step"] == 8192
    for key in (
        "gail/loss",
        "gail/expert_accuracy",
        "gail/agent_accuracy",
        "gail/expert_d",
        "gail/agent_d",
        "gail/reward_raw_mean",
        "gail/reward_scaled_mean",
        "time/update/gail",
        "icm/forward_loss",
        "selector/exploit_share",
        "explore/policy_loss",
    ):
        assert all(key in x for x in rows), key
    # A scripted bang-bang expert against Gaussian agents: the discriminator learns to tell them
    # apart within a few iterations, and its reward is positive.
    assert rows[-1]["gail/expert_accuracy"] > 0.8 and rows[-1]["gail/agent_accuracy"] > 0.6, rows[-1]
    assert rows[-1]["gail/loss"] < rows[0]["gail/loss"]
    assert all(x["gail/reward_raw_mean"] > 0 for x in rows)
    assert (tmp_path / "a" / "checkpoints" / "00000008" / "gail.safetensors").exists()
    train(learner_bin, CFG, tmp_path / "b", *demos_arg(demos))
    assert untimed(rows) == untimed(metrics(tmp_path / "b"))


def test_m3_resume_continues_counters_and_the_discriminator(learner_bin, tmp_path):
    demos = pumping_demos(tmp_path / "demos.npz")
    run_dir = tmp_path / "run"
    train(learner_bin, CFG, run_dir, *demos_arg(demos), "--total-steps", "4096")
    r = train(learner_bin, None, run_dir, "--total-steps", "8192")
    assert "trained 8192 steps in 8 iterations" in r.stdout, r.stdout
    rows = metrics(run_dir)
    assert [x["iteration"] for x in rows] == list(range(1, 9))
    assert [x["policy_version"] for x in rows] == list(range(1, 9))
    assert all("gail/loss" in x for x in rows)
    assert (run_dir / "checkpoints" / "00000008" / "gail.safetensors").exists()
    # (That the restored discriminator, optimiser and sampler continue bit for bit is the
    # learner's unit test checkpoint_round_trip_restores_every_m3_component: resumed actors
    # restart their envs, so the batches here differ from an uninterrupted run's.)


def test_m3_refuses_bad_demonstrations_before_any_actor_starts(learner_bin, tmp_path):
    wrong_env = pumping_demos(tmp_path / "pendulum.npz", episodes=1, env_id="Pendulum-v1")
    r = train(learner_bin, CFG, tmp_path / "a", *demos_arg(wrong_env), check=False)
    assert r.returncode == 1 and "recorded on Pendulum-v1" in r.stderr, r.stderr[-2000:]
    assert not (tmp_path / "a" / "actors").exists()
    r = train(learner_bin, CFG, tmp_path / "b", *demos_arg(tmp_path / "missing.npz"), check=False)
    assert r.returncode == 1 and "missing.npz" in r.stderr and "cannot open" in r.stderr, r.stderr[-2000:]
    r = train(learner_bin, CFG, tmp_path / "c", "--set", "gail.demos=[]", check=False)
    assert r.returncode == 1 and "gail.demos" in r.stderr
