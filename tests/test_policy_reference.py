"""Independent numpy (float64, exact tanh) reference for the policy numbers an actor needs:
MLP forward y = act(x Wᵀ + b), diagonal-Gaussian log-prob and entropy, and the Policy Selector's
closed-form KL(πi‖πe) (docs/design.md §2, paper Eq. 2). The case file is written by the Rust test
`golden::tests::golden_policy_case_is_current` (learner/src/method/golden.rs). Tolerance 1e-5
(|got − want| ≤ 1e-5·(1 + |want|)): the Rust side is float32 with a rational tanh (error < 1e-6).
"""

import json
import math
import pathlib

import numpy as np

CASE = pathlib.Path(__file__).parent / "golden" / "numerics" / "policy_case.json"
ACT = {"tanh": np.tanh, "relu": lambda z: np.maximum(z, 0.0), "identity": lambda z: z}


def forward(layers, x):
    for layer in layers:
        w = np.asarray(layer["weight"], np.float64).reshape(layer["out_dim"], layer["in_dim"])
        x = ACT[layer["activation"]](x @ w.T + np.asarray(layer["bias"], np.float64))
    return x


def log_prob(a, mu, log_std):
    return np.sum(-0.5 * ((a - mu) / np.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def entropy(log_std):
    return np.sum(0.5 + 0.5 * math.log(2 * math.pi) + log_std)


def kl(mu_p, ls_p, mu_q, ls_q):
    var_p, var_q = np.exp(2 * ls_p), np.exp(2 * ls_q)
    return np.sum(ls_q - ls_p + (var_p + (mu_p - mu_q) ** 2) / (2 * var_q) - 0.5, axis=-1)


def close(got, want, name):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    err = np.abs(got - want)
    assert np.all(err <= 1e-5 * (1 + np.abs(want))), f"{name}: max err {err.max():.3e}"


def load():
    c = json.loads(CASE.read_text())
    n, od, ad = c["n"], c["obs_dim"], c["act_dim"]
    obs = np.asarray(c["obs"], np.float64).reshape(n, od)
    act = np.asarray(c["actions"], np.float64).reshape(n, ad)
    return c, obs, act


def test_case_covers_tanh_saturation():
    c, obs, _ = load()
    assert np.abs(obs).max() > 5.0
    assert np.any(np.abs(np.asarray(c["expected"]["kl_i_e"])) > 0.1), "non-trivial KL"


def test_policy_and_value_forward():
    c, obs, _ = load()
    e = c["expected"]
    close(forward(c["pi"]["policy"], obs).ravel(), e["mu_i"], "mu_i")
    close(forward(c["pe"]["policy"], obs).ravel(), e["mu_e"], "mu_e")
    close(forward(c["pi"]["value"], obs).ravel(), e["values_i"], "values_i")


def test_gaussian_and_selector_kl():
    c, obs, act = load()
    e = c["expected"]
    mu_i, mu_e = forward(c["pi"]["policy"], obs), forward(c["pe"]["policy"], obs)
    ls_i, ls_e = np.asarray(c["pi"]["log_std"]), np.asarray(c["pe"]["log_std"])
    close(log_prob(act, mu_i, ls_i), e["logp_i"], "logp_i")
    close(log_prob(act, mu_e, ls_e), e["logp_e"], "logp_e")
    close(entropy(ls_i), e["entropy_i"], "entropy_i")
    close(entropy(ls_e), e["entropy_e"], "entropy_e")
    close(kl(mu_i, ls_i, mu_e, ls_e), e["kl_i_e"], "kl_i_e")
