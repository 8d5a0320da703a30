"""The actor's numpy policy maths against float64 references written from the formulas."""

import math

import numpy as np
import pytest
from fake_learner import make_weights, random_policy

from valex import protocol as p
from valex.policy import Behaviour, Mlp, Normalizer, kl_divergence, log_prob


def ref_forward(params: p.PolicyParams, x):
    """Row by row, neuron by neuron, float64."""
    out = []
    for row in np.asarray(x, np.float64):
        h = row
        for d in params.layers:
            y = np.array([sum(d.weight[o, i] * h[i] for i in range(d.in_dim)) + d.bias[o] for o in range(d.out_dim)])
            h = {p.Activation.IDENTITY: y, p.Activation.TANH: np.tanh(y), p.Activation.RELU: np.maximum(y, 0)}[
                d.activation
            ]
        out.append(h)
    return np.array(out)


def ref_logp(a, mu, log_std):
    """Sum of log N(a_j; μ_j, σ_j) from the univariate density."""
    sigma = np.exp(np.asarray(log_std, np.float64))
    dens = np.exp(-0.5 * ((a - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    return np.log(dens).sum(-1)


def ref_norm(w, obs):
    n = w.obs_norm
    return np.clip((obs - n.mean.astype(np.float64)) / np.sqrt(n.var.astype(np.float64) + n.eps), -n.clip, n.clip)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def test_mlp_matches_reference_forward(rng):
    params = random_policy(rng, 5, 3, hidden=7)
    x = rng.normal(0, 2, (6, 5)).astype(np.float32)
    y = Mlp(params)(x)
    assert y.dtype == np.float32 and y.shape == (6, 3)
    np.testing.assert_allclose(y, ref_forward(params, x), rtol=1e-5, atol=1e-5)


def test_normaliser_subtracts_divides_and_clips(rng):
    w = make_weights(rng, 1, 4, 2, [-1, -1], [1, 1])
    obs = rng.normal(0, 30, (50, 4)).astype(np.float32)
    x = Normalizer(w.obs_norm)(obs)
    np.testing.assert_allclose(x, ref_norm(w, obs), rtol=1e-6, atol=1e-6)
    assert x.max() == pytest.approx(10.0) and x.min() == pytest.approx(-10.0)


def test_log_prob_matches_the_density(rng):
    mu = rng.normal(0, 1, (20, 3))
    log_std = rng.normal(-0.3, 0.5, 3)
    a = mu + rng.normal(0, 2, (20, 3))
    np.testing.assert_allclose(log_prob(a, mu, log_std), ref_logp(a, mu, log_std), rtol=1e-5, atol=1e-5)
    per_row = np.tile(log_std, (20, 1))  # one σ per row, as when two policies are mixed
    np.testing.assert_allclose(log_prob(a, mu, per_row), ref_logp(a, mu, per_row), rtol=1e-5, atol=1e-5)


def test_kl_matches_a_monte_carlo_estimate(rng):
    mu_p, ls_p = np.array([0.3, -1.0]), np.array([-0.2, 0.4])
    mu_q, ls_q = np.array([-0.5, 0.2]), np.array([0.1, -0.3])
    n = 400_000
    x = mu_p + np.exp(ls_p) * rng.standard_normal((n, 2))
    samples = ref_logp(x, mu_p, ls_p) - ref_logp(x, mu_q, ls_q)
    kl = float(kl_divergence(mu_p, ls_p, mu_q, ls_q))
    assert abs(kl - samples.mean()) < 4 * samples.std() / math.sqrt(n), (kl, samples.mean())
    assert float(kl_divergence(mu_p, ls_p, mu_p, ls_p)) == pytest.approx(0.0, abs=1e-6)


def selector_case(rng, lam=None):
    w = make_weights(rng, 3, 4, 2, [-1, -1], [1, 1])
    obs = rng.normal(0, 1.5, (400, 4)).astype(np.float32)
    x = ref_norm(w, obs)
    mu_i, mu_e = ref_forward(w.exploit, x), ref_forward(w.explore, x)
    d = kl_divergence(mu_i, w.exploit.log_std, mu_e, w.explore.log_std).astype(np.float64)
    w.lambda_ = float(np.median(d)) if lam is None else lam
    return w, obs, mu_i, mu_e, d


def test_selector_explores_when_kl_at_most_lambda_and_logp_is_the_selected_policys(rng):
    w, obs, mu_i, mu_e, d = selector_case(rng)
    a, logp, sel, kl = Behaviour(w).act(obs, np.random.default_rng(0))
    assert a.dtype == logp.dtype == kl.dtype == np.float32 and sel.dtype == np.uint8
    assert a.shape == (400, 2) and logp.shape == sel.shape == kl.shape == (400,)
    np.testing.assert_allclose(kl, d, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(sel, (kl <= np.float32(w.lambda_)).astype(np.uint8))
    assert 100 < sel.sum() < 300  # both policies act (λ is the median)
    explore = sel == 1
    mu = np.where(explore[:, None], mu_e, mu_i)
    log_std = np.where(explore[:, None], w.explore.log_std, w.exploit.log_std)
    np.testing.assert_allclose(logp, ref_logp(a.astype(np.float64), mu, log_std), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("lam, expect", [(-1.0, 0), (1e9, 1)])
def test_selector_extremes(rng, lam, expect):
    w, obs, *_ = selector_case(rng, lam)
    _, _, sel, _ = Behaviour(w).act(obs, np.random.default_rng(0))
    assert (sel == expect).all()


@pytest.mark.parametrize("lam, policy", [(-1.0, "exploit"), (1e9, "explore")])
def test_actions_are_distributed_as_the_selected_gaussian(rng, lam, policy):
    w, obs, mu_i, mu_e, _ = selector_case(rng, lam)
    n = 50_000
    a, *_ = Behaviour(w).act(np.repeat(obs[:1], n, 0), np.random.default_rng(1))
    params, mu = (w.exploit, mu_i[0]) if policy == "exploit" else (w.explore, mu_e[0])
    z = (a - mu) / np.exp(params.log_std)
    np.testing.assert_allclose(z.mean(0), 0, atol=4 / math.sqrt(n))
    np.testing.assert_allclose(z.std(0), 1, atol=0.02)


def test_m1_uses_the_exploitation_policy_only(rng):
    w = make_weights(rng, 2, 4, 2, [-1, -1], [1, 1], method=p.Method.M1)
    obs = rng.normal(0, 1, (30, 4)).astype(np.float32)
    beh = Behaviour(w)
    a, logp, sel, kl = beh.act(obs, np.random.default_rng(0))
    mu = ref_forward(w.exploit, ref_norm(w, obs))
    assert not sel.any() and not kl.any()
    np.testing.assert_allclose(logp, ref_logp(a.astype(np.float64), mu, w.exploit.log_std), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(beh.mean_action(obs), mu, rtol=1e-5, atol=1e-5)


def test_selector_methods_need_an_exploration_policy(rng):
    w = make_weights(rng, 2, 4, 2, [-1, -1], [1, 1])
    w.explore = None
    with pytest.raises(ValueError, match="needs an exploration policy"):
        Behaviour(w)


def test_golden_weights_build_a_behaviour(golden_dir):
    w = p.decode((golden_dir / "rust" / "weights_m2.bin").read_bytes(), p.Weights)
    a, logp, sel, kl = Behaviour(w).act(np.zeros((3, w.obs_dim), np.float32), np.random.default_rng(0))
    assert a.shape == (3, w.act_dim) and np.isfinite(logp).all() and np.isfinite(kl).all()
