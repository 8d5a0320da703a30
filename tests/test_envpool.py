"""The envpool env backend (issue 20): its spaces and one-step dynamics against Gymnasium's for the
three ids, the collector's contract on an EnvPool batch (same-step autoreset, final observations,
episode statistics, chunks that join up) replayed on EnvPool's own NEXT_STEP autoreset, seeding,
and clear errors for what it lacks."""

import json
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from conftest import ROOT
from fake_learner import make_weights
from test_collector import FIELDS, check_decisions

from valex import protocol as p
from valex.collector import Collector
from valex.envs import ENVPOOL_IDS, EnvPoolVectorEnv, env_spec_summary, import_envpool, make_vector_env
from valex.policy import Behaviour

sys.path.insert(0, str(ROOT / "bench" / "repro"))
sys.path.insert(0, str(ROOT / "bench"))
from envpool_equivalence import step_agreement  # noqa: E402

envpool = import_envpool()  # a missing extra fails the module, never skips it


@pytest.mark.parametrize("env_id", ENVPOOL_IDS)
def test_spaces_agree_with_gymnasium(env_id):
    pool, _ = make_vector_env(env_id, 2, 0, "envpool")
    ref = gym.make(env_id)
    for ours, theirs in (
        (pool.single_observation_space, ref.observation_space),
        (pool.single_action_space, ref.action_space),
    ):
        assert isinstance(ours, gym.spaces.Box) and ours.shape == theirs.shape
        np.testing.assert_array_equal(ours.low, theirs.low)
        np.testing.assert_array_equal(ours.high, theirs.high)
    assert pool.single_observation_space.dtype == ref.observation_space.dtype == np.float64
    # The one difference: EnvPool's action Box is float64, Gymnasium's float32 (same bounds).
    assert (pool.single_action_space.dtype, ref.action_space.dtype) == (np.float64, np.float32)
    ours, theirs = env_spec_summary(pool), env_spec_summary(make_vector_env(env_id, 1, 0)[0])
    assert (ours.obs_dim, ours.act_dim) == (theirs.obs_dim, theirs.act_dim)
    np.testing.assert_array_equal(ours.act_low, theirs.act_low)  # so a learner takes either's Hello
    np.testing.assert_array_equal(ours.act_high, theirs.act_high)
    assert pool.pool.spec.config.max_episode_steps == ref.spec.max_episode_steps == 1000


@pytest.mark.parametrize("env_id", ENVPOOL_IDS)
def test_one_step_from_the_same_state_agrees_with_gymnasium(env_id):
    a = step_agreement(env_id, 300, seed=2)
    assert a["compared"] >= 50, a  # Walker2d's observation clips qvel often under random actions
    assert a["compared"] + a["skipped_clipped_velocity"] == 300
    assert a["termination_agreement"] == 1.0, a
    assert a["max_abs_reward_diff"] < 1e-5 and a["max_abs_obs_diff"] < 1e-5, a  # float32 rewards: ≈1e-7
    if env_id != "HalfCheetah-v5":  # HalfCheetah never terminates
        assert a["episodes"] >= 3


def raw_pool(env_id, seed):
    """One env of EnvPool in its own (NEXT_STEP) autoreset mode."""
    return envpool.make_gymnasium(env_id, num_envs=1, seed=[seed], num_threads=1)


@pytest.mark.parametrize(
    "env_id, k, method", [("Hopper-v5", 1, p.Method.M1), ("Hopper-v5", 3, p.Method.M2), ("Walker2d-v5", 2, p.Method.M1)]
)
def test_collected_chunks_replay_on_envpools_next_step_autoreset(env_id, k, method):
    """Every transition of the collector on the envpool backend, replayed env by env on a fresh
    one-env EnvPool seeded alike: EnvPool's step after a done is its reset step (action ignored,
    reward 0); it must give exactly the observation the collector already has at obs[t+1], and be
    neither a row of the chunk nor a step of an episode."""
    seed, t, chunks = 4, 50, 5
    envs, obs0 = make_vector_env(env_id, k, seed, "envpool")
    assert isinstance(envs, EnvPoolVectorEnv)
    spec = env_spec_summary(envs)
    w = make_weights(
        np.random.default_rng(1), 1, spec.obs_dim, spec.act_dim, spec.act_low, spec.act_high, method=method
    )
    episodes = []
    collector = Collector(envs, obs0, spec, "a", seed, episodes.append)
    rollouts = []
    for _ in range(chunks):
        r = collector.collect(Behaviour(w), t)
        assert (r.t, r.k) == (t, k) and r.obs.shape == (t + 1, k, spec.obs_dim) and r.rewards.shape == (t, k)
        rollouts.append({f: np.copy(getattr(r, f)) for f in FIELDS})
        check_decisions(rollouts[-1], w)
    for prev, r in zip(rollouts, rollouts[1:], strict=False):
        np.testing.assert_array_equal(r["obs"][0], prev["obs"][t])  # chunks join up

    finals_by_env = {j: [] for j in range(k)}
    reset_steps = 0
    for j in range(k):
        ref = raw_pool(env_id, seed + j)
        obs, _ = ref.reset()
        np.testing.assert_array_equal(rollouts[0]["obs"][0, j], obs[0].astype(np.float32))
        for r in rollouts:
            for i in range(t):
                a = np.clip(r["actions"][i, j], spec.act_low, spec.act_high)[None]
                obs, rew, term, trunc, info = ref.step(a)
                assert info["elapsed_step"][0] >= 1
                assert (r["terminated"][i, j], r["truncated"][i, j]) == (term[0], trunc[0])
                np.testing.assert_array_equal(r["rewards"][i, j], rew[0].astype(np.float32))
                if term[0] or trunc[0]:
                    finals_by_env[j].append(obs[0].astype(np.float32))
                    obs, rew, term, trunc, info = ref.step(np.zeros_like(a))  # EnvPool's reset step
                    assert info["elapsed_step"][0] == 0 and rew[0] == 0 and not (term[0] or trunc[0])
                    reset_steps += 1
                np.testing.assert_array_equal(r["obs"][i + 1, j], obs[0].astype(np.float32))
        ref.close()
    assert reset_steps >= 3  # random-ish Hopper/Walker policies fall within a few dozen steps

    # final_obs in (t, k) order across the chunks
    ends = np.concatenate([r["terminated"] | r["truncated"] for r in rollouts])
    order = sorted((i, j) for i, j in zip(*np.nonzero(ends), strict=True))
    seen = {j: 0 for j in range(k)}
    want = []
    for _, j in order:
        want.append(finals_by_env[j][seen[j]])
        seen[j] += 1
    got = np.concatenate([r["final_obs"] for r in rollouts])
    np.testing.assert_array_equal(got, np.asarray(want).reshape(-1, spec.obs_dim))

    rewards = np.concatenate([r["rewards"] for r in rollouts]).astype(np.float64)
    expected = []
    for j in range(k):
        starts = np.r_[0, np.flatnonzero(ends[:, j])[:-1] + 1]
        for s, e in zip(starts, np.flatnonzero(ends[:, j]), strict=True):
            expected.append((e, j, rewards[s : e + 1, j].sum(), e + 1 - s))
    expected.sort()
    assert len(episodes) == len(expected) == reset_steps
    for got_ep, (_, j, ret, length) in zip(episodes, expected, strict=True):
        assert (got_ep.env_index, got_ep.length, got_ep.success, got_ep.policy_version) == (j, length, None, 1)
        assert got_ep.episode_return == pytest.approx(ret, rel=1e-5)


def run_steps(envs, steps=150):
    space = envs.single_action_space
    acts = np.random.default_rng(0).uniform(space.low, space.high, (steps, envs.num_envs, *space.shape))
    out = []
    for a in acts.astype(np.float32):
        obs, rew, term, trunc, info = envs.step(a)
        out.append((obs.copy(), rew.copy(), term.copy(), trunc.copy()))
    return out


def test_same_seed_gives_the_same_trajectory_and_another_seed_another():
    a = make_vector_env("Hopper-v5", 2, 11, "envpool")
    b = make_vector_env("Hopper-v5", 2, 11, "envpool")
    c = make_vector_env("Hopper-v5", 2, 12, "envpool")
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    np.testing.assert_array_equal(a[1][1], c[1][0])  # env i is seeded with seed + i
    start = b[1].copy()  # the envs reuse their arrays
    ta, tb, tc = (run_steps(x[0]) for x in (a, b, c))
    for x, y in zip(ta, tb, strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)
    assert any(sum(s[2]) for s in ta), "no episode ended: the autoreset path went untested"
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(ta, tc, strict=True))
    # Reset with the seeds anew replays the first episode from the start.
    first = a[0].reset(seed=[11, 12])[0].copy()
    np.testing.assert_array_equal(first, start)
    for x, y in zip(run_steps(a[0], 40), ta[:40], strict=True):
        np.testing.assert_array_equal(x[0], y[0])


def test_an_id_envpool_lacks_is_a_clear_error():
    with pytest.raises(
        ValueError,
        match=r"envpool backend has no 'Pendulum-v1': it steps Hopper-v5, "
        r"HalfCheetah-v5, Walker2d-v5 only",
    ):
        make_vector_env("Pendulum-v1", 1, 0, "envpool")
    with pytest.raises(ValueError, match="unknown env backend 'brax'"):
        make_vector_env("Hopper-v5", 1, 0, "brax")
    r = subprocess.run(
        [sys.executable, "-m", "valex.actor", "--env", "Ant-v5", "--backend", "envpool", "--timeout", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "envpool backend has no 'Ant-v5'" in r.stderr, r.stderr


def test_the_learner_refuses_an_id_envpool_lacks_before_starting_actors(learner_bin, tmp_path):
    r = subprocess.run(
        [
            str(learner_bin),
            "train",
            "--config",
            str(ROOT / "tests/configs/pendulum-short.toml"),
            "--env-backend",
            "envpool",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 1, r.stderr
    assert 'env.backend = "envpool" has no "Pendulum-v1": it steps Hopper-v5, HalfCheetah-v5, Walker2d-v5' in r.stderr
    assert not (tmp_path / "run").exists()
    r = subprocess.run(
        [
            str(learner_bin),
            "train",
            "--config",
            str(ROOT / "tests/configs/pendulum-short.toml"),
            "--set",
            "env.backend=brax",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 1 and "unknown variant `brax`" in r.stderr and "envpool" in r.stderr, r.stderr


def test_rust_and_python_accept_the_same_envpool_ids():
    text = (ROOT / "learner/src/config.rs").read_text()
    rust = re.search(r"pub const ENVPOOL_IDS: &\[&str\] = &\[([^\]]*)\]", text).group(1)
    assert tuple(re.findall(r'"([^"]+)"', rust)) == ENVPOOL_IDS
    assert set(ENVPOOL_IDS) <= set(envpool.list_all_envs())


def test_m1_trains_on_the_envpool_backend_reproducibly(learner_bin, tmp_path):
    """A few M1 iterations on Hopper-v5 with two local actors of 4 envs each on the envpool
    backend, twice with one seed: sync mode makes the two runs' metrics and evaluations equal."""
    from test_train_e2e import CONFIGS, metrics, train, untimed

    args = ("--env-backend", "envpool", "--total-steps", "8192", "--envs-per-actor", "4")
    runs = {}
    for name in ("a", "b"):
        r = train(learner_bin, CONFIGS / "hopper-e2e.toml", tmp_path / name, *args, timeout=300)
        assert "trained 8192 steps in 4 iterations" in r.stdout, r.stdout
        runs[name] = untimed(metrics(tmp_path / name))
        for i in range(2):
            log = (tmp_path / name / "actors" / f"actor-{i}.log").read_text()
            assert "Hopper-v5 x4 (envpool)" in log, log[-2000:]
    assert (tmp_path / "a" / "config.toml").read_text().count('backend = "envpool"') == 1
    rows = runs["a"]
    assert [x["iteration"] for x in rows] == [1, 2, 3, 4] and rows[-1]["global_step"] == 8192
    assert rows[-1]["charts/episodes"] > 0  # Hopper falls within dozens of steps untrained
    assert runs["a"] == runs["b"]
    ev = [json.loads((tmp_path / n / "eval.json").read_text()) for n in ("a", "b")]
    assert ev[0]["episodes"] == 5 and ev[0]["returns"] == ev[1]["returns"]
