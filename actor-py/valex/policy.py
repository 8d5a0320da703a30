"""numpy inference of the learner's policies: MLP, observation normaliser, diagonal Gaussian, KL,
and the Policy Selector (DESIGN §2).

The formulas are the learner's, in float32 with exact ``np.tanh``, so the behaviour log-prob the
actor records is the one the learner recomputes (PPO's first ratio is 1). The hot path regroups
terms (bias inside the matmul, log-prob from the sampling noise), which moves results by float32
rounding only (≈1e-6 relative), inside the golden-vector tolerance. Everything derived from a
Weights message (transposed weights, σ, constant terms) is computed once in the constructors.
"""

from __future__ import annotations

import math
import numpy as np

from .protocol import Activation, Method, ObsNorm, PolicyParams, Weights

_F32 = np.float32
_HALF_LOG_2PI = _F32(0.5 * math.log(2.0 * math.pi))
# Hot-path constants are 0-d arrays: numpy applies them faster than scalars (≈1.8 vs 2.5 µs a call).
_MINUS_HALF = np.array(-0.5, _F32)


class Mlp:
    """``y = act(W x + b)`` layer by layer, on a batch ``x (K, in)``.

    Each layer is kept as the augmented matrix ``[Wᵀ; b]`` (in+1, out) and each layer's input lives
    in a per-K buffer whose last column is 1, so one matmul applies weight and bias: at K = 1 numpy's
    per-call cost, not arithmetic, is the price of a step, and this saves one call per layer."""

    def __init__(self, params: PolicyParams):
        self.mats = [np.ascontiguousarray(np.vstack([np.asarray(d.weight, _F32).reshape(d.out_dim, d.in_dim).T,
                                                     np.asarray(d.bias, _F32)[None]])) for d in params.layers]
        self.acts = [Activation(d.activation) for d in params.layers]
        self._plans: dict = {}

    def _plan(self, k: int):
        """Per batch size: the input view, and for each layer (input buffer, matrix, activation,
        view of the next layer's input to write into, or None for the output layer)."""
        plan = self._plans.get(k)
        if plan is None:
            bufs = [np.ones((k, m.shape[0]), _F32) for m in self.mats]
            outs = [buf[:, :-1] for buf in bufs[1:]] + [None]
            plan = self._plans[k] = (bufs[0][:, :-1], list(zip(bufs, self.mats, self.acts, outs)))
        return plan

    def input(self, k: int) -> np.ndarray:
        """The (K, in) view to write this batch's input into before :meth:`forward`."""
        return self._plan(k)[0]

    def forward(self, k: int) -> np.ndarray:
        """Runs the network on what :meth:`input` holds; returns a new (K, out) array."""
        for buf, m, act, out in self._plan(k)[1]:
            y = buf @ m
            if out is None:
                out = y
            if act == Activation.TANH:
                np.tanh(y, out=out)
            elif act == Activation.RELU:
                np.maximum(y, 0, out=out)
            elif out is not y:
                out[...] = y
        return y

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.input(len(x))[...] = x
        return self.forward(len(x))


class Normalizer:
    """``clip((obs − mean) / sqrt(var + eps), −clip, clip)``, the learner's running normaliser."""

    def __init__(self, norm: ObsNorm):
        self.mean = np.asarray(norm.mean, _F32).copy()
        self.std = np.sqrt(np.asarray(norm.var, _F32) + _F32(norm.eps))
        self.clip = np.array(norm.clip, _F32)
        self.neg_clip = -self.clip

    def __call__(self, obs: np.ndarray, out: np.ndarray = None) -> np.ndarray:
        x = np.subtract(obs, self.mean, out=out, dtype=_F32)
        x /= self.std
        np.maximum(x, self.neg_clip, out=x)
        return np.minimum(x, self.clip, out=x)


class Gaussian:
    """A diagonal Gaussian policy head: μ(s) from an MLP, state-independent log σ."""

    def __init__(self, params: PolicyParams):
        self.mlp = Mlp(params)
        self.log_std = np.asarray(params.log_std, _F32).copy()
        self.std = np.exp(self.log_std)
        # Σ log σ + A/2 · log 2π: the part of −log p that does not depend on the action.
        self.log_norm = np.array(self.log_std.sum(dtype=_F32) + _F32(self.log_std.size) * _HALF_LOG_2PI, _F32)

    def mean(self, x: np.ndarray) -> np.ndarray:
        """μ(x) for already-normalised observations (exported policies, golden checks)."""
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
    between πi and πe (M2/M3): exploit when D = KL(πi ‖ πe) > λ, else explore.

    The log-prob of a sampled action is computed from its standard-normal noise, ``z = (a − μ)/σ``
    by construction, which is the formula's value without recomputing z."""

    def __init__(self, w: Weights):
        self.version = w.version
        self.norm = Normalizer(w.obs_norm)
        self.exploit = Gaussian(w.exploit)
        self.select = w.method != Method.M1
        self._zeros: dict = {}
        if self.select:
            if w.explore is None:
                raise ValueError(f"weights v{w.version}: method {w.method.name} needs an exploration policy")
            self.explore = Gaussian(w.explore)
            self.kl = _SelectorKl(self.exploit, self.explore)
            self.lam = _F32(w.lambda_)
            self._std = np.stack([self.exploit.std, self.explore.std])
            self._log_norm = np.array([self.exploit.log_norm, self.explore.log_norm], _F32)

    def _normalised_mean(self, obs_raw: np.ndarray) -> np.ndarray:
        k = len(obs_raw)
        self.norm(obs_raw, out=self.exploit.mlp.input(k))
        return self.exploit.mlp.forward(k)

    def act(self, obs_raw: np.ndarray, rng: np.random.Generator):
        """Samples one action per row of ``obs_raw (K, D)``. Returns ``(actions (K, A) as sampled,
        logp (K,) under the selected policy, selected (K,) u8 with 0 = πi and 1 = πe, kl (K,))``;
        for M1 the last two are shared read-only zeros."""
        k = len(obs_raw)
        mu = self._normalised_mean(obs_raw)
        noise = rng.standard_normal(mu.shape, dtype=_F32)
        logp = np.vecdot(noise, noise)
        logp *= _MINUS_HALF
        if not self.select:
            a = noise * self.exploit.std
            a += mu
            logp -= self.exploit.log_norm
            return (a, logp, *self._no_selection(k))
        emlp = self.explore.mlp
        emlp.input(k)[...] = self.exploit.mlp.input(k)
        mu_e = emlp.forward(k)
        kl = self.kl(mu, mu_e)
        selected = (kl <= self.lam).view(np.uint8)
        a = noise * self._std[selected]
        a += np.where(selected.astype(bool)[:, None], mu_e, mu)
        logp -= self._log_norm[selected]
        return a, logp, selected, kl

    def _no_selection(self, k: int):
        z = self._zeros.get(k)
        if z is None:
            z = self._zeros[k] = (np.zeros(k, np.uint8), np.zeros(k, _F32))
            for arr in z:
                arr.flags.writeable = False
        return z

    def mean_action(self, obs_raw: np.ndarray) -> np.ndarray:
        """πi's mean: the deterministic action used for evaluation."""
        return self._normalised_mean(obs_raw)
