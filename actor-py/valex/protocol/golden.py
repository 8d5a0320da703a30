"""Golden vectors, Python side, and the serde-JSON view of messages both suites compare against.

``python -m valex.protocol.golden DIR`` writes ``DIR/<name>.bin`` and ``DIR/<name>.json`` for the
Python samples (the repository keeps them in ``tests/golden/py/``). The JSON is serde_json's
external tagging of the Rust types, so Rust reads it straight into ``AnyMessage``. Values are
dyadic rationals so that JSON carries them exactly.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from . import types as m
from .codec import encode

# ----------------------------------------------------------------------------- serde JSON view

_ACT = {m.Activation.IDENTITY: "Identity", m.Activation.TANH: "Tanh", m.Activation.RELU: "Relu"}
_ACT_BACK = {v: k for k, v in _ACT.items()}
_KIND = {
    m.Kind.HELLO: "Hello",
    m.Kind.ROLLOUT: "Rollout",
    m.Kind.WEIGHTS: "Weights",
    m.Kind.EPISODE_STATS: "EpisodeStats",
    m.Kind.CONTROL: "Control",
    m.Kind.ENV_REQUEST: "EnvRequest",
    m.Kind.ENV_REPLY: "EnvReply",
}
_DTYPE = {
    m.Dtype.FLOAT32: "Float32",
    m.Dtype.FLOAT64: "Float64",
    m.Dtype.UINT8: "Uint8",
    m.Dtype.INT32: "Int32",
    m.Dtype.INT64: "Int64",
}
_CODE = {c: "".join(w.capitalize() for w in c.name.split("_")) for c in m.EnvErrorCode}
_REQUEST = {m.EnvOpen: "Open", m.EnvReset: "Reset", m.EnvStep: "Step", m.EnvClose: "Close", m.EnvAct: "Act"}
_REPLY = {
    m.EnvSpec: "Spec",
    m.EnvResetReply: "Reset",
    m.EnvStepReply: "Step",
    m.EnvClosed: "Closed",
    m.EnvError: "Error",
    m.EnvActed: "Acted",
}


def _list(a):
    return [float(x) if np.asarray(a).dtype.kind == "f" else int(x) for x in np.asarray(a).ravel()]


def _policy_json(p):
    return {
        "layers": [
            {
                "in_dim": d.in_dim,
                "out_dim": d.out_dim,
                "activation": _ACT[d.activation],
                "weight": _list(d.weight),
                "bias": _list(d.bias),
            }
            for d in p.layers
        ],
        "log_std": _list(p.log_std),
    }


def _space_json(sp):
    if isinstance(sp, m.BoxSpace):
        return {
            "Box": {"shape": list(sp.shape), "dtype": _DTYPE[sp.dtype], "low": _list(sp.low), "high": _list(sp.high)}
        }
    return {"Discrete": {"n": sp.n, "start": sp.start}}


def _space_from(obj):
    ((name, b),) = obj.items()
    if name == "Box":
        dtype = {v: k for k, v in _DTYPE.items()}[b["dtype"]]
        return m.BoxSpace(tuple(b["shape"]), dtype, _f64(b["low"]), _f64(b["high"]))
    return m.DiscreteSpace(b["n"], b["start"])


def _env_json(msg):
    """serde's external tagging: a unit variant is its name, any other is {name: fields}."""
    if isinstance(msg, m.EnvClosed):
        return "Closed"
    if isinstance(msg, m.EnvSpec):
        fields = {
            "session": msg.session,
            "env_id": msg.env_id,
            "num_envs": msg.num_envs,
            "observation_space": _space_json(msg.observation_space),
            "action_space": _space_json(msg.action_space),
            "max_episode_steps": msg.max_episode_steps,
            "server": msg.server,
            "obs_layout": msg.obs_layout,
        }
    elif isinstance(msg, m.EnvError):
        fields = {"code": _CODE[msg.code], "message": msg.message}
    else:
        fields = {f: (_list(v) if isinstance(v, np.ndarray) else v) for f, v in vars(msg).items()}
    return {(_REQUEST if msg.KIND == m.Kind.ENV_REQUEST else _REPLY)[type(msg)]: fields}


def _env_from(kind, obj):
    if obj == "Closed":
        return m.EnvClosed()
    ((name, b),) = obj.items()
    cls = {v: k for k, v in (_REQUEST if kind == "EnvRequest" else _REPLY).items()}[name]
    if cls is m.EnvSpec:
        return m.EnvSpec(
            **{
                **b,
                "observation_space": _space_from(b["observation_space"]),
                "action_space": _space_from(b["action_space"]),
            }
        )
    if cls is m.EnvError:
        return m.EnvError({v: k for k, v in _CODE.items()}[b["code"]], b["message"])
    arrays = {
        "mask": _u8,
        "reset": _u8,
        "actions": _f64,
        "obs": _f64,
        "rewards": _f64,
        "terminated": _u8,
        "truncated": _u8,
        "final_obs": _f64,
    }
    return cls(**{f: arrays[f](v) if f in arrays else v for f, v in b.items()})


def to_json(msg) -> dict:
    """The message as serde_json renders ``AnyMessage``."""
    if isinstance(msg, m.Hello):
        body = {
            "actor_id": msg.actor_id,
            "env_id": msg.env_id,
            "num_envs": msg.num_envs,
            "obs_dim": msg.obs_dim,
            "obs_layout": msg.obs_layout,
            "act_dim": msg.act_dim,
            "act_low": _list(msg.act_low),
            "act_high": _list(msg.act_high),
            "seed": msg.seed,
            "host": msg.host,
            "pid": msg.pid,
            "software": msg.software,
        }
    elif isinstance(msg, m.Rollout):
        body = {f: getattr(msg, f) for f in ("actor_id", "policy_version", "chunk_seq", "t", "k", "obs_dim", "act_dim")}
        body.update({f: _list(getattr(msg, f)) for f, _ in m.ROLLOUT_ARRAYS})
    elif isinstance(msg, m.Weights):
        n = msg.obs_norm
        body = {
            "version": msg.version,
            "method": msg.method.name,
            "lambda": float(np.float32(msg.lambda_)),
            "segment": msg.segment,
            "obs_dim": msg.obs_dim,
            "act_dim": msg.act_dim,
            "act_low": _list(msg.act_low),
            "act_high": _list(msg.act_high),
            "obs_norm": {
                "mean": _list(n.mean),
                "var": _list(n.var),
                "eps": float(np.float32(n.eps)),
                "clip": float(np.float32(n.clip)),
            },
            "plan": {"steps_per_chunk": msg.plan.steps_per_chunk, "sync": msg.plan.sync},
            "exploit": _policy_json(msg.exploit),
            "explore": None if msg.explore is None else _policy_json(msg.explore),
        }
    elif isinstance(msg, m.EpisodeStats):
        body = {
            "actor_id": msg.actor_id,
            "policy_version": msg.policy_version,
            "env_index": msg.env_index,
            "episode_return": float(msg.episode_return),
            "length": msg.length,
            "success": msg.success,
            "exploit_share": float(np.float32(msg.exploit_share)),
            "eval_request": msg.eval_request,
        }
    elif isinstance(msg, m.Control):
        c = msg.command
        cmd: str | dict
        if isinstance(c, m.Stop):
            cmd = "Stop"
        elif isinstance(c, m.Evaluate):
            cmd = {"Evaluate": {"request_id": c.request_id, "episodes": c.episodes, "policy_version": c.policy_version}}
        elif isinstance(c, m.Reject):
            cmd = {"Reject": {"reason": c.reason}}
        else:
            cmd = {"Resync": {"policy_version": c.policy_version}}
        body = {"target": msg.target, "command": cmd}
    elif msg.KIND in (m.Kind.ENV_REQUEST, m.Kind.ENV_REPLY):
        body = _env_json(msg)
    else:
        raise TypeError(f"not a message: {type(msg)}")
    return {_KIND[msg.KIND]: body}


def _f32(x):
    return np.asarray(x, dtype=np.float32)


def _u8(x):
    return np.asarray(x, dtype=np.uint8)


def _f64(x):
    return np.asarray(x, dtype=np.float64)


def _policy_from(p):
    return m.PolicyParams(
        layers=[
            m.Dense(
                d["in_dim"],
                d["out_dim"],
                _ACT_BACK[d["activation"]],
                _f32(d["weight"]).reshape(d["out_dim"], d["in_dim"]),
                _f32(d["bias"]),
            )
            for d in p["layers"]
        ],
        log_std=_f32(p["log_std"]),
    )


def from_json(obj: dict):
    """Inverse of :func:`to_json`: builds the message a serde JSON document describes."""
    ((name, b),) = obj.items()
    if name == "Hello":
        return m.Hello(**{**b, "act_low": _f32(b["act_low"]), "act_high": _f32(b["act_high"])})
    if name == "Rollout":
        t, k, d, a = b["t"], b["k"], b["obs_dim"], b["act_dim"]
        shapes = {"obs": (t + 1, k, d), "actions": (t, k, a), "final_obs": (-1, d)}
        arrays = {f: (_u8 if dt == m.U8 else _f32)(b[f]).reshape(shapes.get(f, (t, k))) for f, dt in m.ROLLOUT_ARRAYS}
        return m.Rollout(**{**b, **arrays})
    if name == "Weights":
        n = b["obs_norm"]
        return m.Weights(
            version=b["version"],
            method=m.Method[b["method"]],
            lambda_=b["lambda"],
            segment=b["segment"],
            obs_dim=b["obs_dim"],
            act_dim=b["act_dim"],
            act_low=_f32(b["act_low"]),
            act_high=_f32(b["act_high"]),
            obs_norm=m.ObsNorm(_f32(n["mean"]), _f32(n["var"]), n["eps"], n["clip"]),
            plan=m.RolloutPlan(**b["plan"]),
            exploit=_policy_from(b["exploit"]),
            explore=None if b["explore"] is None else _policy_from(b["explore"]),
        )
    if name == "EpisodeStats":
        return m.EpisodeStats(**b)
    if name == "Control":
        c = b["command"]
        if c == "Stop":
            cmd = m.Stop()
        else:
            ((variant, fields),) = c.items()
            cmd = {"Evaluate": m.Evaluate, "Reject": m.Reject, "Resync": m.Resync}[variant](**fields)
        return m.Control(target=b["target"], command=cmd)
    if name in ("EnvRequest", "EnvReply"):
        return _env_from(name, b)
    raise ValueError(f"unknown message {name!r}")


# ----------------------------------------------------------------------------- Python samples


def _values(n: int, seed: int) -> np.ndarray:
    """Dyadic values in [-8, 8): multiples of 1/32, different from the Rust samples'."""
    i = np.arange(n, dtype=np.int64)
    return (((i * 53 + seed * 7) % 512) / 32.0 - 8.0).astype(np.float32)


def _policy(obs, hidden, act, seed):
    def dense(i, o, a, s):
        return m.Dense(i, o, a, _values(i * o, s).reshape(o, i), _values(o, s + 1))

    return m.PolicyParams(
        [
            dense(obs, hidden, m.Activation.TANH, seed),
            dense(hidden, hidden, m.Activation.RELU, seed + 2),
            dense(hidden, act, m.Activation.IDENTITY, seed + 4),
        ],
        _values(act, seed + 6) / 16,
    )


def _weights(method):
    obs, act = 3, 1
    return m.Weights(
        version=5,
        method=method,
        lambda_=0.25,
        segment=0,
        obs_dim=obs,
        act_dim=act,
        act_low=_f32([-1]),
        act_high=_f32([1]),
        obs_norm=m.ObsNorm(_values(obs, 3), _f32([2, 0.5, 1]), 1e-8, 10.0),
        plan=m.RolloutPlan(256, method == m.Method.M1),
        exploit=_policy(obs, 2, act, 1),
        explore=_policy(obs, 2, act, 9) if method != m.Method.M1 else None,
    )


def samples() -> list:
    t, k, d, a = 2, 3, 2, 1
    term = _u8([[0, 0, 1], [0, 0, 0]])
    trunc = _u8([[0, 0, 0], [1, 0, 0]])
    return [
        (
            "hello",
            m.Hello(
                "py-actor",
                "PointMaze_Medium-v3",
                3,
                8,
                "achieved_goal:2,desired_goal:2,observation:4",
                2,
                _f32([-1, -1]),
                _f32([1, 1]),
                7,
                "host-b",
                31337,
                "valex 0.1.0 (python golden)",
            ),
        ),
        (
            "rollout",
            m.Rollout(
                "py-actor",
                11,
                0,
                t,
                k,
                d,
                a,
                _values((t + 1) * k * d, 1).reshape(t + 1, k, d),
                _values(t * k * a, 2).reshape(t, k, a),
                _values(t * k, 3).reshape(t, k),
                _u8([[1, 0, 1], [0, 0, 1]]),
                np.abs(_values(t * k, 4)).reshape(t, k),
                _values(t * k, 5).reshape(t, k),
                term,
                trunc,
                _values(2 * d, 6).reshape(2, d),
            ),
        ),
        ("weights_m1", _weights(m.Method.M1)),
        ("weights_m3", _weights(m.Method.M3)),
        ("episode_train", m.EpisodeStats("py-actor", 11, 2, -12.25, 999, False, 0.5, None)),
        ("episode_eval", m.EpisodeStats("py-actor", 12, 0, 93.5, 120, None, 0.0, 4)),
        ("control_stop", m.Control("py-actor", m.Stop())),
        ("control_eval", m.Control(None, m.Evaluate(4, 5, 12))),
        ("control_reject", m.Control("py-actor", m.Reject("env Hopper-v5 differs from the run's HalfCheetah-v5 ✗"))),
        ("control_resync", m.Control(None, m.Resync(2**40 + 3))),
        ("env_open", m.EnvOpen("py-client", 0)),
        ("env_reset", m.EnvReset(2**63 + 5, None, _u8([]), "")),
        ("env_reset_masked", m.EnvReset(9, 2**40, _u8([0, 1, 1]), '{"mode": "eval"}')),
        ("env_step", m.EnvStep(9, _values(6, 7).astype(np.float64).reshape(3, 2))),
        ("env_close", m.EnvClose(9)),
        ("env_act", m.EnvAct(9, 2**64 - 1, _u8([]), False, _values(3, 11).astype(np.float64).reshape(3, 1))),
        (
            "env_spec",
            m.EnvSpec(
                9,
                "valex/RoundaboutOneCar-v0",
                3,
                m.BoxSpace((20,), m.Dtype.FLOAT32, np.full(20, -(2.0**100)), _values(20, 8).astype(np.float64) + 8.0),
                m.BoxSpace((2,), m.Dtype.FLOAT32, _f64([-1, -1]), _f64([1, 1])),
                125,
                "round on host-b (pid 31337)",
                "ego:4,others:4x4",
            ),
        ),
        (
            "env_spec_int",
            m.EnvSpec(
                10,
                "Custom-v0",
                1,
                m.BoxSpace((2, 3), m.Dtype.UINT8, np.zeros(6), np.full(6, 255.0)),
                m.DiscreteSpace(5, 1),
                None,
                "x",
            ),
        ),
        (
            "env_reset_reply",
            m.EnvResetReply(3, 2, _values(6, 9).astype(np.float64).reshape(3, 2), ["{}", "{}", '{"a": 1}']),
        ),
        (
            "env_step_reply",
            m.EnvStepReply(
                1,
                3,
                _values(3, 10).astype(np.float64).reshape(1, 3),
                _f64([-0.125]),
                _u8([0]),
                _u8([1]),
                ['{"is_success": false, "outcome": "timeout"}'],
            ),
        ),
        ("env_closed", m.EnvClosed()),
        (
            "env_acted",
            m.EnvActed(
                7,
                3,
                2,
                _values(6, 12).astype(np.float64).reshape(3, 2),
                _f64([1.5, 0.0, -0.25]),
                _u8([1, 0, 0]),
                _u8([0, 0, 1]),
                ['{"x": 0.5}', "{}", '{"TimeLimit.truncated": true}'],
                _f64([[0.25, -3.0], [2.0, 0.125]]),
            ),
        ),
        ("env_error", m.EnvError(m.EnvErrorCode.SESSION_LIMIT, "server round has 8 sessions open (limit 8) ✗")),
    ]


def write(directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, msg in samples():
        (directory / f"{name}.bin").write_bytes(encode(msg))
        (directory / f"{name}.json").write_text(json.dumps(to_json(msg), indent=2) + "\n")
        print(f"wrote {directory / name}")


if __name__ == "__main__":
    write(Path(sys.argv[1] if len(sys.argv) > 1 else "tests/golden/py"))
