"""Independent numpy (float64) reference for valex's PPO loss and gradients.

Written from the equations (docs/design.md §2 and the doc comment of learner/src/method/ppo.rs), not from the
Rust code: MLP y = act(x Wᵀ + b) with exact tanh, diagonal Gaussian log-prob, clipped surrogate
with dual-clip, clipped value loss, entropy bonus; gradients by hand-written backpropagation,
which is itself cross-checked here against float64 central differences.

The case file tests/golden/numerics/ppo_case.json is written by the Rust test
`ppo::tests::golden_case_is_current` (which fails when the file is stale).
Tolerance against Rust: 1e-4 relative, with per-tensor absolute floor 1e-4·max|expected|
(Rust computes in float32 with a rational tanh of error < 1e-6).
"""

import json
import math
import pathlib

import numpy as np
import pytest

CASE = pathlib.Path(__file__).parent / "golden" / "numerics" / "ppo_case.json"


def load():
    c = json.loads(CASE.read_text())
    n, od, ad = c["n"], c["obs_dim"], c["act_dim"]
    inp = {k: np.asarray(v, dtype=np.float64) for k, v in c["inputs"].items()}
    inp["obs"] = inp["obs"].reshape(n, od)
    inp["actions"] = inp["actions"].reshape(n, ad)

    def layers(ls):
        return [
            (
                np.asarray(layer["weight"], np.float64).reshape(layer["out_dim"], layer["in_dim"]),
                np.asarray(layer["bias"], np.float64),
                layer["activation"],
            )
            for layer in ls
        ]

    p = c["params"]
    params = {
        "policy": layers(p["policy"]),
        "log_std": np.asarray(p["log_std"], np.float64),
        "value": layers(p["value"]),
    }
    return c, inp, params


ACT = {
    "tanh": (np.tanh, lambda y: 1.0 - y * y),
    "relu": (lambda z: np.maximum(z, 0.0), lambda y: (y > 0).astype(np.float64)),
    "identity": (lambda z: z, lambda y: np.ones_like(y)),
}


def mlp_forward(layers, x):
    hs = [x]
    for w, b, act in layers:
        hs.append(ACT[act][0](hs[-1] @ w.T + b))
    return hs


def mlp_backward(layers, hs, dout):
    """Returns [(dW, db)] for dL/d(output) = dout."""
    grads = [None] * len(layers)
    g = dout
    for i in range(len(layers) - 1, -1, -1):
        w, _, act = layers[i]
        dz = g * ACT[act][1](hs[i + 1])
        grads[i] = (dz.T @ hs[i], dz.sum(axis=0))
        g = dz @ w
    return grads


def loss_and_grads(cfg, inp, params):
    eps, c_dual = cfg["clip_coef"], cfg["dual_clip"]
    n = inp["obs"].shape[0]
    adv = inp["advantages"]
    if cfg["norm_adv"]:
        adv = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)

    # Policy: log N(a; mu, sigma^2), state-independent log sigma.
    hs = mlp_forward(params["policy"], inp["obs"])
    mu, ls = hs[-1], params["log_std"]
    sigma = np.exp(ls)
    a = inp["actions"]
    logp = np.sum(-((a - mu) ** 2) / (2 * sigma**2) - ls - 0.5 * math.log(2 * math.pi), axis=1)
    logratio = logp - inp["behavior_logp"]
    ratio = np.exp(logratio)
    surr1 = ratio * adv
    surr2 = np.clip(ratio, 1 - eps, 1 + eps) * adv
    objective = np.minimum(surr1, surr2)
    # dJ/dr: 1·A where the unclipped surrogate is the minimum, else 0 (clip is flat there).
    dobj_dr = np.where(surr1 <= surr2, adv, 0.0)
    if c_dual is not None:
        dual = (adv < 0) & (objective < c_dual * adv)
        objective = np.where(dual, c_dual * adv, objective)
        dobj_dr = np.where(dual, 0.0, dobj_dr)
    pg_loss = -objective.mean()
    dlogp = -dobj_dr * ratio / n  # dL_pg/dlogp

    entropy = np.sum(0.5 + 0.5 * math.log(2 * math.pi) + ls)

    # Value.
    vhs = mlp_forward(params["value"], inp["obs"])
    v = vhs[-1][:, 0]
    ret, oldv = inp["returns"], inp["old_values"]
    unclipped = (v - ret) ** 2
    if cfg["clip_vloss"]:
        vclip = oldv + np.clip(v - oldv, -eps, eps)
        clipped = (vclip - ret) ** 2
        vl = np.maximum(unclipped, clipped)
        inside = (np.abs(v - oldv) <= eps).astype(np.float64)
        dvl = np.where(unclipped >= clipped, 2 * (v - ret), 2 * (vclip - ret) * inside)
    else:
        vl, dvl = unclipped, 2 * (v - ret)
    v_loss = 0.5 * vl.mean()
    dv = cfg["vf_coef"] * 0.5 * dvl / n

    loss = pg_loss - cfg["ent_coef"] * entropy + cfg["vf_coef"] * v_loss
    approx_kl = np.mean((ratio - 1) - logratio)
    clip_frac = np.mean(np.abs(ratio - 1) > eps)

    # Gradients: d logp/d mu = (a - mu)/sigma^2, d logp/d log sigma = (a - mu)^2/sigma^2 - 1.
    dmu = dlogp[:, None] * (a - mu) / sigma**2
    dls = np.sum(dlogp[:, None] * ((a - mu) ** 2 / sigma**2 - 1), axis=0) - cfg["ent_coef"]
    grads = {
        "policy": mlp_backward(params["policy"], hs, dmu),
        "log_std": dls,
        "value": mlp_backward(params["value"], vhs, dv[:, None]),
    }
    terms = dict(
        policy_loss=pg_loss, value_loss=v_loss, entropy=entropy, loss=loss, approx_kl=approx_kl, clip_frac=clip_frac
    )
    return terms, grads


def close(got, want, name):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    floor = 1e-4 * max(np.max(np.abs(want)), 1e-12)
    err = np.abs(got - want)
    bad = err > 1e-4 * np.abs(want) + floor
    assert not bad.any(), (
        f"{name}: max err {err.max():.3e} at {np.argmax(err)} (got {got.ravel()[np.argmax(err)]}, want {want.ravel()[np.argmax(err)]})"
    )


def test_case_exercises_every_region():
    c, _, _ = load()
    r = c["regions"]
    assert r["unclipped"] > 0 and r["clipped"] > 0 and r["dual_clipped"] > 0 and r["value_clipped"] > 0, r


def test_loss_terms_match_rust():
    c, inp, params = load()
    terms, _ = loss_and_grads(c["config"], inp, params)
    for k, v in terms.items():
        close(v, c["expected"][k], k)


def test_gradients_match_rust():
    c, inp, params = load()
    _, g = loss_and_grads(c["config"], inp, params)
    exp = c["expected"]["grads"]
    close(g["log_std"], exp["log_std"], "log_std")
    for net in ("policy", "value"):
        for i, ((dw, db), e) in enumerate(zip(g[net], exp[net], strict=True)):
            close(dw.ravel(), e["weight"], f"{net}.{i}.weight")
            close(db, e["bias"], f"{net}.{i}.bias")


def test_reference_backprop_matches_finite_differences():
    """Guards the reference itself: its hand-written gradients agree with float64 central
    differences of its own loss (h = 1e-6; the case keeps kinks ≥ 0.03 away)."""
    c, inp, params = load()
    cfg = c["config"]
    _, g = loss_and_grads(cfg, inp, params)
    h = 1e-6
    rng = np.random.default_rng(0)

    def fd(mutate):
        lp = loss_and_grads(cfg, inp, mutate(+h))[0]["loss"]
        lm = loss_and_grads(cfg, inp, mutate(-h))[0]["loss"]
        return (lp - lm) / (2 * h)

    def copy():
        return {
            "policy": [(w.copy(), b.copy(), a) for w, b, a in params["policy"]],
            "log_std": params["log_std"].copy(),
            "value": [(w.copy(), b.copy(), a) for w, b, a in params["value"]],
        }

    for j in range(len(params["log_std"])):

        def m(s, j=j):
            p = copy()
            p["log_std"][j] += s
            return p

        assert fd(m) == pytest.approx(g["log_std"][j], rel=1e-5, abs=1e-8)
    for net in ("policy", "value"):
        for li, (w, _, _) in enumerate(params[net]):
            for _ in range(6):
                r, col = rng.integers(w.shape[0]), rng.integers(w.shape[1])

                def m(s, net=net, li=li, r=r, col=col):
                    p = copy()
                    p[net][li][0][r, col] += s
                    return p

                assert fd(m) == pytest.approx(g[net][li][0][r, col], rel=1e-5, abs=1e-8), (net, li, r, col)

                def mb(s, net=net, li=li, r=r):
                    p = copy()
                    p[net][li][1][r] += s
                    return p

                assert fd(mb) == pytest.approx(g[net][li][1][r], rel=1e-5, abs=1e-8), (net, li, r)
