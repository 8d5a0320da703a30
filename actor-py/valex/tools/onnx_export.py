"""``valex export-onnx``: an exported policy (``runs/<name>/policy``, docs/design.md §5) as ONNX
files that run without valex — in onnxruntime, a C++ or browser runtime, an embedded target.

Each file is the deterministic policy end to end: the observation normaliser folded in
(``clip((obs − mean) / sqrt(var + eps), −clip, clip)``, docs/design.md §2) and then the MLP with
its activations; input ``obs`` float32 ``[batch, obs_dim]`` (raw observations), output
``action_mean`` ``[batch, act_dim]``, not clipped to the action bounds (as
``ExportedPolicy.mean_action``; the bounds and log σ are in the metadata). Built with the ``onnx``
helper API, opset 17, so no deep-learning framework is needed to write it. ``exploit.onnx`` is πi;
``explore.onnx`` (πe) is written when the run has one (M2/M3).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..envs import EnvSpec
from ..exported import POLICIES, load_policy

OPSET = 17
IR_VERSION = 8  # the IR of opset 17: runtimes of that generation accept the file
INPUT, OUTPUT = "obs", "action_mean"


def build_model(pol):
    """The ONNX model of one :class:`valex.exported.ExportedPolicy`."""
    from onnx import TensorProto, helper, numpy_helper

    f32 = np.float32
    norm = pol.norm
    inits = [
        numpy_helper.from_array(np.asarray(norm.mean, f32), "obs_mean"),
        numpy_helper.from_array(np.asarray(norm.std, f32), "obs_std"),  # sqrt(var + eps) in float32, as numpy
        numpy_helper.from_array(np.asarray(-norm.clip, f32).reshape(()), "clip_low"),
        numpy_helper.from_array(np.asarray(norm.clip, f32).reshape(()), "clip_high"),
    ]
    nodes = [
        helper.make_node("Sub", [INPUT, "obs_mean"], ["centred"]),
        helper.make_node("Div", ["centred", "obs_std"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "clip_low", "clip_high"], ["x0"]),
    ]
    x = "x0"
    layers = pol.pi.mlp.layers
    for i, (wt, b, act) in enumerate(layers):
        inits += [
            numpy_helper.from_array(np.ascontiguousarray(wt, f32), f"policy.{i}.weight_t"),
            numpy_helper.from_array(np.asarray(b, f32), f"policy.{i}.bias"),
        ]
        last = i == len(layers) - 1
        name = act.name.lower()
        pre = OUTPUT if last and name == "identity" else f"h{i}_pre"
        # MatMul then Add, the order of numpy's ``x @ Wᵀ + b`` (valex.policy.Mlp).
        nodes += [
            helper.make_node("MatMul", [x, f"policy.{i}.weight_t"], [f"h{i}_mm"]),
            helper.make_node("Add", [f"h{i}_mm", f"policy.{i}.bias"], [pre]),
        ]
        out = OUTPUT if last else f"h{i}"
        if name == "tanh":
            nodes.append(helper.make_node("Tanh", [pre], [out]))
        elif name == "relu":
            nodes.append(helper.make_node("Relu", [pre], [out]))
        elif pre != out:
            nodes.append(helper.make_node("Identity", [pre], [out]))
        x = out
    spec, meta = pol.spec, pol.meta
    graph = helper.make_graph(
        nodes,
        f"valex_{pol.which}",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["batch", spec.obs_dim])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["batch", spec.act_dim])],
        inits,
    )
    model = helper.make_model(
        graph,
        producer_name="valex export-onnx",
        opset_imports=[helper.make_opsetid("", OPSET)],
        doc_string=f"valex {pol.which} policy ({'πi' if pol.which == 'exploit' else 'πe'}) of a "
        f"{meta.get('method')} run on {pol.env_id}: raw observation -> mean action",
    )
    model.ir_version = IR_VERSION
    props = {
        "valex_format": "valex-onnx-v1",
        "which": pol.which,
        "env_id": pol.env_id,
        "method": meta.get("method"),
        "version": meta.get("version"),
        "global_step": meta.get("global_step"),
        "obs_dim": spec.obs_dim,
        "act_dim": spec.act_dim,
        "act_low": spec.act_low.tolist(),
        "act_high": spec.act_high.tolist(),
        "log_std": np.asarray(pol.pi.log_std, f32).tolist(),
    }
    helper.set_model_props(model, {k: json.dumps(v) for k, v in props.items()})
    return model


def export(policy_dir, out_dir=None) -> list:
    """Writes ``exploit.onnx`` (and ``explore.onnx`` for M2/M3) into ``out_dir`` (default: the
    policy folder); returns the paths written."""
    import onnx

    policy_dir = Path(policy_dir)
    out = Path(out_dir) if out_dir else policy_dir
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads((policy_dir / "policy.json").read_text()) if (policy_dir / "policy.json").exists() else {}
    written = []
    for which in POLICIES:
        if which == "explore" and meta.get("explore_activations") is None:
            continue
        model = build_model(load_policy(policy_dir, which))
        onnx.checker.check_model(model, full_check=True)
        path = out / f"{which}.onnx"
        onnx.save(model, str(path))
        written.append(path)
    return written


class OnnxPolicy:
    """An exported ONNX file run by onnxruntime, with what :class:`valex.evaluation.Evaluator`
    needs (``env_id``, ``spec``, ``mean_action``): ``valex eval policy.onnx``."""

    def __init__(self, path):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path} not found")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1  # a policy this small gains nothing from threads
        self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        props = {k: json.loads(v) for k, v in self.session.get_modelmeta().custom_metadata_map.items()}
        if props.get("valex_format") != "valex-onnx-v1":
            raise ValueError(f"{self.path}: not written by valex export-onnx (no valex_format metadata)")
        self.meta = props
        self.which, self.env_id = props["which"], props["env_id"]
        self.spec = EnvSpec(
            props["obs_dim"],
            props["act_dim"],
            np.asarray(props["act_low"], np.float32),
            np.asarray(props["act_high"], np.float32),
        )

    def mean_action(self, obs_raw: np.ndarray) -> np.ndarray:
        x = np.asarray(obs_raw, np.float32).reshape(-1, self.spec.obs_dim)
        return self.session.run([OUTPUT], {INPUT: x})[0]


def add_parser(sub) -> None:
    ap = sub.add_parser(
        "export-onnx",
        help="write an exported policy as ONNX (exploit.onnx, explore.onnx)",
        description=__doc__.split("\n\n")[0],
    )
    ap.add_argument("policy", help="policy folder written by valex-learner (runs/<name>/policy)")
    ap.add_argument("--out", help="folder for the .onnx files (default: the policy folder)")
    ap.set_defaults(func=main)


def main(args) -> int:
    try:
        for path in export(args.policy, args.out):
            print(path)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0
