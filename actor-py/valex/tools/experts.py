"""Running an expert to make demonstrations (``valex record-expert``, docs/design.md §6).

Two kinds of expert, both emitting the action the agent would (inside the action bounds): the
roundabout autopilot, which reads the simulator's state, and a policy exported by the learner
(its deterministic mean action), which is how a MuJoCo expert is made — a trained M1 run.
Where the env reports ``info["is_success"]`` (or the mazes' ``info["success"]``) only successful
episodes are kept by default (GAIL should imitate what works); MuJoCo has no success, so every
episode is kept and the returns say how good the expert was.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from .. import ROUNDABOUT_IDS
from ..demos import DemoWriter
from ..envs import make_env, success


@dataclass
class RecordStats:
    env_id: str
    source: str
    episodes: int
    successes: int | None  # None: the env does not report success
    kept: str
    kept_episodes: int
    transitions: int
    returns: list
    seconds: float

    @property
    def success_rate(self) -> float | None:
        return None if self.successes is None else self.successes / self.episodes


def make_expert(env_id: str, env, policy_dir: str | None = None, yield_: bool = True):
    """``(act, source)``: ``act(env, obs) -> action`` and a label for the metadata; ``env`` is the
    environment the expert will drive (a policy must fit its spaces)."""
    if policy_dir is None:
        _check_autopilot(env_id)
        from ..scenarios.autopilot import Autopilot

        autopilot = Autopilot(yield_=yield_)
        return (lambda env, obs: autopilot(env)), ("autopilot" if yield_ else "autopilot-no-yield")
    if not yield_:
        raise ValueError("--no-yield applies to the autopilot, not to --policy")
    from ..exported import load_policy

    pol = load_policy(policy_dir)
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    if (pol.spec.obs_dim, pol.spec.act_dim) != (obs_dim, act_dim):
        raise ValueError(
            f"{policy_dir}: policy obs/act dims {pol.spec.obs_dim}/{pol.spec.act_dim} do not fit "
            f"{env_id} ({obs_dim}/{act_dim}); it was trained on {pol.env_id}"
        )
    return (lambda env, obs: pol.act(obs)), f"policy:{policy_dir}"


def record(
    env_id: str,
    episodes: int,
    out,
    *,
    seed: int = 0,
    keep: str | None = None,
    policy_dir: str | None = None,
    yield_: bool = True,
    progress: bool = True,
) -> RecordStats:
    """Runs ``episodes`` expert episodes (episode i reset with ``seed + i``) and writes the kept
    ones to ``out``. ``keep``: "success", "all", or None for "success" where the env reports it."""
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    if keep not in (None, "success", "all"):
        raise ValueError(f"--keep {keep!r}: choose success or all")
    if policy_dir is None:
        _check_autopilot(env_id)  # before making (and importing) the env
    env = make_env(env_id)
    try:
        act, source = make_expert(env_id, env, policy_dir, yield_)
    except Exception:
        env.close()
        raise
    low, high = env.action_space.low, env.action_space.high
    writer, returns, successes, reports_success = DemoWriter(), [], 0, None
    bar = _Progress(episodes, env_id) if progress else None
    t0 = time.perf_counter()
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            o, a, nx, ret = [], [], [], 0.0
            while True:
                action = np.clip(np.asarray(act(env, obs), np.float32), low, high)
                nobs, r, term, trunc, info = env.step(action)
                o.append(obs), a.append(action), nx.append(nobs)
                ret += float(r)
                obs = nobs
                if term or trunc:
                    break
            if reports_success is None:
                reports_success = success(info) is not None
                if keep is None:
                    keep = "success" if reports_success else "all"
                elif keep == "success" and not reports_success:
                    raise ValueError(
                        f"{env_id} does not report info['is_success'] (nor info['success']): use --keep all"
                    )
            ok = bool(success(info))
            successes += ok
            returns.append(ret)
            if keep == "all" or ok:
                writer.add_episode(o, a, nx, ret)
            if bar:
                bar.update(ep + 1, successes if reports_success else None)
    finally:
        if bar:
            bar.close()
        env.close()
    rate = successes / episodes if reports_success else None
    writer.save(out, env_id=env_id, source=source, episodes=episodes, success_rate=rate, kept=keep)
    return RecordStats(
        env_id,
        source,
        episodes,
        successes if reports_success else None,
        keep,
        writer.episodes,
        writer.transitions,
        returns,
        time.perf_counter() - t0,
    )


def _check_autopilot(env_id: str) -> None:
    if env_id not in ROUNDABOUT_IDS:
        raise ValueError(
            f"the autopilot drives only {', '.join(ROUNDABOUT_IDS)}; for {env_id} pass "
            "--policy runs/<run>/policy (an exported learner policy)"
        )


class _Progress:
    """One line on stderr: redrawn in place on a terminal, every 10 % otherwise (log files).
    tqdm is not a dependency of valex, and this is all a record run needs."""

    def __init__(self, total: int, label: str):
        self.total, self.label, self.tty = total, label, sys.stderr.isatty()
        self.t0 = self._last = time.perf_counter()
        self._next_pct = 10

    def update(self, done: int, successes: int | None) -> None:
        now = time.perf_counter()
        pct = 100 * done // self.total
        if self.tty and now - self._last < 0.2 and done < self.total:
            return
        if not self.tty and pct < self._next_pct and done < self.total:
            return
        self._last, self._next_pct = now, pct // 10 * 10 + 10
        rate = done / max(now - self.t0, 1e-9)
        ok = "" if successes is None else f"  success {successes}/{done} ({100 * successes / done:.1f} %)"
        eta = (self.total - done) / max(rate, 1e-9)
        line = f"{self.label}: {done}/{self.total} episodes ({pct} %){ok}  {rate:.1f} ep/s  eta {eta:.0f} s"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr, flush=True)
