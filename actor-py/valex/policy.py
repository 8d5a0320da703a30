"""numpy inference of the learner's policies: MLP, observation normaliser, diagonal Gaussian, KL,
and the Policy Selector (DESIGN §2).

The maths mirrors the Rust learner term by term, in float32 with exact ``np.tanh``, so that the
behaviour log-prob the actor records is the one the learner recomputes (PPO's first ratio is 1).
Everything derived from a Weights message (transposed weights, σ, constant terms) is computed
once in the constructors; a step only runs the forward passes.
"""

from __future__ import annotations

import math
import numpy as np

from .protocol import Activation, Method, ObsNorm, PolicyParams, Weights

_F32 = np.float32
_HALF_LOG_2PI = _F32(0.5 * math.log(2.0 * math.pi))


class Mlp:
    """``y = act(W x + b)`` layer by layer, on a batch ``x (K, in)``; W is stored as (out, in) on
    the wire and kept transposed here so a step is one ``x @ Wᵀ`` per layer."""

    def __init__(self, params: PolicyParams):
        self.layers = [(np.ascontiguousarray(np.asarray(d.weight, _F32).reshape(d.out_dim, d.in_dim).T),
                        np.asarray(d.bias, _F32).copy(), Activation(d.activation)) for d in params.layers]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for wt, b, act in self.layers:
            x = x @ wt
            x += b
            if act == Activation.TANH:
                np.tanh(x, out=x)
            elif act == Activation.RELU:
                np.maximum(x, 0, out=x)
        return x


class Normalizer:
    """``clip((obs − mean) / sqrt(var + eps), −clip, clip)``, the learner's running normaliser."""

    def __init__(self, norm: ObsNorm):
        self.mean = np.asarray(norm.mean, _F32).copy()
        self.std = np.sqrt(np.asarray(norm.var, _F32) + _F32(norm.eps))
        self.clip = _F32(norm.clip)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.subtract(obs, self.mean, dtype=_F32)
        x /= self.std
        return np.clip(x, -self.clip, self.clip, out=x)


class Gaussian:
    """A diagonal Gaussian policy head: μ(s) from an MLP, state-independent log σ."""

    def __init__(self, params: PolicyParams):
        self.mlp = Mlp(params)
        self.log_std = np.asarray(params.log_std, _F32).copy()
        self.std = np.exp(self.log_std)
        self.inv_std = _F32(1.0) / self.std
        # Σ log σ + A/2 · log 2π: the part of −log p that does not depend on the action.
        self.log_norm = _F32(self.log_std.sum(dtype=_F32) + _F32(self.log_std.size) * _HALF_LOG_2PI)

    def mean(self, x: np.ndarray) -> np.ndarray:
        return self.mlp(x)


def log_prob(a: np.ndarray, mu: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    """``−½ Σ ((a − μ)/σ)² − Σ log σ − ½ A log 2π`` over the last axis (reference form)."""
    a, mu, log_std = (np.asarray(v, _F32) for v in (a, mu, log_std))
    z = (a - mu) / np.exp(log_std)
    return (-_F32(0.5) * np.sum(z * z, axis=-1) - np.sum(np.broadcast_to(log_std, z.shape), axis=-1)
            - _F32(a.shape[-1]) * _HALF_LOG_2PI)


def kl_divergence(mu_p, log_std_p, mu_q, log_std_q) -> np.ndarray:
    """Closed-form ``KL(p ‖ q) = Σ_j [log(σq/σp) + (σp² + (μp − μq)²) / (2σq²) − ½]`` (last axis)."""
    mu_p, log_std_p, mu_q, log_std_q = (np.asarray(v, _F32) for v in (mu_p, log_std_p, mu_q, log_std_q))
    var_p, var_q = np.exp(2 * log_std_p), np.exp(2 * log_std_q)
    d = mu_p - mu_q
    return np.sum(log_std_q - log_std_p + (var_p + d * d) / (2 * var_q) - _F32(0.5), axis=-1)


class _SelectorKl:
    """KL(πi ‖ πe) per state with the σ terms precomputed (σ does not depend on the state)."""

    def __init__(self, pi: Gaussian, pe: Gaussian):
        self.var_i = pi.std * pi.std
        self.two_var_e = _F32(2) * pe.std * pe.std
        self.offset = pe.log_std - pi.log_std - _F32(0.5)

    def __call__(self, mu_i: np.ndarray, mu_e: np.ndarray) -> np.ndarray:
        d = mu_i - mu_e
        d *= d
        d += self.var_i
        d /= self.two_var_e
        d += self.offset
        return d.sum(axis=-1)


class Behaviour:
    """The behaviour policy one Weights message defines: πi alone (M1) or the Policy Selector
    between πi and πe (M2/M3): exploit when D = KL(πi ‖ πe) > λ, else explore."""

    def __init__(self, w: Weights):
        self.version = w.version
        self.norm = Normalizer(w.obs_norm)
        self.exploit = Gaussian(w.exploit)
        self.select = w.method != Method.M1
        if self.select:
            if w.explore is None:
                raise ValueError(f"weights v{w.version}: method {w.method.name} needs an exploration policy")
            self.explore = Gaussian(w.explore)
            self.kl = _SelectorKl(self.exploit, self.explore)
            self.lam = _F32(w.lambda_)
            self._std = np.stack([self.exploit.std, self.explore.std])
            self._inv_std = np.stack([self.exploit.inv_std, self.explore.inv_std])
            self._log_norm = np.array([self.exploit.log_norm, self.explore.log_norm], _F32)

    def act(self, obs_raw: np.ndarray, rng: np.random.Generator):
        """Samples one action per row of ``obs_raw (K, D)``. Returns ``(actions (K, A) as sampled,
        logp (K,) under the selected policy, selected (K,) u8 with 0 = πi and 1 = πe, kl (K,))``."""
        x = self.norm(obs_raw)
        mu = self.exploit.mean(x)
        noise = rng.standard_normal(mu.shape, dtype=_F32)
        if not self.select:
            a = noise * self.exploit.std
            a += mu
            z = (a - mu) * self.exploit.inv_std
            logp = np.einsum("ka,ka->k", z, z)
            logp *= _F32(-0.5)
            logp -= self.exploit.log_norm
            return a, logp, np.zeros(len(a), np.uint8), np.zeros(len(a), _F32)
        mu_e = self.explore.mean(x)
        kl = self.kl(mu, mu_e)
        selected = (kl <= self.lam).view(np.uint8)
        explore = selected.astype(bool)
        mu[explore] = mu_e[explore]
        a = noise * self._std[selected]
        a += mu
        z = (a - mu) * self._inv_std[selected]
        logp = np.einsum("ka,ka->k", z, z)
        logp *= _F32(-0.5)
        logp -= self._log_norm[selected]
        return a, logp, selected, kl

    def mean_action(self, obs_raw: np.ndarray) -> np.ndarray:
        """πi's mean: the deterministic action used for evaluation."""
        return self.exploit.mean(self.norm(obs_raw))
