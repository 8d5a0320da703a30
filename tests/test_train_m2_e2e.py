"""End to end on loopback with M2: πi and πe, the ICM and the Policy Selector in the learner,
local Python actors acting with the selector (MountainCarContinuous-v0)."""

import json

import numpy as np
from test_train_e2e import CONFIGS, metrics, train, untimed

from valex.exported import load_policy

CFG = CONFIGS / "mountaincar-m2-short.toml"


def test_m2_short_run_reports_every_component_and_exports_both_policies(learner_bin, tmp_path):
    r = train(learner_bin, CFG, tmp_path / "a")
    assert "training M2 on MountainCarContinuous-v0" in r.stderr and "final evaluation" in r.stdout
    rows = metrics(tmp_path / "a")
    assert [x["iteration"] for x in rows] == list(range(1, 9)) and rows[-1]["global_step"] == 8192
    for key in (
        "selector/exploit_share",
        "selector/kl_mean",
        "selector/kl_p90",
        "selector/mismatch",
        "icm/forward_loss",
        "icm/inverse_loss",
        "icm/reward_raw_mean",
        "icm/reward_scaled_mean",
        "exploit/policy_loss",
        "explore/policy_loss",
        "exploit/kl_to_old",
        "explore/kl_to_old",
        "exploit/entropy",
        "explore/entropy",
        "exploit/std",
        "explore/std",
        "time/update/icm",
        "time/update/policies",
    ):
        assert all(key in x for x in rows), key
    # The learner's selector agrees with the choices the actors recorded (same formula, same weights).
    assert max(x["selector/mismatch"] for x in rows) < 0.01
    assert all(x["explore/samples"] == 1024 and x["exploit/samples"] == 1024 for x in rows)
    # Policy snapshots: iteration 1 and every 2nd, the grid with both policies on it.
    snaps = [json.loads(line) for line in (tmp_path / "a" / "snapshots.jsonl").read_text().splitlines()]
    assert [s["iteration"] for s in snaps] == [1, 2, 4, 6, 8]
    s = snaps[-1]
    assert len(s["states"]) == 12 and np.shape(s["mu_i"]) == (12, 1) and np.shape(s["mu_e"]) == (12, 1)
    assert len(s["kl"]) == 12 and set(s["selected"]) <= {0, 1} and len(s["sigma_e"]) == 1
    # The export holds πi and πe; both load in Python and act.
    for which in ("exploit", "explore"):
        pol = load_policy(tmp_path / "a" / "policy", which)
        assert pol.act(np.zeros(2, np.float32)).shape == (1,)
    pi, pe = load_policy(tmp_path / "a" / "policy"), load_policy(tmp_path / "a" / "policy", "explore")
    x = np.array([[-0.5, 0.01]], np.float32)
    assert not np.allclose(pi.mean_action(x), pe.mean_action(x)), "πi and πe are different policies"
    # M2 in sync mode is reproducible from its seed, like M1.
    train(learner_bin, CFG, tmp_path / "b")
    assert untimed(rows) == untimed(metrics(tmp_path / "b"))


def test_m2_resume_continues_counters(learner_bin, tmp_path):
    run_dir = tmp_path / "run"
    train(learner_bin, CFG, run_dir, "--total-steps", "4096")
    assert (run_dir / "checkpoints" / "00000004" / "icm.safetensors").exists()
    r = train(learner_bin, None, run_dir, "--total-steps", "8192")
    assert "trained 8192 steps in 8 iterations" in r.stdout, r.stdout
    rows = metrics(run_dir)
    assert [x["iteration"] for x in rows] == list(range(1, 9))
    assert [x["policy_version"] for x in rows] == list(range(1, 9))
    snaps = [json.loads(line)["iteration"] for line in (run_dir / "snapshots.jsonl").read_text().splitlines()]
    assert snaps == [1, 2, 4, 6, 8]


def test_early_stop_once_the_exploit_share_holds(learner_bin, tmp_path):
    r = train(
        learner_bin,
        CFG,
        tmp_path / "run",
        "--set",
        "selector.stop_exploit_share=0.0",
        "--set",
        "selector.stop_iterations=3",
        "--set",
        "visits.every_iterations=10",
    )
    assert "trained 3072 steps in 3 iterations" in r.stdout, r.stdout
    assert "stopping early" in r.stderr
    # The visits window the early stop cut short is written, not lost.
    (line,) = (tmp_path / "run" / "visits.jsonl").read_text().splitlines()
    assert json.loads(line)["iteration"] == 3
    assert (tmp_path / "run" / "eval.json").exists() and (tmp_path / "run" / "policy" / "explore.safetensors").exists()


def test_m1_export_has_no_exploration_policy(tmp_path):
    import pytest

    from valex.exported import ExportedPolicy

    d = tmp_path / "policy"
    d.mkdir()
    meta = {"format": "valex-policy-v1", "method": "M1", "activations": []}
    (d / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="no exploration policy"):
        ExportedPolicy(d, "explore")
    with pytest.raises(ValueError, match="choose one of"):
        ExportedPolicy(d, "both")


def test_m2_variants_adapt_lambda_and_record_where_training_went(learner_bin, tmp_path):
    """Issue 16's switches end to end: adaptive λ holds the exploit share near its target, πe on
    A_i + β·A_x with non-episodic intrinsic returns trains, and [visits] writes its windows."""
    sets = {
        "selector.target_exploit_share": "0.5",
        "explore.episodic": "false",
        "explore.extrinsic_weight": "1.0",
        "visits.every_iterations": "4",
        "visits.low": "[-1.2, -0.07]",
        "visits.high": "[0.6, 0.07]",
        "visits.bins": "[18, 14]",
    }
    train(learner_bin, CFG, tmp_path / "run", *[x for k, v in sets.items() for x in ("--set", f"{k}={v}")])
    rows = metrics(tmp_path / "run")
    lambdas = [x["selector/lambda"] for x in rows]
    assert len(set(lambdas)) == len(rows) and min(lambdas) > 0, lambdas
    # Iteration 1 runs on the configured λ; from then on each batch exploits about half its steps.
    shares = [x["selector/exploit_share"] for x in rows[1:]]
    assert 0.3 <= float(np.mean(shares)) <= 0.7, shares
    lines = [json.loads(line) for line in (tmp_path / "run" / "visits.jsonl").read_text().splitlines()]
    assert [v["iteration"] for v in lines] == [4, 8]
    for v in lines:
        assert len(v["counts"]) == 18 * 14 and sum(v["counts"]) + v["outside"] == 4 * 1024
        seen = [i for i, n in enumerate(v["counts"]) if n > 0]
        assert all(v["intrinsic_mean"][i] is not None and 0 <= v["explore_share"][i] <= 1 for i in seen)


def test_held_choices_and_self_imitation_train_end_to_end(learner_bin, tmp_path):
    """selector.segment reaches the actors through Weights (the choices' hold itself is checked in
    test_collector.py) and turns off the learner's per-step check; [sil] buffers the steps of
    episodes that terminated (Hopper falls often at first) and imitates those whose return beat V."""
    r = train(
        learner_bin,
        CONFIGS / "hopper-e2e.toml",
        tmp_path / "run",
        "--method",
        "m2",
        "--total-steps",
        "6144",
        "--set",
        "selector.segment=16",
        "--set",
        "selector.target_exploit_share=0.5",
        "--set",
        "sil.weight=1.0",
    )
    assert "final evaluation" in r.stdout
    rows = metrics(tmp_path / "run")
    assert len(rows) == 3 and all("selector/mismatch" not in x for x in rows), "no per-step check on held choices"
    assert 0.05 < float(np.mean([x["selector/exploit_share"] for x in rows[1:]])) < 0.95
    assert all(x["sil/buffered"] > 0 and x["sil/positive"] > 0 and x["sil/grad_norm"] > 0 for x in rows), rows
    assert rows[-1]["sil/buffered"] > rows[0]["sil/buffered"], "the buffer grows"
