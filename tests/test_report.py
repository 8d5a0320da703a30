"""`valex report` on a small run-folder tree written by hand (the files of docs/design.md §5):
every figure and table, variants kept apart, missing groups skipped and said so."""

import json
import math

import numpy as np
import pytest

from valex.cli import main as valex
from valex.report import build
from valex.report.runs import find_runs, load
from valex.report.stats import across_seeds, median_with_never

PNG = b"\x89PNG\r\n\x1a\n"


def write_run(
    root,
    name,
    env_id,
    method,
    seed,
    final,
    curve=(),
    lam=0.01,
    success=None,
    snapshots=False,
    steps_per_iter=2048,
    iterations=10,
    torn=False,
):
    """One run folder: config.toml, metrics.jsonl (eval every 2 iterations from ``curve``),
    eval.json (``final`` = None leaves the run unfinished), snapshots.jsonl on a 3 × 2 grid."""
    d = root / name
    d.mkdir(parents=True)
    (d / "config.toml").write_text(
        f'[run]\nname = "{name}"\nmethod = "{method.upper()}"\nseed = {seed}\ntotal_steps = {steps_per_iter * iterations}\n'
        f'dir = "{d}"\n\n[env]\nid = "{env_id}"\n\n[selector]\nlambda = {lam}\n\n[eval]\nepisodes = 5\n'
        f'every_iterations = 2\n\n[transport]\nlisten = ["tcp/127.0.0.1:{1000 + seed}"]\n'
    )
    rows = []
    for i in range(1, iterations + 1):
        r = {
            "iteration": i,
            "global_step": i * steps_per_iter,
            "charts/episodic_return": float(i),
            "selector/exploit_share": 1.0 if method == "m1" else min(1.0, i / iterations),
        }
        if i % 2 == 0 and i // 2 - 1 < len(curve):
            r.update({"eval/global_step": i * steps_per_iter, "eval/return_mean": curve[i // 2 - 1]})
            if success is not None:
                r["eval/success_rate"] = success
        rows.append(r)
    text = "\n".join(json.dumps(r) for r in rows) + "\n"
    (d / "metrics.jsonl").write_text(text + ('{"iteration": 11, "glob' if torn else ""))
    if final is not None:
        (d / "eval.json").write_text(
            json.dumps(
                {
                    "policy_version": iterations,
                    "global_step": steps_per_iter * iterations,
                    "episodes": 5 if success is None else 50,
                    "returns": [final] * 5,
                    "mean": final,
                    "std": 0.0,
                    "success_rate": success,
                }
            )
        )
    if snapshots:
        states = [[p, v] for p in (-1.2, -0.3, 0.6) for v in (-0.07, 0.07)]
        with open(d / "snapshots.jsonl", "w") as f:
            for i in (1, 5, 10):
                mu_i = [[0.1 * i * (k - 2.5)] for k in range(6)]
                mu_e = [[0.05 * i * (2.5 - k)] for k in range(6)]
                kl = [0.002 * i * (k + 1) for k in range(6)]
                f.write(
                    json.dumps(
                        {
                            "iteration": i,
                            "global_step": i * steps_per_iter,
                            "policy_version": i,
                            "states": states,
                            "mu_i": mu_i,
                            "mu_e": mu_e,
                            "sigma_i": [1.0 / i],
                            "sigma_e": [1.2 / i],
                            "kl": kl,
                            "selected": [0 if x > lam else 1 for x in kl],
                        }
                    )
                    + "\n"
                )
    return d


@pytest.fixture
def tree(tmp_path):
    runs = tmp_path / "runs"
    for seed, (a, b) in enumerate([(1000, 1500), (1200, 1700)], start=1):
        write_run(runs / "mujoco", f"hopper-m1-s{seed}", "Hopper-v5", "m1", seed, a, [100, 400, 800, a - 100, a])
        write_run(
            runs / "mujoco", f"hopper-m2-s{seed}", "Hopper-v5", "m2", seed, b, [200, 900, 1400, b - 50, b], lam=0.03
        )
    # Another λ: a separate variant, never averaged with the λ = 0.03 runs.
    write_run(runs / "mujoco", "hopper-lam-m2-s1", "Hopper-v5", "m2", 1, 300.0, [50, 100, 150, 200, 300], lam=0.06)
    write_run(
        runs / "mcc",
        "mountaincar-m2-s1",
        "MountainCarContinuous-v0",
        "m2",
        1,
        93.0,
        [-5, 20, 92, 93, 93],
        snapshots=True,
    )
    write_run(runs / "mcc", "mountaincar-m1-s1", "MountainCarContinuous-v0", "m1", 1, None, [-5, -3], torn=True)
    for m, sr in (("m1", 0.0), ("m2", 0.5), ("m3", 0.9)):
        for seed in (1, 2):
            write_run(
                runs / "table1",
                f"one-{m}-s{seed}",
                "valex/RoundaboutOneCar-v0",
                m,
                seed,
                0.1,
                [0.0, 0.1, 0.1, 0.1, 0.1],
                success=sr + 0.1 * (seed - 1),
                steps_per_iter=1024,
            )
    for m in ("m1", "m2"):
        write_visits(runs / "table1" / f"one-{m}-s1", m2=m == "m2")
    return runs


def write_visits(d, m2: bool, bins=(5, 9), windows=4):
    """visits.jsonl as the learner writes it (rl/visits.rs): a window per line, cells row-major."""
    n = bins[0] * bins[1]
    with open(d / "visits.jsonl", "w") as f:
        for w in range(1, windows + 1):
            counts = [(c * w) % 7 for c in range(n)]
            line = {"dims": [0, 1], "low": [-0.5, -0.9], "high": [0.5, 0.9], "bins": list(bins), "counts": counts}
            line |= {"outside": 3, "iteration": 20 * w, "global_step": 20480 * w}
            if m2:
                line["explore_share"] = [None if k == 0 else 0.5 for k in counts]
                line["kl_mean"] = [None if k == 0 else 0.01 * k for k in counts]
                line["intrinsic_mean"] = [None if k == 0 else 0.1 * k for k in counts]
            f.write(json.dumps(line) + "\n")


def test_report_writes_every_figure_and_the_tables(tree, tmp_path):
    out = tmp_path / "report"
    res = build([tree], out, command="valex report runs --out report")
    names = sorted(p.name for p in res["written"])
    assert names == [
        "eval_return_other.png",
        "fig1_exploit_share.png",
        "fig4_mujoco_eval_return.png",
        "fig5_policies.png",
        "results.md",
        "table1_success_rate.png",
        "visits.png",
    ], res["skipped"]
    assert res["skipped"] == {}
    for p in res["written"]:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == PNG and 5_000 < p.stat().st_size < 400_000, p
    md = (out / "results.md").read_text()
    # Final returns, mean ± population std over seeds; the λ = 0.06 run is its own variant.
    assert "| Hopper-v5 | M1 | 2 | 20k | 5 | 1100.0 ± 100.0 | 1100.0 | s1: 1000.0, s2: 1200.0 |" in md
    assert "| Hopper-v5 | M2 (λ=0.03) | 2 |" in md and "1600.0 ± 100.0" in md
    assert "| Hopper-v5 | M2 (λ=0.06) | 1 |" in md and "| 300.0 |" in md
    # The unfinished MountainCar M1 run (no eval.json, torn last line) is counted as such.
    assert "| MountainCarContinuous-v0 | M1 | 0 (+1 unfinished) |" in md
    # Steps to the default threshold (Hopper 3000: never; MountainCarContinuous 90: at the 3rd eval).
    assert "| Hopper-v5 | 3000 | M1 | 0/2 | never |" in md
    assert "| MountainCarContinuous-v0 | 90 | M2 | 1/1 | 12k |" in md
    # Table I: scenario × method, mean ± std over 2 seeds of 50 trials.
    assert (
        "| valex/RoundaboutOneCar-v0 | 0.05 ± 0.05 (2 seeds × 50 trials) | 0.55 ± 0.05 (2 seeds × 50 trials) | "
        "0.95 ± 0.05 (2 seeds × 50 trials) |" in md
    )
    assert "`hopper-lam-m2-s1`" in md and "valex report runs --out report" in md
    # Each group's resolved config beside the figures.
    configs = sorted(p.name for p in res["configs"])
    assert len(configs) == 8 and "Hopper-v5-m2-lambda0.06.toml" in configs and "RoundaboutOneCar-v0-m3.toml" in configs
    assert "lambda = 0.06" in (out / "configs" / "Hopper-v5-m2-lambda0.06.toml").read_text()


def test_thresholds_and_excludes_from_the_command_line(tree, tmp_path, capsys):
    out = tmp_path / "r"
    assert (
        valex(
            [
                "report",
                str(tree / "mujoco"),
                "--out",
                str(out),
                "--threshold",
                "Hopper=1000",
                "--exclude",
                "hopper-lam-*",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "skipped Fig. 1" not in err and "skipped Fig. 5" in err and "skipped Table I" in err
    md = (out / "results.md").read_text()
    assert "λ=0.06" not in md and "hopper-lam" not in md
    # Threshold 1000: M1 seed 1 first reaches it at its final evaluation (20k), seed 2 at the 4th (16k).
    assert "| Hopper-v5 | 1000 | M1 | 2/2 | 18k | s1: 20k, s2: 16k |" in md
    assert "Table I: success rate\n\n**Pending**" in md


def test_missing_groups_are_skipped_and_said_so(tmp_path):
    write_run(tmp_path / "runs", "hopper-m1-s1", "Hopper-v5", "m1", 1, 500.0, [100, 200])
    res = build([tmp_path / "runs"], tmp_path / "out")
    assert [p.name for p in res["written"]] == ["fig4_mujoco_eval_return.png", "results.md"]
    assert set(res["skipped"]) == {
        "evaluation return, other envs",
        "Fig. 1 (exploit share)",
        "Fig. 5 (πi and πe on a state grid)",
        "Table I (success rate)",
        "where training went (visits.jsonl)",
    }
    md = (tmp_path / "out" / "results.md").read_text()
    assert "Fig. 1 (exploit share): **skipped** — no M2/M3 runs" in md


def test_no_runs_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert valex(["report", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 1
    assert "no run folders" in capsys.readouterr().err


def test_find_runs_does_not_descend_into_a_run(tree):
    nested = tree / "mujoco" / "hopper-m1-s1" / "checkpoints" / "x"
    nested.mkdir(parents=True)
    (nested / "metrics.jsonl").write_text("")
    (nested / "config.toml").write_text("")
    found = find_runs([tree])
    assert nested not in found and len(found) == 13
    runs, groups = load([tree / "mujoco"])
    assert [(g.method, g.variant, g.seeds) for g in groups] == [
        ("m1", "", [1, 2]),
        ("m2", "λ=0.03", [1, 2]),
        ("m2", "λ=0.06", [1]),
    ]


def test_curves_across_seeds_and_median_with_never():
    x, m, sd, n = across_seeds([([1, 2, 3], [1.0, 2.0, 3.0]), ([2, 3, 4], [4.0, 4.0, 4.0])])
    assert list(x) == [2, 3] and list(m) == [3.0, 3.5] and list(sd) == [1.0, 0.5] and n == 2
    assert median_with_never([10, None, 30]) == 30
    assert median_with_never([None, None, 5]) is None
    assert not math.isnan(np.float64(median_with_never([1, 2])))


def test_a_variant_file_labels_its_runs_by_name(tmp_path):
    for seed in (1, 2):
        write_run(tmp_path, f"plain-s{seed}", "Hopper-v5", "m2", seed, 10.0, lam=0.03)
        d = write_run(tmp_path, f"rec-s{seed}", "Hopper-v5", "m2", seed, 12.0, lam=0.03)
        # What `--variant recommended` leaves in the resolved config.toml: the name and its keys.
        text = (d / "config.toml").read_text().replace("[run]\n", '[run]\nvariants = ["recommended"]\n')
        (d / "config.toml").write_text(text + "\n[sil]\nweight = 1.0\n")
    _, groups = load([tmp_path])
    assert [(g.variant, g.seeds) for g in groups] == [("", [1, 2]), ("recommended", [1, 2])]
