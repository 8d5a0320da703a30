"""What a receiver checks of a decoded message: the same checks in the same order as
``protocol/src/validate.rs``, on the flat wire arrays; each failure is a named
:class:`~.errors.ProtocolError`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from . import layout
from .errors import Invalid, NonFinite, ShapeMismatch
from .types import (
    BoxSpace,
    Control,
    EnvAct,
    EnvActed,
    EnvReset,
    EnvResetReply,
    EnvSpec,
    EnvStep,
    EnvStepReply,
    EpisodeStats,
    Evaluate,
    Hello,
    Kind,
    Message,
    Method,
    PolicyParams,
    Rollout,
    Space,
    Weights,
    space_flat_size,
)


def _shape(field, a, expected):
    if a.size != expected:
        raise ShapeMismatch(f"{field}: expected {expected} elements, got {a.size}")


def _finite(field, a):
    a = np.asarray(a, dtype=np.float64 if isinstance(a, float) else None)
    ok = np.isfinite(a)
    if not ok.all():
        raise NonFinite(f"{field}[{int(np.argmin(ok.ravel()))}] is not finite")


def _flags(field, a):
    bad = np.flatnonzero(np.asarray(a) > 1)
    if bad.size:
        i = int(bad[0])
        raise Invalid(f"{field}: element {i} is {int(a.ravel()[i])}, not 0 or 1")


def _positive(field, x):
    if x == 0:
        raise Invalid(f"{field}: must be at least 1")


def _bounds(act_dim, low, high):
    _shape("act_low", low, act_dim)
    _shape("act_high", high, act_dim)
    _finite("act_low", low)
    _finite("act_high", high)
    bad = np.flatnonzero(np.asarray(low) > np.asarray(high))
    if bad.size:
        i = int(bad[0])
        raise Invalid(f"act_low: act_low[{i}] = {low[i]} exceeds act_high[{i}] = {high[i]}")


MAX_LAYOUT_LEN = 1 << 16  # as protocol/src/validate.rs


def _obs_layout(s: str, obs_dim: int):
    n = len(s.encode())
    if n > MAX_LAYOUT_LEN:
        raise Invalid(f"obs_layout: {n} bytes exceed {MAX_LAYOUT_LEN}")
    try:
        size = layout.size(s)
    except ValueError as e:
        raise Invalid(f"obs_layout: {e}") from None
    if size is not None and size != obs_dim:
        raise Invalid(f"obs_layout: its leaves fill {size} values, obs_dim is {obs_dim}")


def _v_hello(m: Hello):
    _positive("num_envs", m.num_envs)
    _positive("obs_dim", m.obs_dim)
    _obs_layout(m.obs_layout, m.obs_dim)
    _positive("act_dim", m.act_dim)
    _bounds(m.act_dim, m.act_low, m.act_high)


def _v_rollout(m: Rollout):
    for f in ("t", "k", "obs_dim", "act_dim"):
        _positive(f, getattr(m, f))
    steps = m.t * m.k
    _shape("obs", m.obs, (m.t + 1) * m.k * m.obs_dim)
    _shape("actions", m.actions, steps * m.act_dim)
    for f in ("behavior_logp", "selected", "kl", "rewards", "terminated", "truncated"):
        _shape(f, getattr(m, f), steps)
    for f in ("selected", "terminated", "truncated"):
        _flags(f, getattr(m, f))
    done = int(np.count_nonzero(np.asarray(m.terminated) | np.asarray(m.truncated)))
    _shape("final_obs", m.final_obs, done * m.obs_dim)
    for f in ("obs", "actions", "behavior_logp", "kl", "rewards", "final_obs"):
        _finite(f, getattr(m, f))


def _v_policy(field, p: PolicyParams, obs_dim, act_dim):
    if not p.layers:
        raise Invalid(f"{field}: no layers")
    width = obs_dim
    for i, d in enumerate(p.layers):
        _positive("layers.in_dim", d.in_dim)
        _positive("layers.out_dim", d.out_dim)
        _shape("layers.weight", d.weight, d.out_dim * d.in_dim)
        _shape("layers.bias", d.bias, d.out_dim)
        _finite("layers.weight", d.weight)
        _finite("layers.bias", d.bias)
        if d.in_dim != width:
            raise Invalid(f"{field}: layer {i} takes {d.in_dim} inputs but receives {width}")
        width = d.out_dim
    if width != act_dim:
        raise Invalid(f"{field}: outputs {width} values, act_dim is {act_dim}")
    _shape("log_std", p.log_std, act_dim)
    _finite("log_std", p.log_std)


def _v_weights(m: Weights):
    _positive("obs_dim", m.obs_dim)
    _positive("act_dim", m.act_dim)
    _finite("lambda", m.lambda_)
    _bounds(m.act_dim, m.act_low, m.act_high)
    n = m.obs_norm
    _shape("obs_norm.mean", n.mean, m.obs_dim)
    _shape("obs_norm.var", n.var, m.obs_dim)
    _finite("obs_norm.mean", n.mean)
    _finite("obs_norm.var", n.var)
    neg = np.flatnonzero(np.asarray(n.var) < 0)
    if neg.size:
        raise Invalid(f"obs_norm.var: element {int(neg[0])} is negative")
    for f in ("eps", "clip"):
        v = getattr(n, f)
        if not (np.isfinite(v) and v > 0):
            raise Invalid(f"obs_norm.{f}: {v} is not a positive number")
    _positive("plan.steps_per_chunk", m.plan.steps_per_chunk)
    _v_policy("exploit", m.exploit, m.obs_dim, m.act_dim)
    if m.explore is not None:
        _v_policy("explore", m.explore, m.obs_dim, m.act_dim)
    elif m.method != Method.M1:
        raise Invalid(f"explore: {m.method.name} needs an exploration policy")


def _v_episode(m: EpisodeStats):
    _finite("episode_return", m.episode_return)
    _finite("exploit_share", m.exploit_share)
    if not 0.0 <= m.exploit_share <= 1.0:
        raise Invalid(f"exploit_share: {m.exploit_share} is outside [0, 1]")


def _v_control(m: Control):
    if isinstance(m.command, Evaluate):
        _positive("episodes", m.command.episodes)


MAX_SPACE_SIZE = 1 << 24  # as protocol/src/validate.rs


def _v_space(field, sp: Space):
    if isinstance(sp, BoxSpace):
        zero = [i for i, d in enumerate(sp.shape) if d == 0]
        if zero:
            raise Invalid(f"{field}: Box dimension {zero[0]} is 0")
        size = 1
        for d in sp.shape:
            size *= d
        if size > MAX_SPACE_SIZE:
            raise Invalid(f"{field}: Box of {size} elements exceeds {MAX_SPACE_SIZE}")
        _shape("space.low", sp.low, size)
        _shape("space.high", sp.high, size)
        for name, v in (("space.low", sp.low), ("space.high", sp.high)):
            nan = np.flatnonzero(np.isnan(v))
            if nan.size:
                raise NonFinite(f"{name}[{int(nan[0])}] is not finite")
        bad = np.flatnonzero(np.asarray(sp.low) > np.asarray(sp.high))
        if bad.size:
            i = int(bad[0])
            raise Invalid(f"{field}: low[{i}] = {sp.low[i]} exceeds high[{i}] = {sp.high[i]}")
    elif sp.n == 0:
        raise Invalid(f"{field}: Discrete space of 0 values")


def _v_env_request(m):
    if isinstance(m, EnvReset):
        _flags("mask", m.mask)
    elif isinstance(m, EnvStep):
        _finite("actions", m.actions)
    elif isinstance(m, EnvAct):
        _flags("reset", m.reset)
        _finite("actions", m.actions)


def _v_observed(m):
    _positive("num_envs", m.num_envs)
    _shape("obs", m.obs, m.num_envs * m.obs_size)
    if len(m.infos) != m.num_envs:
        raise ShapeMismatch(f"infos: expected {m.num_envs} elements, got {len(m.infos)}")
    _finite("obs", m.obs)


def _v_env_reply(m):
    if isinstance(m, EnvSpec):
        _positive("num_envs", m.num_envs)
        _v_space("observation_space", m.observation_space)
        _v_space("action_space", m.action_space)
        _obs_layout(m.obs_layout, space_flat_size(m.observation_space))
    elif isinstance(m, EnvResetReply):
        _v_observed(m)
    elif isinstance(m, (EnvStepReply, EnvActed)):
        _v_observed(m)
        for f in ("rewards", "terminated", "truncated"):
            _shape(f, getattr(m, f), m.num_envs)
        _flags("terminated", m.terminated)
        _flags("truncated", m.truncated)
        _finite("rewards", m.rewards)
        if isinstance(m, EnvActed):
            _v_final_obs(m)


def _v_final_obs(m):
    """Zero rows, or one per env that ended (obs_size 0 would make any length a multiple)."""
    ended = int(np.count_nonzero((m.terminated == 1) | (m.truncated == 1)))
    rows = m.final_obs.size // m.obs_size if m.obs_size else 0
    if m.final_obs.size != rows * m.obs_size or (rows != 0 and rows != ended):
        raise Invalid(
            f"final_obs: {m.final_obs.size} values are neither empty nor one row of {m.obs_size} "
            f"per ended env ({ended})"
        )
    _finite("final_obs", m.final_obs)


VALIDATE: dict[Kind, Callable[[Any], None]] = {  # each takes its kind's messages
    Kind.HELLO: _v_hello,
    Kind.ROLLOUT: _v_rollout,
    Kind.WEIGHTS: _v_weights,
    Kind.EPISODE_STATS: _v_episode,
    Kind.CONTROL: _v_control,
    Kind.ENV_REQUEST: _v_env_request,
    Kind.ENV_REPLY: _v_env_reply,
}


def reshape(m):
    """Gives decoded flat arrays their natural shapes (views; validation has checked the sizes)."""
    if isinstance(m, Rollout):
        t, k, d, a = m.t, m.k, m.obs_dim, m.act_dim
        m.obs = m.obs.reshape(t + 1, k, d)
        m.actions = m.actions.reshape(t, k, a)
        for f in ("behavior_logp", "selected", "kl", "rewards", "terminated", "truncated"):
            setattr(m, f, getattr(m, f).reshape(t, k))
        m.final_obs = m.final_obs.reshape(-1, d)
    elif isinstance(m, (EnvResetReply, EnvStepReply, EnvActed)):
        m.obs = m.obs.reshape(m.num_envs, m.obs_size)
        if isinstance(m, EnvActed):
            m.final_obs = m.final_obs.reshape(-1, m.obs_size) if m.obs_size else m.final_obs.reshape(0, 0)
    elif isinstance(m, Weights):
        for p in filter(None, (m.exploit, m.explore)):
            for layer in p.layers:
                layer.weight = layer.weight.reshape(layer.out_dim, layer.in_dim)
    return m


def validate(msg: Message) -> None:
    """Runs the receiver's checks on a message about to be sent (tests, debugging)."""
    VALIDATE[msg.KIND](msg)
