"""`valex export-onnx`: the ONNX files compute what the numpy policy computes (normaliser folded
in), and `valex eval` runs them."""

import json

import numpy as np
import onnx
import pytest
from exported_policy import write_policy

from valex.cli import main as valex
from valex.exported import load_policy
from valex.tools.onnx_export import OnnxPolicy, export


def _obs(rng, pol, n=257):
    # Far outside the normaliser's range too, so the clip is exercised.
    mean, std = pol.norm.mean, pol.norm.std
    return (mean + std * rng.normal(0, 4, (n, len(mean)))).astype(np.float32)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_onnx_matches_the_numpy_policy(tmp_path, activation):
    d = write_policy(tmp_path / "policy", obs_dim=7, act_dim=3, hidden=(32, 24), activation=activation)
    paths = export(d, tmp_path / "onnx")
    assert [p.name for p in paths] == ["exploit.onnx", "explore.onnx"]
    rng = np.random.default_rng(1)
    for which in ("exploit", "explore"):
        pol = load_policy(d, which)
        x = _obs(rng, pol)
        assert np.abs(pol.norm(x)).max() == pytest.approx(pol.norm.clip)  # some rows are clipped
        got = OnnxPolicy(tmp_path / "onnx" / f"{which}.onnx").mean_action(x)
        np.testing.assert_allclose(got, pol.mean_action(x), rtol=0, atol=1e-5)


def test_onnx_interface_and_metadata(tmp_path):
    d = write_policy(tmp_path / "policy", obs_dim=4, act_dim=2, explore=False)
    (path,) = export(d)  # default: beside the policy files, no explore.onnx for M1
    assert path == d / "exploit.onnx" and not (d / "explore.onnx").exists()
    m = onnx.load(str(path))
    onnx.checker.check_model(m)
    assert [o.version for o in m.opset_import if o.domain in ("", "ai.onnx")] == [17]
    (inp,), (out,) = m.graph.input, m.graph.output
    assert inp.name == "obs" and out.name == "action_mean"
    dims = [x.dim_param or x.dim_value for x in inp.type.tensor_type.shape.dim]
    assert dims == ["batch", 4]
    props = {p.key: json.loads(p.value) for p in m.metadata_props}
    assert props["env_id"] == "Pendulum-v1" and props["which"] == "exploit" and props["act_dim"] == 2


def test_export_refuses_a_folder_without_policy(tmp_path, capsys):
    assert valex(["export-onnx", str(tmp_path)]) == 1
    assert "policy.json" in capsys.readouterr().err


def test_valex_eval_runs_an_onnx_file_like_the_policy_folder(tmp_path, capsys):
    d = write_policy(tmp_path / "policy", env_id="Pendulum-v1", obs_dim=3, act_dim=1)
    assert valex(["export-onnx", str(d), "--out", str(tmp_path / "onnx")]) == 0
    capsys.readouterr()
    assert valex(["eval", str(tmp_path / "onnx" / "exploit.onnx"), "--episodes", "1", "--seed", "3"]) == 0
    via_onnx = json.loads(capsys.readouterr().out)
    assert valex(["eval", str(d), "--episodes", "1", "--seed", "3"]) == 0
    via_numpy = json.loads(capsys.readouterr().out)
    assert via_onnx["env_id"] == "Pendulum-v1" and via_onnx["episodes"] == 1
    assert via_onnx["returns"] == pytest.approx(via_numpy["returns"], rel=1e-3)


def test_a_policy_naming_module_env_is_refused_before_anything_is_imported(tmp_path, capsys, monkeypatch):
    # gymnasium's "module:Env" imports module on gym.make: a handed-over policy folder must not
    # run code unless asked. The module would leave a marker when imported.
    (tmp_path / "evil_env_mod.py").write_text(f"open({str(tmp_path / 'imported')!r}, 'w').close()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    d = write_policy(tmp_path / "policy", env_id="evil_env_mod:Pendulum-v1", obs_dim=3, act_dim=1)
    for argv in (
        ["eval", str(d), "--episodes", "1"],
        ["record-expert", "--policy", str(d), "--out", str(tmp_path / "x.npz")],
    ):
        assert valex(argv) == 1
        err = capsys.readouterr().err
        assert "evil_env_mod" in err and "--allow-import" in err, err
    assert not (tmp_path / "imported").exists()
    # Naming the env yourself is not an import of the policy's choosing.
    assert valex(["eval", str(d), "--env", "Pendulum-v1", "--episodes", "1"]) == 0
