"""Expert demonstrations for GAIL (docs/design.md §2 "GAIL", §5): one ``.npz`` file per dataset.

The learner is Rust and reads the file with the npyz crate, so the format is deliberately plain:
``np.savez`` (uncompressed; npyz reads stored zip members without a deflate dependency), explicit
little-endian dtypes, and the metadata as UTF-8 JSON bytes in a ``uint8`` array rather than a
pickled object (npyz cannot unpickle, and ``allow_pickle`` would be a code-execution hole).

Arrays (N transitions, E episodes, D = obs dim, A = action dim)::

    obs             (N, D) <f4   observation before the action
    actions         (N, A) <f4   the action as emitted to env.step, within the action bounds
    next_obs        (N, D) <f4   the true next observation (the final one at an episode's end,
                                 never the next episode's reset observation)
    episode_starts  (N,)   |u1   1 on the first transition of each episode
    returns         (E,)   <f4   undiscounted return of each kept episode
    metadata        (M,)   |u1   JSON {"format": "valex-demos-v1", "env_id", "source", "episodes",
                                 "success_rate", "kept": "success" | "all"}

``episodes`` and ``success_rate`` describe the expert's whole run (before filtering); ``kept`` says
whether unsuccessful episodes were dropped; the file holds ``len(returns)`` episodes.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "valex-demos-v1"
KEYS = ("obs", "actions", "next_obs", "episode_starts", "returns", "metadata")
META_KEYS = ("format", "env_id", "source", "episodes", "success_rate", "kept")


@dataclass
class Demos:
    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    episode_starts: np.ndarray
    returns: np.ndarray
    metadata: dict = field(default_factory=dict)

    @property
    def env_id(self) -> str:
        return self.metadata["env_id"]

    def __len__(self) -> int:
        return len(self.obs)


class DemoWriter:
    """Collects whole episodes; :meth:`add_episode` keeps or drops one at its end."""

    def __init__(self):
        self._obs, self._act, self._next, self._starts, self._returns = [], [], [], [], []

    def add_episode(self, obs, actions, next_obs, ret: float) -> None:
        obs, actions, next_obs = (np.asarray(x, np.float32) for x in (obs, actions, next_obs))
        n = len(obs)
        if n == 0 or len(actions) != n or len(next_obs) != n:
            raise ValueError(f"episode arrays disagree or are empty: {len(obs)}, {len(actions)}, {len(next_obs)}")
        starts = np.zeros(n, np.uint8)
        starts[0] = 1
        self._obs.append(obs), self._act.append(actions), self._next.append(next_obs), self._starts.append(starts)
        self._returns.append(float(ret))

    @property
    def episodes(self) -> int:
        return len(self._returns)

    @property
    def transitions(self) -> int:
        return sum(len(o) for o in self._obs)

    def save(self, path, *, env_id: str, source: str, episodes: int, success_rate: float | None, kept: str) -> Path:
        if not self._obs:
            raise ValueError("no episode to save (with --keep success, did the expert never succeed?)")
        return save_demos(
            path,
            Demos(
                np.concatenate(self._obs),
                np.concatenate(self._act),
                np.concatenate(self._next),
                np.concatenate(self._starts),
                np.asarray(self._returns, np.float32),
                {
                    "env_id": env_id,
                    "source": source,
                    "episodes": int(episodes),
                    "success_rate": None if success_rate is None else float(success_rate),
                    "kept": kept,
                },
            ),
        )


def save_demos(path, demos: Demos) -> Path:
    """Writes ``demos`` (validated first) to ``path``, creating its parent folder; the write goes to
    a temporary name then is renamed, so a crash never leaves half a file under the real name."""
    meta = {"format": FORMAT, **{k: v for k, v in demos.metadata.items() if k != "format"}}
    arrays = {
        "obs": np.ascontiguousarray(demos.obs, "<f4"),
        "actions": np.ascontiguousarray(demos.actions, "<f4"),
        "next_obs": np.ascontiguousarray(demos.next_obs, "<f4"),
        "episode_starts": np.ascontiguousarray(demos.episode_starts, "|u1"),
        "returns": np.ascontiguousarray(demos.returns, "<f4"),
        "metadata": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), "|u1"),
    }
    _validate(arrays, meta, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(path)
    return path


def load_demos(path, env_id: str | None = None) -> Demos:
    """Reads and checks a demonstrations file: every key present, dtypes and shapes consistent,
    values finite, episodes well delimited; with ``env_id``, that the file was made for it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such demonstrations file")
    with open(path, "rb") as f:
        if f.read(4) != b"PK\x03\x04":
            raise ValueError(f"{path}: not a readable .npz file (no zip header)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise ValueError(
                    f"{path}: not a valex demonstrations file: missing {', '.join(missing)} "
                    f"(has {', '.join(z.files) or 'nothing'})"
                )
            arrays = {k: z[k] for k in KEYS}
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npz file: {e}") from None
    meta = arrays["metadata"]
    if meta.dtype != np.uint8 or meta.ndim != 1:
        raise ValueError(f"{path}: metadata must be a 1-D uint8 array of UTF-8 JSON, got {meta.dtype} {meta.shape}")
    try:
        meta = json.loads(meta.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: metadata is not UTF-8 JSON: {e}") from None
    _validate(arrays, meta, str(path))
    if env_id is not None and meta["env_id"] != env_id:
        raise ValueError(f"{path}: demonstrations are for {meta['env_id']!r}, not {env_id!r}")
    return Demos(
        arrays["obs"], arrays["actions"], arrays["next_obs"], arrays["episode_starts"], arrays["returns"], meta
    )


def _validate(a: dict, meta: dict, where: str) -> None:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(
            f"{where}: metadata format {meta.get('format') if isinstance(meta, dict) else meta!r}, "
            f"this valex reads {FORMAT!r}"
        )
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise ValueError(f"{where}: metadata lacks {', '.join(missing)}")
    if meta["kept"] not in ("success", "all"):
        raise ValueError(f"{where}: metadata kept={meta['kept']!r}, expected 'success' or 'all'")
    obs, act, nxt, starts, rets = (a[k] for k in KEYS[:5])
    for name, arr, kind in (
        ("obs", obs, "f"),
        ("actions", act, "f"),
        ("next_obs", nxt, "f"),
        ("episode_starts", starts, "u"),
        ("returns", rets, "f"),
    ):
        want = np.dtype("<f4") if kind == "f" else np.dtype("|u1")
        if arr.dtype != want:
            raise ValueError(f"{where}: {name} has dtype {arr.dtype}, expected {want.str}")
    if obs.ndim != 2 or act.ndim != 2:
        raise ValueError(f"{where}: obs and actions must be 2-D (N, D) and (N, A), got {obs.shape} and {act.shape}")
    n = len(obs)
    if n == 0:
        raise ValueError(f"{where}: no transitions")
    if act.shape[0] != n or nxt.shape != obs.shape or starts.shape != (n,):
        raise ValueError(
            f"{where}: shapes disagree: obs {obs.shape}, actions {act.shape}, next_obs {nxt.shape}, "
            f"episode_starts {starts.shape}"
        )
    for name, arr in (("obs", obs), ("actions", act), ("next_obs", nxt), ("returns", rets)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{where}: {name} holds {int(np.sum(~np.isfinite(arr)))} non-finite values")
    if starts[0] != 1 or not np.all((starts == 0) | (starts == 1)):
        raise ValueError(f"{where}: episode_starts must be 0/1 and start with 1")
    if rets.shape != (int(starts.sum()),):
        raise ValueError(f"{where}: returns {rets.shape} for {int(starts.sum())} episodes (episode_starts)")
