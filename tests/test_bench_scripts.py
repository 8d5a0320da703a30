"""bench/perf/broadcast.py and bench/ops/flood.py (issue 18, items 6 and 7) and the env-server benches (issue 19): their options, flood.py's
bookkeeping, and broadcast.py end to end at a tiny size on the multi-host harness (root and
network namespaces, else skipped). The full-size runs are the lead's, on a quiet machine."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
import common  # noqa: E402, F401 -- puts every kind of bench script on the path

sys.path.insert(0, str(ROOT / "deploy" / "multihost"))
import netns  # noqa: E402

BROADCAST_BIN = ROOT / "target" / "release" / "examples" / "broadcast"
RESULT = ROOT / "bench" / "results" / "broadcast-latency.json"


@pytest.mark.parametrize(
    "script",
    [
        "bench/perf/broadcast.py",
        "bench/ops/flood.py",
        "bench/perf/env_server_rtt.py",
        "bench/perf/env_server_vector.py",
        "tools/dev/env_server_ab.py",
        "bench/perf/env_workers.py",
        "tools/dev/zenoh_runtime_ab.py",
        "bench/ops/poison.py",
    ],
)
def test_help(script):
    r = subprocess.run([sys.executable, str(ROOT / script), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "--out" in r.stdout


def test_env_server_rtt_floors_measure_round_trips():
    import env_server_rtt

    if not env_server_rtt.RUST_FLOOR.exists():
        pytest.fail(f"{env_server_rtt.RUST_FLOOR} is missing: scripts/setup.sh builds the examples")
    for floor in (env_server_rtt.rust_zenoh_floor, env_server_rtt.tcp_floor):
        rtt = floor(20)
        assert len(rtt) == 20 and all(0 < t < 5e6 for t in rtt), (floor.__name__, rtt)
    shm = env_server_rtt.shm_floors(20)  # raises if the shared-memory answer came as a plain payload
    assert sorted(shm) == sorted(f"{m}_{size}_p50_us" for m in ("plain", "shm") for size in ("64", "8k"))
    assert all(v > 0 for v in shm.values()), shm


def test_flood_counts_sent_against_counted():
    import flood

    base = {"last_row_ingest": {"ingest/invalid": 0, "ingest/refused": 0, "ingest/dropped_overflow": 0}}
    run = {
        "last_row_ingest": {
            "ingest/invalid": 7,
            "ingest/invalid_bad_magic": 4,
            "ingest/invalid_shape": 3,
            "ingest/invalid_malformed": 1,
            "ingest/refused": 5,
            "ingest/dropped_overflow": 2,
        },
        "flooder": {"expected_counters": {"invalid_bad_magic": 4, "invalid_shape": 4, "refused": 7}},
    }
    c = flood.counters(base, run)
    assert c["by_counter"]["invalid_bad_magic"] == {"sent": 4, "counted": 4, "missing": 0, "counted_share": 1.0}
    assert c["by_counter"]["invalid_shape"]["missing"] == 1
    assert c["by_counter"]["refused"]["counted"] == 7  # refused + evicted from the flooder's lane
    assert c["unexpected"] == {"invalid_malformed": 1}
    row = {"iteration": 3, "wall_s": 1.0, "time/sps": 5.0, "ingest/mb": 2.0, "losses/policy": 0.1}
    assert flood.comparable(row) == {"iteration": 3, "losses/policy": 0.1}


@pytest.mark.skipif(netns.available() is not None, reason=f"multi-host harness unavailable: {netns.available()}")
@pytest.mark.skipif(not BROADCAST_BIN.exists(), reason=f"{BROADCAST_BIN} not built (cargo test --release builds it)")
def test_broadcast_receivers_only_tiny(tmp_path):
    out = tmp_path / "broadcast.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "bench" / "perf" / "broadcast.py"),
            "--parts",
            "receivers",
            "--receivers",
            "1",
            "2",
            "--versions",
            "5",
            "--interval-ms",
            "20",
            "--out",
            str(out),
            "--carry-from",
            str(RESULT),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    fig = json.loads(out.read_text())["figures"]
    assert fig["payload_bytes"] > 40_000  # two 11-64-64-3 policies
    assert set(fig["receivers_only"]["p99_ms"]) == {"1", "2"}
    for n, row in fig["receivers_only"]["by_n"].items():
        assert row["lost"] == 0 and row["undecodable"] == 0 and row["samples"] == int(n) * 5
    old = json.loads(RESULT.read_text())["figures"]
    assert fig["p99_ms"] == old["p99_ms"] and fig["by_actors"] == old["by_actors"]  # carried over unchanged


def _run_folder(path: Path, success: float, train: list, episode_lengths: list, evals: tuple = ()) -> None:
    """A finished roundabout run as bench/repro/m2_variants.py reads it: eval.json and metrics.jsonl."""
    path.mkdir(parents=True)
    (path / "eval.json").write_text(json.dumps({"global_step": 400_000, "mean": success, "success_rate": success}))
    rows = [
        {"global_step": s, "charts/success_rate": x, "charts/episodic_length": n, "exploit/std": 1.0 - s / 65536}
        for (s, x), n in zip(train, episode_lengths, strict=True)
    ]
    rows += [{"global_step": s, "eval/success_rate": x} for s, x in evals]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_m2_variants_figures_for_m3_against_gail_alone(tmp_path):
    """Per seed and over seeds: final success, steps to 90 % training success (never counts as
    later than any), merged into an existing results file."""
    runs = tmp_path / "m3-gail"
    _run_folder(
        runs / "roundabout_one.m3-m3-s1",
        1.0,
        [(8192, 0.5), (16384, 0.92), (24576, 0.95)],
        [60, 90, 95],
        evals=[(8192, 0.6), (16384, 0.9)],
    )
    _run_folder(runs / "roundabout_one.m3-m3-s2", 1.0, [(8192, 0.9), (16384, 1.0)], [80, 90])
    _run_folder(runs / "roundabout_one.m3-m3-s3", 0.0, [(8192, 0.1), (16384, 0.2)], [100, 124])
    _run_folder(runs / "roundabout_one.gail_only-m3-s1", 1.0, [(8192, 0.3), (16384, 0.6)], [70, 80])
    (runs / "roundabout_one.gail_only-m3-s2").mkdir()  # unfinished: no eval.json
    _run_folder(runs / "roundabout_two.m3-m3-s1", 1.0, [(8192, 0.5), (12288, 0.9)], [60, 90])
    _run_folder(runs / "roundabout_two.m3-m3-s2", 1.0, [(12288, 0.95)], [60])
    out = tmp_path / "m2-variants.json"
    out.write_text(json.dumps({"figures": {"mcc_standard": {"m1": {"iqm": 93.9}}, "recommended": "x"}}))
    r = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "repro" / "m2_variants.py"), str(runs), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    f = json.loads(out.read_text())["figures"]
    m3, gail = f["roundabout_one"]["m3"], f["roundabout_one"]["gail_only"]
    assert m3["per_seed"] == {"1": 1.0, "2": 1.0, "3": 0.0} and abs(m3["success_rate"] - 2 / 3) < 1e-9
    steps = m3["steps_to_train_success_0.9"]
    assert steps["per_seed"] == {"1": 16384, "2": 8192, "3": None} and steps["median"] == 16384
    assert steps["iqm"] is None and steps["ci95"] is None, "not every seed got there"
    assert m3["runs"]["3"]["steps_to_mean_episode_length_124"] == 16384
    assert m3["runs"]["1"]["steps_to_first_train_success"] == 8192
    assert m3["runs"]["1"]["exploit_std_final"] == 0.625, "σ of the last row (24,576 steps)"
    evals = m3["steps_to_eval_success_0.9"]
    assert evals["per_seed"] == {"1": 16384, "2": None, "3": None} and evals["median"] is None
    assert f["roundabout_one"]["gail_only"]["runs"]["1"]["steps_to_first_train_success"] == 8192
    assert m3["runs"]["1"]["train_curve"] == [[8192, 0.5, None]], "every 6th iteration"
    assert gail["steps_to_train_success_0.9"]["per_seed"] == {"1": None}
    assert gail["steps_to_train_success_0.9"]["median"] is None
    two = f["roundabout_two"]["m3"]["steps_to_train_success_0.9"]
    assert two["median"] == 12288 and two["iqm"] == 12288 and two["ci95"][0] <= 12288 <= two["ci95"][1]
    assert f["unfinished"] == ["roundabout_one.gail_only-m3-s2"]
    assert f["mcc_standard"] == {"m1": {"iqm": 93.9}} and f["recommended"] == "x", "kept from the old file"


def test_m2_variants_merges_seed_by_seed_and_takes_table1s_seeds_the_folders_lack(tmp_path):
    """Seeds 4-5 of a method from one suite and seeds 1-3 from another (or from
    roundabout-table1.json) make one figure over five seeds; a folder's run replaces its seed."""
    out = tmp_path / "m2-variants.json"

    def run(folder, *extra):
        r = subprocess.run(
            [sys.executable, str(ROOT / "bench" / "repro" / "m2_variants.py"), str(folder), "--out", str(out), *extra],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        return json.loads(out.read_text())["figures"]

    first = tmp_path / "first"
    for seed in (1, 2, 3):
        _run_folder(first / f"roundabout_one.m2_x-m2-s{seed}", 0.5, [(8192, 0.5)], [60])
    run(first)
    recorded = json.loads(out.read_text())
    old_run = {"steps": 4096, "return": 1.0, "figure": 1.0, "eval_curve": [[2048, 0.5], [4096, 0.95]]}
    recorded["figures"]["roundabout_one"]["old"] = {"runs": {"1": old_run}, "source": "older"}
    out.write_text(json.dumps(recorded))
    second = tmp_path / "second"
    _run_folder(second / "roundabout_one.m2_x-m2-s3", 1.0, [(8192, 0.95)], [60])  # replaces seed 3
    _run_folder(second / "roundabout_one.m2_x-m2-s4", 0.0, [(8192, 0.0)], [124])
    table1 = tmp_path / "roundabout-table1.json"
    table1.write_text(
        json.dumps(
            {
                "figures": {
                    "two": {
                        "m1": {
                            "runs": [
                                {
                                    "seed": s,
                                    "success_rate": 0.0,
                                    "final_return": 0.0,
                                    "steps": 401408,
                                    "train_success_curve": [[2048, 0.0]],
                                    "eval_curve": [[40960, 0.0]],
                                }
                                for s in (1, 2, 3)
                            ]
                        }
                    }
                }
            }
        )
    )
    _run_folder(second / "roundabout_two.m1-m1-s3", 1.0, [(8192, 0.9)], [60])  # the folder wins over table1
    f = run(second, "--table1", str(table1))
    x = f["roundabout_one"]["m2_x"]
    assert x["per_seed"] == {"1": 0.5, "2": 0.5, "3": 1.0, "4": 0.0}
    assert x["source"] == ["first", "second"] and x["runs"]["1"]["source"] == "first"
    assert "family" in x["runs"]["4"]["machine"], "a run recorded here names this CPU"
    assert "machine" not in f["roundabout_one"]["old"]["runs"]["1"], "a run recorded elsewhere is not relabelled"
    assert x["steps_to_train_success_0.9"]["per_seed"] == {"1": None, "2": None, "3": 8192, "4": None}
    assert x["runs"]["4"]["steps_to_first_train_success"] is None, "never one success"
    old = f["roundabout_one"]["old"]  # not in the folder: summarised again from its recorded runs
    assert old["steps_to_eval_success_0.9"]["per_seed"] == {"1": 4096} and old["runs"]["1"]["source"] == "older"
    m1 = f["roundabout_two"]["m1"]
    assert m1["per_seed"] == {"1": 0.0, "2": 0.0, "3": 1.0}
    assert m1["runs"]["1"]["source"] == "roundabout-table1" and m1["runs"]["3"]["source"] == "second"
    assert m1["steps"] == 400_000 and m1["success_rate"] == 1 / 3
