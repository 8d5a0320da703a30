"""numpy inference of the learner's policies: MLP, observation normaliser, diagonal Gaussian, KL,
and the Policy Selector (docs/design.md §2).

The formulas are the learner's, in float32 with exact ``np.tanh``, so the behaviour log-prob the
actor records is the one the learner recomputes (PPO's first ratio is 1). :class:`Behaviour`'s hot
path regroups terms (see :class:`_Net`), which moves results by float32 rounding only (≈1e-6
relative), inside the golden-vector tolerance.

Why the hot path looks the way it does: at K = 1 a step's inference is a dozen tiny numpy calls,
so their count and their fixed cost are the price, not arithmetic. A ufunc whose operands all have
the same shape and are contiguous costs ≈0.3 µs; broadcasting a (D,) constant against a (K, D)
batch, mixing dtypes, writing to a strided view or working in place on a 1-element array takes a
slower path (≈0.8 µs). So every constant is materialised per batch size K, every buffer is
preallocated and contiguous, and one matmul per layer does weights, bias, the sampling noise and
the selector's KL terms at once.
"""

from __future__ import annotations

import math

import numpy as np

from .protocol import Activation, Method, ObsNorm, PolicyParams, Weights

_F32, _F64 = np.float32, np.float64
_HALF_LOG_2PI = _F32(0.5 * math.log(2.0 * math.pi))
_TANH, _RELU, _IDENTITY = Activation.TANH, Activation.RELU, Activation.IDENTITY
# Pre-activation that each activation maps to exactly 1.0 in float32 (tanh(20) rounds to 1): the
# constant-1 input that carries the next layer's bias is an output of the previous layer's matmul.
_CARRIER = {_TANH: 20.0, _RELU: 1.0, _IDENTITY: 1.0}


def _augmented(params: PolicyParams) -> list:
    """Per layer ``([Wᵀ; b] (in+1, out) float64, activation)``."""
    return [
        (
            np.vstack([np.asarray(d.weight, _F64).reshape(d.out_dim, d.in_dim).T, np.asarray(d.bias, _F64)[None]]),
            Activation(d.activation),
        )
        for d in params.layers
    ]


class Mlp:
    """``y = act(W x + b)`` layer by layer, on a batch ``x (K, in)``: the reference form, for
    exported policies and checks (the behaviour's hot path is :class:`_Net`)."""

    def __init__(self, params: PolicyParams):
        self.layers = [(np.ascontiguousarray(m[:-1], _F32), m[-1].astype(_F32), act) for m, act in _augmented(params)]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for wt, b, act in self.layers:
            x = np.asarray(x, _F32) @ wt + b
            if act == _TANH:
                x = np.tanh(x)
            elif act == _RELU:
                x = np.maximum(x, _F32(0))
        return x


class Normalizer:
    """``clip((obs − mean) / sqrt(var + eps), −clip, clip)``, the learner's running normaliser."""

    def __init__(self, norm: ObsNorm):
        self.mean = np.asarray(norm.mean, _F32).copy()
        self.std = np.sqrt(np.asarray(norm.var, _F32) + _F32(norm.eps))
        self.clip = np.array(norm.clip, _F32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.subtract(obs, self.mean, dtype=_F32)
        x /= self.std
        np.maximum(x, -self.clip, out=x)
        return np.minimum(x, self.clip, out=x)


def _log_norm(log_std: np.ndarray) -> np.float32:
    """Σ log σ + A/2 · log 2π: the part of −log p that does not depend on the action."""
    return _F32(log_std.sum(dtype=_F32) + _F32(log_std.size) * _HALF_LOG_2PI)


class Gaussian:
    """A diagonal Gaussian policy head: μ(s) from an MLP, state-independent log σ."""

    def __init__(self, params: PolicyParams):
        self.mlp = Mlp(params)
        self.log_std = np.asarray(params.log_std, _F32).copy()
        self.std = np.exp(self.log_std)
        self.log_norm = _log_norm(self.log_std)

    def mean(self, x: np.ndarray) -> np.ndarray:
        """μ(x) for already-normalised observations (exported policies, golden checks)."""
        return self.mlp(x)


def log_prob(a: np.ndarray, mu: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    """``−½ Σ ((a − μ)/σ)² − Σ log σ − ½ A log 2π`` over the last axis (reference form)."""
    a, mu, log_std = (np.asarray(v, _F32) for v in (a, mu, log_std))
    z = (a - mu) / np.exp(log_std)
    return (
        -_F32(0.5) * np.sum(z * z, axis=-1)
        - np.sum(np.broadcast_to(log_std, z.shape), axis=-1)
        - _F32(a.shape[-1]) * _HALF_LOG_2PI
    )


def kl_divergence(mu_p, log_std_p, mu_q, log_std_q) -> np.ndarray:
    """Closed-form ``KL(p ‖ q) = Σ_j [log(σq/σp) + (σp² + (μp − μq)²) / (2σq²) − ½]`` (last axis)."""
    mu_p, log_std_p, mu_q, log_std_q = (np.asarray(v, _F32) for v in (mu_p, log_std_p, mu_q, log_std_q))
    var_p, var_q = np.exp(2 * log_std_p), np.exp(2 * log_std_q)
    d = mu_p - mu_q
    return np.sum(log_std_q - log_std_p + (var_p + d * d) / (2 * var_q) - _F32(0.5), axis=-1)


def _chain(params: PolicyParams, kl_scale, inv_std: np.ndarray) -> list:
    """The matrices :class:`_Net` multiplies through for one policy, as ``(matrix float64, act)``.

    The input is ``obs − mean`` clipped at ±clip·std: the normaliser's division is folded into the
    first layer's weights (``inv_std``). The output is ``[μ + σz (A) | μ·s (A)]``, the second part
    only when ``kl_scale`` s is given (M2/M3). The final matrix's input rows are ``[h, 1, z]``: the
    noise z sits in slots of the last input, which the previous layer fills with exact zeros (zero
    weights) and the sampler overwrites. An identity output layer is merged with that head (one
    matmul fewer); any other output activation gets the head as an extra identity layer after it."""
    a = len(params.log_std)
    head = np.zeros((2 * a + 1, a if kl_scale is None else 2 * a))  # rows [μ, 1, z]
    head[:a, :a] = np.eye(a)
    head[a + 1 :, :a] = np.diag(np.exp(np.asarray(params.log_std, _F32)).astype(_F64))  # σ as Gaussian has it
    if kl_scale is not None:
        head[:a, a:] = np.diag(kl_scale)
    mats = _augmented(params)
    mats[0][0][:-1] *= inv_std[:, None]
    last, act = mats[-1]
    if act == _IDENTITY:
        top = np.zeros((last.shape[0], a + 1))
        top[:, :a], top[-1, a] = last, 1.0
        mats[-1] = (np.vstack([top @ head[: a + 1], head[a + 1 :]]), _IDENTITY)
    else:
        mats.append((head, _IDENTITY))
    for i in range(len(mats) - 1):
        m, act = mats[i]
        out = np.zeros((m.shape[0], m.shape[1] + 1 + (a if i == len(mats) - 2 else 0)))
        out[:, : m.shape[1]] = m
        out[-1, m.shape[1]] = _CARRIER[act]  # rows [h, 1]: the last row holds the bias
        mats[i] = (out, act)
    return mats


class _Net:
    """One policy's network, or πi and πe stacked on a leading axis of 2: one batched matmul per
    layer for both, each batch element the same BLAS call, so identical policies give identical
    outputs and D = 0 exactly. Measured alternatives: both policies' columns side by side in 2-D
    matmuls (block-diagonal after the first layer) are about as fast at K = 1 but slower at K = 8 and
    for wide layers (twice the arithmetic), and OpenBLAS rounds a column differently depending on
    its position, so identical policies would not give D = 0; two separate forwards are ≈25 %
    slower at K = 1 (timed hot). Buffers per batch size K: the input ``(K, in+1[+A])`` and each
    layer's output, which is the next layer's input as it stands (carrier column included)."""

    def __init__(self, chains: list):
        self.mats = [
            np.ascontiguousarray(np.stack([c[i][0] for c in chains]) if len(chains) > 1 else chains[0][i][0], _F32)
            for i in range(len(chains[0]))
        ]
        self.acts = [act for _, act in chains[0]]
        self.lead = (2,) if len(chains) > 1 else ()

    @staticmethod
    def stackable(a: list, b: list) -> bool:
        return len(a) == len(b) and all(x.shape == y.shape and p == q for (x, p), (y, q) in zip(a, b, strict=True))

    def plan(self, k: int, act_dim: int):
        """``(x, hidden, (slot, matmul, last_in, last, out))``: the (K, D) input view to normalise
        into, the ``(matmul, input, matrix, output, activation, zeros)`` steps before the last
        layer, the noise slots of the last layer's input, and that layer's operands and output.
        ``np.dot`` where there is no stacking axis: it skips the gufunc machinery (≈0.45 vs 0.95 µs)."""
        inp = np.ones((k, self.mats[0].shape[-2]), _F32)
        bufs = [inp] + [np.empty((*self.lead, k, m.shape[-1]), _F32) for m in self.mats]
        mm = np.matmul if self.lead else np.dot
        chain = [
            (
                mm,
                bufs[i],
                self.mats[i],
                bufs[i + 1],
                self.acts[i],
                np.zeros_like(bufs[i + 1]) if self.acts[i] == _RELU else None,
            )
            for i in range(len(self.mats) - 1)
        ]
        d = inp.shape[1] - 1 - (act_dim if len(self.mats) == 1 else 0)
        return inp[:, :d], chain, (bufs[-2][..., -act_dim:], mm, bufs[-2], self.mats[-1], bufs[-1])


class _Plan:
    """Everything :meth:`Behaviour.decide` touches for one batch size K, allocated once."""

    __slots__ = (
        "mean",
        "lo",
        "hi",
        "x",
        "copies",
        "hidden",
        "lasts",
        "mu_i",
        "lam",
        "kl_i",
        "kl_e",
        "d_kl",  # the first A columns of d (a view), written per step
        "d",  # (K, A + 1): the two heads' KL columns minus each other, then a constant: D = ‖d‖²
        "explore_rows",  # (K,) bool: D ≤ λ, the rows that take πe's action
        "explore_cols",  # the same as a (K, 1) view, to broadcast over the action columns
        "cand_i",
        "cand_e",
        "cands",
    )


_WHOLE_EPISODE = np.iinfo(np.int64).max


class SelectorHold:
    """Per env, the selector's current choice and the steps it still holds (``Weights.segment``
    ≠ 1). It lives with the env's episode, not with one Behaviour, so a choice outlasts a weights
    update; :meth:`end_episode` ends it."""

    def __init__(self, k: int):
        self.left = np.zeros(k, np.int64)
        self.explore = np.zeros(k, np.bool_)

    def end_episode(self, k: int) -> None:
        self.left[k] = 0


class Behaviour:
    """The behaviour policy one Weights message defines: πi alone (M1) or the Policy Selector
    between πi and πe (M2/M3): exploit when D = KL(πi ‖ πe) > λ, else explore.

    A step's work is split so that per step only what depends on the observation runs
    (:meth:`decide`), given standard-normal noise drawn for a whole chunk at once; the log-probs
    follow from that noise for the whole chunk (:meth:`finish`), ``z = (a − μ)/σ`` by construction,
    which is the formula's value without recomputing z. For the selector,
    ``D = Σ_j ((μi − μe)_j s_j)² + r²`` with ``s = 1/(√2 σe)`` and ``r² = KL(N(0, σi) ‖ N(0, σe))``
    (≥ 0, the σ-only part): the last matmul yields μ·s for both policies, so D is one difference
    and one dot product of ``[(μi − μe)·s, r]`` with itself."""

    def __init__(self, w: Weights):
        self.version = w.version
        self.select = w.method != Method.M1
        # 1: every step decides (:meth:`decide`); else choices hold (:meth:`decide_held`).
        self.segment = w.segment if self.select else 1
        self.norm = Normalizer(w.obs_norm)
        log_std = [np.asarray(q.log_std, _F32) for q in (w.exploit, w.explore) if q is not None]
        self.act_dim = log_std[0].size
        self._log_norms = np.array([_log_norm(x) for x in log_std], _F32)
        self._plans: dict = {}
        inv_std = 1.0 / self.norm.std.astype(_F64)
        if not self.select:
            self._nets = [_Net([_chain(w.exploit, None, inv_std)])]
            return
        if w.explore is None:
            raise ValueError(f"weights v{w.version}: method {w.method.name} needs an exploration policy")
        self.lam = _F32(w.lambda_)
        ls_i, ls_e = (x.astype(_F64) for x in log_std)
        scale = np.exp(-ls_e) / math.sqrt(2.0)
        t = np.exp(2 * (ls_i - ls_e))  # σi²/σe²; the σ-only KL is Σ ½(t − 1 − log t)
        self._r = _F32(math.sqrt(max(0.0, float(np.sum(0.5 * (t - 1.0 - 2 * (ls_i - ls_e)))))))
        ci, ce = _chain(w.exploit, scale, inv_std), _chain(w.explore, scale, inv_std)
        self._nets = [_Net([ci, ce])] if _Net.stackable(ci, ce) else [_Net([ci]), _Net([ce])]

    def _plan(self, k: int) -> _Plan:
        q, a, n = _Plan(), self.act_dim, self.norm
        q.mean = np.ascontiguousarray(np.broadcast_to(n.mean, (k, n.mean.size)))
        q.hi = np.ascontiguousarray(np.broadcast_to(n.clip * n.std, (k, n.mean.size)))
        q.lo = -q.hi
        plans = [net.plan(k, a) for net in self._nets]
        q.x, q.copies = plans[0][0], [p[0] for p in plans[1:]]
        q.hidden = [step for p in plans for step in p[1]]
        q.lasts = [p[2] for p in plans]
        outs = [last[-1] for last in q.lasts]
        if not self.select:
            q.mu_i = outs[0]
            return q
        o_i, o_e = outs if len(outs) == 2 else outs[0]
        q.mu_i, q.cand_i, q.cand_e = o_i[:, :a], o_i[:, :a], o_e[:, :a]
        q.cands = (q.cand_i, q.cand_e) if k == 1 else None
        q.kl_i, q.kl_e = o_i[:, a:], o_e[:, a:]
        q.d = np.full((k, a + 1), self._r, _F32)
        q.d_kl = q.d[:, :a]
        q.lam = np.full(k, self.lam, _F32)
        q.explore_rows = np.empty(k, np.bool_)
        q.explore_cols = q.explore_rows[:, None]
        return q

    def _hidden(self, obs_raw: np.ndarray) -> _Plan:
        """Writes ``obs − mean``, clipped, into the network input and runs every layer but the last."""
        k = len(obs_raw)
        q = self._plans.get(k)
        if q is None:
            q = self._plans[k] = self._plan(k)
        x = q.x
        np.subtract(obs_raw, q.mean, x, dtype=_F32)
        np.maximum(x, q.lo, out=x)
        np.minimum(x, q.hi, out=x)
        for c in q.copies:
            c[...] = x
        for mm, i, m, o, act, zero in q.hidden:
            mm(i, m, o)
            if act is _TANH:
                np.tanh(o, o)
            elif act is _RELU:
                np.maximum(o, zero, out=o)
        return q

    def _heads(self, obs_raw: np.ndarray, z: np.ndarray, out) -> _Plan:
        """Both policies' sampled actions and, for the selector, D into ``out``'s kl."""
        q = self._hidden(obs_raw)
        a, _, kl = out
        for slot, mm, last_in, last, o in q.lasts:
            slot[...] = z
            mm(last_in, last, o if self.select else a)
        if self.select:
            np.subtract(q.kl_i, q.kl_e, q.d_kl)
            np.vecdot(q.d, q.d, kl)
        return q

    def decide(self, obs_raw: np.ndarray, z: np.ndarray, out) -> None:
        """One step for the rows of ``obs_raw (K, D)`` given their noise ``z (K, A)``: writes
        ``out = (actions (K, A), selected (K,) u8 with 0 = πi and 1 = πe, kl (K,))``, C-contiguous
        (rows of a rollout's arrays). M1 leaves selected and kl to :meth:`finish`."""
        q = self._heads(obs_raw, z, out)
        a, sel, kl = out
        if self.select:
            if q.cands is not None:  # K = 1: a Python branch instead of four masked numpy calls
                sel[0] = explore = int(kl[0] <= self.lam)
                a[...] = q.cands[explore]
            else:
                np.less_equal(kl, q.lam, q.explore_rows)
                a[...] = q.cand_i
                np.copyto(a, q.cand_e, where=q.explore_cols)
                sel[...] = q.explore_rows

    def decide_held(self, obs_raw: np.ndarray, z: np.ndarray, out, hold: SelectorHold) -> None:
        """:meth:`decide` where a choice, once made, holds for ``segment`` steps (0: to the
        episode's end): rows whose hold ran out choose by D ≤ λ, the others keep their choice.
        ``kl`` is still each step's own D."""
        q = self._heads(obs_raw, z, out)
        a, sel, kl = out
        if q.cands is not None:  # K = 1: scalar reads and writes instead of seven numpy calls
            left = hold.left
            if left[0] == 0:
                hold.explore[0] = kl[0] <= self.lam
                left[0] = self.segment if self.segment > 0 else _WHOLE_EPISODE
            left[0] -= 1
            sel[0] = explore = int(hold.explore[0])
            a[...] = q.cands[explore]
            return
        fresh = hold.left == 0
        if fresh.any():
            hold.explore[fresh] = kl[fresh] <= self.lam
            hold.left[fresh] = self.segment if self.segment > 0 else _WHOLE_EPISODE
        hold.left -= 1
        a[...] = q.cand_i
        np.copyto(a, q.cand_e, where=hold.explore[:, None])
        sel[...] = hold.explore

    def finish(self, z: np.ndarray, selected: np.ndarray, kl: np.ndarray, logp: np.ndarray) -> None:
        """Completes steps made by :meth:`decide` (any leading shape, e.g. a chunk's (T, K)):
        ``logp = −½ Σ z² − Σ log σ − A/2 · log 2π`` of the selected policy, and for M1 zero
        selection and KL. Vectorised here, these would be 3-4 more numpy calls per step."""
        np.vecdot(z, z, out=logp)
        logp *= _F32(-0.5)
        if self.select:
            logp -= self._log_norms[selected]
        else:
            logp -= self._log_norms[0]
            selected[...] = 0
            kl[...] = 0

    def act(self, obs_raw: np.ndarray, rng: np.random.Generator):
        """Samples one action per row of ``obs_raw (K, D)``. Returns ``(actions (K, A) as sampled,
        logp (K,) under the selected policy, selected (K,) u8 with 0 = πi and 1 = πe, kl (K,))``."""
        k = len(obs_raw)
        z = rng.standard_normal((k, self.act_dim), dtype=_F32)
        a, logp = np.empty((k, self.act_dim), _F32), np.empty(k, _F32)
        sel, kl = np.empty(k, np.uint8), np.empty(k, _F32)
        self.decide(obs_raw, z, (a, sel, kl))
        self.finish(z, sel, kl, logp)
        return a, logp, sel, kl

    def mean_action(self, obs_raw: np.ndarray) -> np.ndarray:
        """πi's mean: the deterministic action used for evaluation."""
        q = self._hidden(obs_raw)
        for slot, mm, last_in, last, o in q.lasts:
            slot[...] = 0
            mm(last_in, last, o)
        return q.mu_i.copy()
