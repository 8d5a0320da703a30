"""The collector in-process at K = 1 and K = 3: every transition re-simulated on Gymnasium's
SAME_STEP SyncVectorEnv from the recorded (clipped) actions, chunks that join up, final
observations in (t, k) order, decisions and log-probs recomputed from the weights, and one
EpisodeStats per episode end with its return, length and exploit share."""

import numpy as np
import pytest
from fake_learner import make_weights
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from valex import protocol as p
from valex.collector import Collector
from valex.envs import env_spec_summary, make_env, make_vector_env
from valex.policy import Behaviour, Mlp, Normalizer, kl_divergence, log_prob

FIELDS = ("obs", "actions", "behavior_logp", "selected", "kl", "rewards", "terminated", "truncated", "final_obs")


def check_decisions(r: dict, w: p.Weights):
    d, a = r["obs"].shape[-1], r["actions"].shape[-1]
    x = Normalizer(w.obs_norm)(r["obs"][:-1].reshape(-1, d))
    mu_i = Mlp(w.exploit)(x)
    if w.explore is None:
        assert not r["selected"].any() and not r["kl"].any()
        mu, log_std = mu_i, w.exploit.log_std
    else:
        mu_e = Mlp(w.explore)(x)
        kl = kl_divergence(mu_i, w.exploit.log_std, mu_e, w.explore.log_std)
        np.testing.assert_allclose(r["kl"].ravel(), kl, rtol=1e-5, atol=1e-5)
        explore = r["selected"].ravel() == 1
        np.testing.assert_array_equal(explore, r["kl"].ravel() <= np.float32(w.lambda_))
        mu = np.where(explore[:, None], mu_e, mu_i)
        log_std = np.where(explore[:, None], w.explore.log_std, w.exploit.log_std)
    np.testing.assert_allclose(
        r["behavior_logp"].ravel(), log_prob(r["actions"].reshape(-1, a), mu, log_std), rtol=1e-5, atol=1e-4
    )


@pytest.mark.parametrize(
    "env_id, k, method", [("Hopper-v5", 1, p.Method.M2), ("Pendulum-v1", 1, p.Method.M1), ("Hopper-v5", 3, p.Method.M2)]
)
def test_collected_chunks_replay_exactly_on_a_sync_vector_env(env_id, k, method):
    seed, t, chunks = 4, 50, 5  # Pendulum: 250 steps, one truncation at 200
    envs, obs0 = make_vector_env(env_id, k, seed)
    spec = env_spec_summary(envs)
    w = make_weights(
        np.random.default_rng(1), 1, spec.obs_dim, spec.act_dim, spec.act_low, spec.act_high, method=method
    )
    if w.explore is not None:  # λ at the median D over the first observation's neighbourhood: both policies act
        x = Normalizer(w.obs_norm)(obs0[:1] + np.random.default_rng(2).normal(0, 0.5, (256, spec.obs_dim)))
        w.lambda_ = float(
            np.median(kl_divergence(Mlp(w.exploit)(x), w.exploit.log_std, Mlp(w.explore)(x), w.explore.log_std))
        )
    episodes = []
    collector = Collector(envs, obs0, spec, "a", seed, episodes.append)
    rollouts = []
    for _ in range(chunks):
        r = collector.collect(Behaviour(w), t)
        rollouts.append({f: np.copy(getattr(r, f)) for f in FIELDS})
        check_decisions(rollouts[-1], w)

    ref = SyncVectorEnv([lambda: make_env(env_id) for _ in range(k)], autoreset_mode=AutoresetMode.SAME_STEP)
    obs, _ = ref.reset(seed=[seed + i for i in range(k)])
    np.testing.assert_array_equal(rollouts[0]["obs"][0], obs.astype(np.float32))
    for prev, r in zip([None] + rollouts, rollouts, strict=False):
        if prev is not None:
            np.testing.assert_array_equal(r["obs"][0], prev["obs"][t])
        finals = []
        for i in range(t):
            obs, rew, term, trunc, info = ref.step(np.clip(r["actions"][i], spec.act_low, spec.act_high))
            np.testing.assert_array_equal(r["obs"][i + 1], obs.astype(np.float32))
            np.testing.assert_array_equal(r["rewards"][i], rew.astype(np.float32))
            np.testing.assert_array_equal(r["terminated"][i], term)
            np.testing.assert_array_equal(r["truncated"][i], trunc)
            finals += [info["final_obs"][j] for j in np.flatnonzero(term | trunc)]
        np.testing.assert_array_equal(r["final_obs"], np.asarray(finals, np.float32).reshape(-1, spec.obs_dim))

    rewards, selected = (np.concatenate([r[f] for r in rollouts]).astype(np.float64) for f in ("rewards", "selected"))
    ends = np.concatenate([r["terminated"] | r["truncated"] for r in rollouts])
    expected = []  # in the collector's order: by end step, then env index
    for j in range(k):
        starts = np.r_[0, np.flatnonzero(ends[:, j])[:-1] + 1]
        for s, e in zip(starts, np.flatnonzero(ends[:, j]), strict=True):
            expected.append((e, j, rewards[s : e + 1, j].sum(), e + 1 - s, float((selected[s : e + 1, j] == 0).mean())))
    expected.sort()
    assert len(episodes) == len(expected) >= (1 if env_id == "Pendulum-v1" else 5)
    for got, (_, j, ret, length, share) in zip(episodes, expected, strict=True):
        assert (got.env_index, got.length, got.success, got.policy_version, got.eval_request) == (
            j,
            length,
            None,
            1,
            None,
        )
        assert got.episode_return == pytest.approx(ret, rel=1e-5) and got.exploit_share == pytest.approx(share)
    if method != p.Method.M1:
        assert 0 < selected.mean() < 1, "both policies act"


@pytest.mark.parametrize("k", [1, 3])  # K = 1 has a scalar path of its own
@pytest.mark.parametrize("segment", [3, 0])
def test_held_choices_run_from_episode_start_and_survive_weights_updates(segment, k):
    """Weights.segment = N: a choice made at an episode's step 0, N, 2N... by D ≤ λ holds for N
    steps (0: the whole episode), across chunk boundaries and a new Behaviour; the log-prob is
    the held policy's; every episode end starts a fresh choice."""
    seed, t = 5, 23  # Hopper ends episodes at uneven times, and 23 is no multiple of 3
    envs, obs0 = make_vector_env("Hopper-v5", k, seed)
    spec = env_spec_summary(envs)
    w = make_weights(np.random.default_rng(1), 1, spec.obs_dim, spec.act_dim, spec.act_low, spec.act_high)
    # λ at the median D of the first observations: one env starts exploiting, one exploring.
    x = Normalizer(w.obs_norm)(obs0)
    w.lambda_ = float(
        np.median(kl_divergence(Mlp(w.exploit)(x), w.exploit.log_std, Mlp(w.explore)(x), w.explore.log_std))
    )
    w.segment = segment
    collector = Collector(envs, obs0, spec, "a", seed, lambda _: None)
    chunks = []
    for v in range(1, 7):
        w.version = v  # a new Behaviour per chunk, as after every update
        r = collector.collect(Behaviour(w), t)
        chunks.append({f: np.copy(getattr(r, f)) for f in FIELDS})
    sel, kl = (np.concatenate([c[f] for c in chunks]) for f in ("selected", "kl"))
    ends = np.concatenate([c["terminated"] | c["truncated"] for c in chunks])
    assert ends.any(), "the test needs episode ends"
    lam, fresh_choices = np.float32(w.lambda_), 0
    for j in range(k):
        step_in_episode = 0
        for i in range(len(sel)):
            if step_in_episode == 0 or (segment and step_in_episode % segment == 0):
                choice, fresh_choices = int(kl[i, j] <= lam), fresh_choices + 1
            assert sel[i, j] == choice, (j, i, step_in_episode)
            step_in_episode = 0 if ends[i, j] else step_in_episode + 1
    assert 0 < sel.mean() < 1 and fresh_choices < sel.size
    # Held steps' D is still their own, and the log-prob is the acting policy's.
    for c in chunks:
        d = spec.obs_dim
        xs = Normalizer(w.obs_norm)(c["obs"][:-1].reshape(-1, d))
        mu_i, mu_e = Mlp(w.exploit)(xs), Mlp(w.explore)(xs)
        np.testing.assert_allclose(
            c["kl"].ravel(), kl_divergence(mu_i, w.exploit.log_std, mu_e, w.explore.log_std), rtol=1e-5, atol=1e-5
        )
        explore = c["selected"].ravel() == 1
        mu = np.where(explore[:, None], mu_e, mu_i)
        log_std = np.where(explore[:, None], w.explore.log_std, w.exploit.log_std)
        np.testing.assert_allclose(
            c["behavior_logp"].ravel(),
            log_prob(c["actions"].reshape(-1, spec.act_dim), mu, log_std),
            rtol=1e-5,
            atol=1e-4,
        )
