"""Writes a policy folder in the learner's export format (docs/design.md §5: policy.json +
safetensors, read by valex.exported), so tests need no training run to get one."""

import json
import struct
from pathlib import Path

import numpy as np


def write_safetensors(path: Path, tensors: dict) -> None:
    """u64 little-endian header length, JSON header (dtype, shape, byte range), then F32 bytes."""
    header, blobs, offset = {}, [], 0
    for name, arr in tensors.items():
        b = np.ascontiguousarray(arr, "<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(np.shape(arr)), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    head = json.dumps(header).encode()
    head += b" " * (-len(head) % 8)
    Path(path).write_bytes(struct.pack("<Q", len(head)) + head + b"".join(blobs))


def _net(rng, sizes: list) -> dict:
    t = {}
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        t[f"policy.{i}.weight"] = rng.normal(0, 1 / np.sqrt(n_in), (n_out, n_in)).astype(np.float32)
        t[f"policy.{i}.bias"] = rng.normal(0, 0.1, n_out).astype(np.float32)
    t["policy.log_std"] = rng.normal(-0.5, 0.2, sizes[-1]).astype(np.float32)
    return t


def write_policy(
    directory,
    env_id="Pendulum-v1",
    obs_dim=3,
    act_dim=1,
    hidden=(16, 16),
    activation="tanh",
    explore=True,
    act_low=-2.0,
    act_high=2.0,
    seed=0,
) -> Path:
    """A random M1 (``explore=False``) or M2 policy folder; the normaliser has non-trivial mean
    and variance so folding it into another format is actually checked."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sizes = [obs_dim, *hidden, act_dim]
    acts = [activation] * len(hidden) + ["identity"]
    write_safetensors(d / "exploit.safetensors", _net(rng, sizes))
    if explore:
        write_safetensors(d / "explore.safetensors", _net(rng, sizes))
    meta = {
        "format": "valex-policy-v1",
        "env_id": env_id,
        "method": "M2" if explore else "M1",
        "lambda": 0.01,
        "version": 7,
        "global_step": 14336,
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "act_low": [act_low] * act_dim,
        "act_high": [act_high] * act_dim,
        "obs_mean": rng.normal(0, 1, obs_dim).tolist(),
        "obs_var": rng.uniform(0.05, 4, obs_dim).tolist(),
        "obs_eps": 1e-8,
        "obs_clip": 5.0,
        "activations": acts,
    }
    if explore:
        meta["explore_activations"] = acts
    (d / "policy.json").write_text(json.dumps(meta, indent=2))
    return d
