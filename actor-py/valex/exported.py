"""Policies the learner exported (``runs/<name>/policy/``), loaded without the learner.

``policy.json`` describes the policy (format ``valex-policy-v1``: env id, spaces, observation
normaliser, layer activations); ``exploit.safetensors`` holds πi's tensors
``policy.{i}.weight`` (out, in), ``policy.{i}.bias``, ``policy.log_std`` (and the value net,
unused here); M2/M3 runs add ``explore.safetensors`` (πe, same names) and
``explore_activations``. safetensors is a u64 little-endian header length, a JSON header naming each
tensor's dtype, shape and byte range, then the bytes; read directly with numpy.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .envs import EnvSpec
from .policy import Gaussian, Normalizer
from .protocol import Activation, Dense, ObsNorm, PolicyParams

FORMAT = "valex-policy-v1"
_ACT = {"identity": Activation.IDENTITY, "tanh": Activation.TANH, "relu": Activation.RELU}


def read_safetensors(path: Path) -> dict:
    """All tensors of a safetensors file as float32 arrays (only F32 is written by valex)."""
    raw = Path(path).read_bytes()
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack_from("<Q", raw)
    if 8 + n > len(raw):
        raise ValueError(f"{path}: header length {n} overruns the file")
    header = json.loads(raw[8 : 8 + n])
    header.pop("__metadata__", None)
    data = memoryview(raw)[8 + n :]
    out = {}
    for name, t in header.items():
        if t["dtype"] != "F32":
            raise ValueError(f"{path}: tensor {name} is {t['dtype']}, expected F32")
        begin, end = t["data_offsets"]
        shape = tuple(t["shape"])
        if not 0 <= begin <= end <= len(data) or end - begin != 4 * int(np.prod(shape, dtype=np.int64)):
            raise ValueError(f"{path}: tensor {name} has inconsistent offsets {begin}..{end} for shape {shape}")
        out[name] = np.frombuffer(data[begin:end], "<f4").reshape(shape)
    return out


POLICIES = ("exploit", "explore")


class ExportedPolicy:
    """πi (or, with ``which="explore"``, πe of an M2/M3 run) with its observation normaliser:
    ``mean_action`` is the deterministic action."""

    def __init__(self, directory, which: str = "exploit"):
        d = Path(directory)
        meta_path = d / "policy.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path} not found: is {d} a valex policy folder (runs/<name>/policy)?")
        self.meta = meta = json.loads(meta_path.read_text())
        if meta.get("format") != FORMAT:
            raise ValueError(f"{meta_path}: format {meta.get('format')!r}, this valex reads {FORMAT!r}")
        if which not in POLICIES:
            raise ValueError(f"policy {which!r}: choose one of {', '.join(POLICIES)}")
        activations = meta["activations"] if which == "exploit" else meta.get("explore_activations")
        if activations is None:
            raise ValueError(f"{d} holds no exploration policy (method {meta.get('method')}; πe exists for M2 and M3)")
        self.which = which
        t = read_safetensors(d / f"{which}.safetensors")
        layers = []
        for i, act in enumerate(activations):
            w, b = t[f"policy.{i}.weight"], t[f"policy.{i}.bias"]
            layers.append(Dense(w.shape[1], w.shape[0], _ACT[act], w, b))
        self.env_id = meta["env_id"]
        self.spec = EnvSpec(
            meta["obs_dim"],
            meta["act_dim"],
            np.asarray(meta["act_low"], np.float32),
            np.asarray(meta["act_high"], np.float32),
            meta.get("obs_layout", ""),  # policy.json omits it for a Box
        )
        if layers[0].in_dim != self.spec.obs_dim or layers[-1].out_dim != self.spec.act_dim:
            raise ValueError(f"{d}: tensors do not match obs_dim {self.spec.obs_dim} / act_dim {self.spec.act_dim}")
        self.norm = Normalizer(
            ObsNorm(
                np.asarray(meta["obs_mean"], np.float32),
                np.asarray(meta["obs_var"], np.float32),
                meta["obs_eps"],
                meta["obs_clip"],
            )
        )
        self.pi = Gaussian(PolicyParams(layers, t["policy.log_std"]))

    def mean_action(self, obs_raw: np.ndarray) -> np.ndarray:
        return self.pi.mean(self.norm(np.asarray(obs_raw, np.float32)))

    def act(self, obs_raw: np.ndarray) -> np.ndarray:
        """Deterministic action for one observation or a batch, clipped to the bounds."""
        x = np.asarray(obs_raw, np.float32)
        a = self.mean_action(x.reshape(-1, self.spec.obs_dim))
        a = np.clip(a, self.spec.act_low, self.spec.act_high)
        return a[0] if x.ndim == 1 else a


def load_policy(directory, which: str = "exploit") -> ExportedPolicy:
    return ExportedPolicy(directory, which)
