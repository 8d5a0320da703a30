"""The Behaviour's fused hot path (πi and πe in one stacked forward, noise and selector KL inside the
matmuls) against two separate reference-form forwards and the float64 formulas: same μ, KL,
selection, actions and log-probs, at K = 1 and K = 8, on both sides of λ."""

import copy
import json

import numpy as np
import pytest
from conftest import GOLDEN
from fake_learner import make_weights
from test_policy import ref_logp, ref_norm

from valex import protocol as p
from valex.policy import Behaviour, Mlp, Normalizer, kl_divergence
from valex.protocol import golden

D, A = 11, 3
ACT = {p.Activation.TANH: np.tanh, p.Activation.RELU: lambda y: np.maximum(y, 0), p.Activation.IDENTITY: lambda y: y}


def ref_forward(params, x):
    """float64, ``act(x Wᵀ + b)`` per layer (test_policy's neuron-by-neuron form is too slow here)."""
    for d in params.layers:
        x = ACT[d.activation](x @ np.asarray(d.weight, np.float64).T + d.bias)
    return x


def m2_weights(seed, hidden=(64, 64), hidden_e=None, out_act=p.Activation.IDENTITY):
    """Random πi and πe (πe wider-spread σ), tanh hidden layers."""
    rng = np.random.default_rng(seed)
    w = make_weights(rng, 1, D, A, -np.ones(A), np.ones(A))

    def policy(sizes, log_std):
        dims = [D, *sizes, A]
        acts = [p.Activation.TANH] * len(sizes) + [out_act]
        return p.PolicyParams(
            [
                p.Dense(
                    i,
                    o,
                    act,
                    rng.normal(0, 1 / np.sqrt(i), (o, i)).astype(np.float32),
                    rng.normal(0, 0.1, o).astype(np.float32),
                )
                for i, o, act in zip(dims, dims[1:], acts, strict=False)
            ],
            (log_std + rng.normal(0, 0.2, A)).astype(np.float32),
        )

    w.exploit, w.explore = policy(hidden, -0.5), policy(hidden if hidden_e is None else hidden_e, 0.0)
    return w


def reference(w, obs):
    """μi, μe and D from the float64 formulas, and from two separate float32 reference forwards."""
    x64 = ref_norm(w, obs)
    mu_i, mu_e = ref_forward(w.exploit, x64), ref_forward(w.explore, x64)
    x32 = Normalizer(w.obs_norm)(obs)
    mu_i32, mu_e32 = Mlp(w.exploit)(x32), Mlp(w.explore)(x32)
    np.testing.assert_allclose(mu_i32, mu_i, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mu_e32, mu_e, rtol=1e-5, atol=1e-5)
    return mu_i, mu_e, kl_divergence(mu_i32, w.exploit.log_std, mu_e32, w.explore.log_std).astype(np.float64)


def run(w, obs, k, seed=0):
    """As the collector does: noise for all steps at once, :meth:`decide` K rows at a time into
    preallocated rows, then :meth:`finish` on everything. Returns the four outputs and the noise."""
    beh, n = Behaviour(w), len(obs)
    z = np.random.default_rng(seed).standard_normal((n // k, k, A), dtype=np.float32)
    # Stale values where nothing may be left: decide (M2) or finish (M1) overwrites all of them.
    a, logp, sel, kl = (
        np.full((n // k, k, A), np.nan, np.float32),
        np.full((n // k, k), np.nan, np.float32),
        np.full((n // k, k), 7, np.uint8),
        np.full((n // k, k), np.nan, np.float32),
    )
    for i in range(n // k):
        beh.decide(obs[i * k : (i + 1) * k], z[i], (a[i], sel[i], kl[i]))
    beh.finish(z, sel, kl, logp)
    return a.reshape(n, A), logp.ravel(), sel.ravel(), kl.ravel(), z.reshape(n, A)


def check_against_reference(w, obs, k):
    mu_i, mu_e, d = reference(w, obs)
    a, logp, sel, kl, z = (x.astype(np.float64) for x in run(w, obs, k))
    np.testing.assert_allclose(kl, d, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(sel, kl <= np.float32(w.lambda_))
    explore = sel[:, None] == 1
    mu = np.where(explore, mu_e, mu_i)
    log_std = np.where(explore, w.explore.log_std, w.exploit.log_std).astype(np.float64)
    np.testing.assert_allclose(a - np.exp(log_std) * z, mu, rtol=1e-5, atol=1e-5)  # the selected policy's μ
    np.testing.assert_allclose(logp, ref_logp(a, mu, log_std), rtol=1e-5, atol=1e-5)
    return sel


@pytest.fixture
def obs():
    return np.random.default_rng(5).normal(0, 1.5, (64, D)).astype(np.float32)


@pytest.mark.parametrize("k", [1, 8])
@pytest.mark.parametrize("side", ["exploit", "explore", "mixed"])
def test_stacked_forward_matches_two_reference_forwards(obs, k, side):
    w = m2_weights(1)
    d = reference(w, obs)[2]
    w.lambda_ = {"exploit": 0.0, "explore": 1e9, "mixed": float(np.median(d))}[side]
    beh = Behaviour(w)
    assert len(beh._nets) == 1 and beh._nets[0].lead == (2,), "same shapes: one stacked network"
    sel = check_against_reference(w, obs, k)
    share = sel.mean()
    assert share == {"exploit": 0.0, "explore": 1.0}.get(side, share) and (side != "mixed" or 0.2 < share < 0.8)


@pytest.mark.parametrize("k", [1, 8])
def test_policies_of_different_shapes_fall_back_to_two_forwards(obs, k):
    w = m2_weights(2, hidden=(64, 64), hidden_e=(32,))
    w.lambda_ = float(np.median(reference(w, obs)[2]))
    assert len(Behaviour(w)._nets) == 2
    check_against_reference(w, obs, k)


@pytest.mark.parametrize(
    "hidden, out_act", [((7,), p.Activation.TANH), ((), p.Activation.IDENTITY), ((5, 9), p.Activation.RELU)]
)
def test_output_activations_and_linear_policies(obs, hidden, out_act):
    """A non-identity output layer gets the noise/KL head as an extra layer; a linear policy carries
    the noise in its input."""
    w = m2_weights(3, hidden=hidden, out_act=out_act)
    w.lambda_ = float(np.median(reference(w, obs)[2]))
    for k in (1, 8):
        check_against_reference(w, obs, k)


def test_relu_hidden_layers(obs):
    rng = np.random.default_rng(4)
    w = make_weights(rng, 1, D, A, -np.ones(A), np.ones(A))  # tanh then relu hidden layers (fake_learner)
    w.lambda_ = float(np.median(reference(w, obs)[2]))
    for k in (1, 8):
        check_against_reference(w, obs, k)


@pytest.mark.parametrize("hidden", [(64, 64), (7,), (13, 5)])
@pytest.mark.parametrize("k", [1, 8])
def test_identical_policies_give_d_zero_and_always_explore(obs, hidden, k):
    w = m2_weights(6, hidden=hidden)
    w.explore = copy.deepcopy(w.exploit)
    w.lambda_ = 0.0
    a, logp, sel, kl, z = run(w, obs, k)
    assert (kl == 0).all() and (sel == 1).all()


def test_act_is_decide_then_finish(obs):
    w = m2_weights(8)
    w.lambda_ = float(np.median(reference(w, obs)[2]))
    got = Behaviour(w).act(obs[:8], np.random.default_rng(3))
    want = run(w, obs[:8], 8, seed=3)[:4]
    for x, y in zip(got, want, strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_m1_writes_zeros_for_selection_and_matches_the_reference(obs):
    w = make_weights(np.random.default_rng(7), 1, D, A, -np.ones(A), np.ones(A), method=p.Method.M1)
    mu = ref_forward(w.exploit, ref_norm(w, obs))
    for k in (1, 8):
        a, logp, sel, kl, z = run(w, obs, k)
        assert not sel.any() and not kl.any()
        a64 = a.astype(np.float64)
        np.testing.assert_allclose(a64 - np.exp(w.exploit.log_std.astype(np.float64)) * z, mu, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(logp, ref_logp(a64, mu, w.exploit.log_std), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(Behaviour(w).mean_action(obs[:k]), mu[:k], rtol=1e-5, atol=1e-5)


def test_behaviour_reproduces_the_learners_golden_case():
    """The learner's μi and KL for its own weights, through the fused path (actor_policy_case.json)."""
    c = json.loads((GOLDEN / "numerics" / "actor_policy_case.json").read_text())
    n, d, a = c["n"], c["obs_dim"], c["act_dim"]
    nrm = c["obs_norm"]
    norm = p.ObsNorm(np.asarray(nrm["mean"], np.float32), np.asarray(nrm["var"], np.float32), nrm["eps"], nrm["clip"])
    w = p.Weights(
        1,
        p.Method.M2,
        0.0,
        1,
        d,
        a,
        -np.ones(a, np.float32),
        np.ones(a, np.float32),
        norm,
        p.RolloutPlan(16, True),
        golden._policy_from(c["exploit"]),
        golden._policy_from(c["explore"]),
    )
    obs = np.asarray(c["obs_raw"], np.float32).reshape(n, d)
    exp = c["expected"]
    beh = Behaviour(w)
    np.testing.assert_allclose(beh.mean_action(obs), np.reshape(exp["mean_i"], (n, a)), rtol=1e-5, atol=1e-5)
    for k in (1, 8):
        kl = run(w, obs, k)[3]
        np.testing.assert_allclose(kl, exp["kl"], rtol=1e-5, atol=1e-5)
