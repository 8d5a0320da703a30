"""The actor's numpy inference (valex.policy) against the learner's own numbers: the same wire
weights, normaliser, observations and actions give the same normalised observations, means,
log-probs and selector KL (1e-5), and the Policy Selector makes the same choices. Case written by
learner/src/wire.rs's tests."""

import json

import numpy as np
from conftest import GOLDEN

from valex import policy
from valex import protocol as p
from valex.protocol import golden

CASE = json.loads((GOLDEN / "numerics" / "actor_policy_case.json").read_text())


def f32(x, *shape):
    return np.asarray(x, np.float32).reshape(*shape)


def test_actor_numpy_inference_matches_the_learner():
    n, d, a = CASE["n"], CASE["obs_dim"], CASE["act_dim"]
    exp = CASE["expected"]
    pi = policy.Gaussian(golden._policy_from(CASE["exploit"]))
    pe = policy.Gaussian(golden._policy_from(CASE["explore"]))
    nrm = CASE["obs_norm"]
    norm = policy.Normalizer(golden.m.ObsNorm(f32(nrm["mean"], d), f32(nrm["var"], d), nrm["eps"], nrm["clip"]))
    obs = norm(f32(CASE["obs_raw"], n, d))
    np.testing.assert_allclose(obs, f32(exp["obs"], n, d), rtol=1e-5, atol=1e-5)
    assert np.abs(obs).max() == nrm["clip"]  # the case exercises the clip
    mu_i, mu_e = pi.mean(obs), pe.mean(obs)
    np.testing.assert_allclose(mu_i, f32(exp["mean_i"], n, a), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mu_e, f32(exp["mean_e"], n, a), rtol=1e-5, atol=1e-5)
    acts = f32(CASE["actions"], n, a)
    ls_i, ls_e = f32(CASE["exploit"]["log_std"], a), f32(CASE["explore"]["log_std"], a)
    np.testing.assert_allclose(policy.log_prob(acts, mu_i, ls_i), exp["logp_i"], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(policy.log_prob(acts, mu_e, ls_e), exp["logp_e"], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(policy.kl_divergence(mu_i, ls_i, mu_e, ls_e), exp["kl"], rtol=1e-5, atol=1e-5)


def test_actor_selector_makes_the_learners_choices():
    n, d, a = CASE["n"], CASE["obs_dim"], CASE["act_dim"]
    nrm = CASE["obs_norm"]
    w = p.Weights(
        1,
        p.Method.M2,
        CASE["lambda"],
        1,
        d,
        a,
        np.full(a, -1, np.float32),
        np.ones(a, np.float32),
        p.ObsNorm(f32(nrm["mean"], d), f32(nrm["var"], d), nrm["eps"], nrm["clip"]),
        p.RolloutPlan(8, True),
        golden._policy_from(CASE["exploit"]),
        golden._policy_from(CASE["explore"]),
    )
    _, _, sel, kl = policy.Behaviour(w).act(f32(CASE["obs_raw"], n, d), np.random.default_rng(0))
    want = np.asarray(CASE["expected"]["selected"], np.uint8)
    assert 0 < want.sum() < n, "the case has both choices"
    np.testing.assert_array_equal(sel, want)
    np.testing.assert_allclose(kl, CASE["expected"]["kl"], rtol=1e-5, atol=1e-5)
