"""An env that returns one bad number, for bench/ops/poison.py: ``gym.make("poison_env:Poison-v0")``
(gymnasium imports this module by name, in each actor process). Configured by environment
variables, which local actors inherit from the learner:

- ``POISON_BASE``: the env wrapped (default Hopper-v5);
- ``POISON_STREAM``: ``observation`` (obs[0] of one step), ``reward`` (one step's reward),
  ``behavior_logp`` (one value of one chunk, written into the Rollout as the actor encodes it: a
  crafted chunk, since no env returns it) or ``none``;
- ``POISON_VALUE``: the value, e.g. ``1e25`` or ``nan``;
- ``POISON_STEP``: the env step of this process at which it is injected, once per process (so the
  evaluation episodes after training are clean);
- ``POISON_REPEAT=1``: inject at every step from POISON_STEP on (a broken env, which must stop the
  run) instead of once;
- ``POISON_LOG``: a file the injection's unix time is appended to.

A non-finite action (the policy's answer to a NaN observation) steps the base env with zeros, as
MuJoCo resets a diverged state: the bad number is one value, not a broken simulation.
"""

import os
import time

import gymnasium as gym
import numpy as np

_state = {"steps": 0, "done": False}


def _cfg():
    e = os.environ
    return e.get("POISON_STREAM", "none"), float(e.get("POISON_VALUE", "nan")), int(e.get("POISON_STEP", "3000"))


def _fire() -> bool:
    """Whether this step is the one: once per process at POISON_STEP, or every step from it on."""
    _state["steps"] += 1
    if _state["done"] or _state["steps"] < _cfg()[2]:
        return False
    _state["done"] = os.environ.get("POISON_REPEAT") != "1"
    if os.environ.get("POISON_LOG") and _state["steps"] == _cfg()[2]:
        with open(os.environ["POISON_LOG"], "a") as f:
            f.write(f"{time.time():.3f}\n")
    return True


class Poison(gym.Wrapper):
    def __init__(self):
        super().__init__(gym.make(os.environ.get("POISON_BASE", "Hopper-v5")))

    def step(self, action):
        action = np.asarray(action)
        if not np.all(np.isfinite(action)):
            action = np.zeros_like(action)
        obs, reward, term, trunc, info = self.env.step(action)
        stream, value, _ = _cfg()
        if stream in ("observation", "reward", "behavior_logp") and _fire():
            if stream == "observation":
                obs = np.array(obs, np.float64)
                obs[0] = value
            elif stream == "reward":
                reward = value
            else:
                _state["logp_due"] = value
        return obs, reward, term, trunc, info


def _patch_encode() -> None:
    """Writes the due behaviour log-prob into the next Rollout the actor encodes."""
    import valex.protocol as p

    encode = p.encode

    def poisoned(msg):
        if isinstance(msg, p.Rollout) and "logp_due" in _state:
            msg.behavior_logp = np.array(msg.behavior_logp, np.float32)
            msg.behavior_logp.flat[0] = _state.pop("logp_due")
        return encode(msg)

    p.encode = poisoned


if _cfg()[0] == "behavior_logp":
    _patch_encode()

gym.register("Poison-v0", entry_point=Poison)
