"""`valex experiment`: suites are checked before anything runs, each run folder is classified
(done / resume / restart / new / blocked), and the suite runs through a learner — a fake one that
records its command lines, and once the real binary on a 2048-step MountainCar run."""

import json
import os
import sys
import textwrap
from pathlib import Path

import pytest

from valex.cli import main as valex
from valex.tools.experiment import command, inspect, plan
from valex.tools.suite import SuiteError, load_suite

PRESET = """\
[run]
name = "{name}"
method = "{method}"
seed = 1
total_steps = {steps}

[env]
id = "MountainCarContinuous-v0"

[rollout]
batch_steps = 1024
actors = 1
envs_per_actor = 1

[ppo]
num_minibatches = 4
update_epochs = 2
{extra}
[eval]
episodes = 1
timeout_s = 120

[checkpoint]
every_iterations = 1
keep = 2

[actors]
stall_timeout_s = 60
"""

FAKE = """\
#!{python}
# Stands in for valex-learner: records its argv, writes what a finished run leaves (docs/design.md §5).
import json, os, sys
from pathlib import Path
argv = sys.argv[1:]
with open(os.environ["FAKE_LOG"], "a") as f:
    f.write(json.dumps(argv) + "\\n")
def opt(name, default=None):
    return argv[argv.index(name) + 1] if name in argv else default
if os.environ.get("FAKE_FAIL") and os.environ["FAKE_FAIL"] in " ".join(argv):
    print("error: the fake learner was told to fail", file=sys.stderr)
    sys.exit(1)
run_dir = Path(opt("--run-dir") or opt("--resume"))
steps = int(opt("--total-steps", 4096))
run_dir.mkdir(parents=True, exist_ok=True)
if os.environ.get("FAKE_HANG"):
    # One checkpoint, then train "forever"; SIGINT ends it like the learner (exit 130).
    import signal, time
    signal.signal(signal.SIGINT, lambda *_: (print("interrupted"), sys.exit(130)))
    ck = run_dir / "checkpoints" / "00000001"
    ck.mkdir(parents=True, exist_ok=True)
    (ck / "state.json").write_text(json.dumps({{"iteration": 1, "global_step": 1024}}))
    time.sleep(60)
    sys.exit(0)
(run_dir / "config.toml").write_text(f"[run]\\ntotal_steps = {{steps}}\\n")
(run_dir / "metrics.jsonl").write_text("".join(json.dumps({{"iteration": i, "global_step": 1024 * i}}) + "\\n"
                                               for i in range(1, steps // 1024 + 1)))
ck = run_dir / "checkpoints" / f"{{steps // 1024:08}}"
ck.mkdir(parents=True, exist_ok=True)
(ck / "state.json").write_text(json.dumps({{"iteration": steps // 1024, "global_step": steps}}))
(run_dir / "eval.json").write_text(json.dumps({{"global_step": steps, "mean": 1.5, "episodes": 1, "success_rate": None}}))
print(f"trained {{steps}} steps")
"""


@pytest.fixture
def presets(tmp_path):
    d = tmp_path / "configs"
    d.mkdir()
    for m in ("m1", "m2"):
        (d / f"mcc-{m}.toml").write_text(
            PRESET.format(
                name=f"mcc-{m}", method=m, steps=4096, extra="\n[selector]\nlambda = 0.01\n" if m == "m2" else ""
            )
        )
    (d / "mcc-m3.toml").write_text(
        PRESET.format(name="mcc-m3", method="m3", steps=4096, extra='\n[gail]\ndemos = "demos/not-there.npz"\n')
    )
    return d


def suite_file(tmp_path, presets, body: str, head: str = "") -> Path:
    p = tmp_path / "suite.toml"
    p.write_text(f'[suite]\nname = "t"\nconfigs_dir = "{presets}"\n{head}\n' + textwrap.dedent(body))
    return p


def load(tmp_path, presets, body, head=""):
    return load_suite(suite_file(tmp_path, presets, body, head), tmp_path)


GRID = """
    [[experiment]]
    env = "mcc"
    methods = ["m1", "m2"]
    seeds = [1, 2]
    total_steps = 2048
    set = { "eval.episodes" = 2, ppo = { update_epochs = 1 } }
"""


def test_a_suite_is_the_grid_of_env_method_and_seeds(tmp_path, presets):
    s = load(tmp_path, presets, GRID, head='set = ["reward.normalize=false"]')
    assert [r.name for r in s.runs] == ["mcc-m1-s1", "mcc-m1-s2", "mcc-m2-s1", "mcc-m2-s2"]
    r = s.runs[2]
    assert (
        r.preset == presets / "mcc-m2.toml"
        and r.seed == 1
        and r.total_steps == 2048
        and r.env_id == "MountainCarContinuous-v0"
    )
    assert r.sets == ("reward.normalize=false", "eval.episodes=2", "ppo.update_epochs=1")
    # Without a budget in the suite, the preset's own run.total_steps is the target, not passed on.
    s = load(tmp_path, presets, '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\n')
    assert s.runs[0].total_steps == 4096 and not s.runs[0].budget_from_suite and s.runs[0].sets == ()


@pytest.mark.parametrize(
    "body, head, message",
    [
        ('[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\nseed = [1]\n', "", "unknown key seed"),
        ('[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\n', "seeds = [1]\nlocal_actor = 2", "unknown key local_actor"),
        ('[[experiment]]\nenv = "hopper"\nmethods = ["m1"]\n', "", "unknown preset"),
        ('[[experiment]]\nenv = "mcc"\nmethods = ["m4"]\n', "", "methods must be a non-empty list of m1, m2, m3"),
        (
            '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\n[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\n',
            "",
            "appears twice",
        ),
        ('[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\nseeds = []\n', "", "seeds must be a non-empty list"),
        (
            '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\ntotal_steps = -5\n',
            "",
            "total_steps must be a positive integer",
        ),
        ("", "", "no [[experiment]] tables"),
    ],
)
def test_bad_suites_are_refused_with_the_reason(tmp_path, presets, body, head, message):
    with pytest.raises(SuiteError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load(tmp_path, presets, body, head)


def test_unknown_preset_lists_what_exists(tmp_path, presets):
    with pytest.raises(SuiteError) as e:
        load(
            tmp_path,
            presets,
            '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\n[[experiment]]\nenv = "mcc2"\nmethods = ["m1"]\n',
        )
    assert "mcc2-m1.toml" in str(e.value) and "presets for 'mcc2': none" in str(e.value)


def test_unknown_suite_name_lists_the_suites(capsys):
    assert valex(["experiment", "--suite", "no-such-suite", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "unknown suite 'no-such-suite'" in err and "smoke" in err and "paper" in err


def test_the_shipped_suites_load():
    root = Path(__file__).resolve().parent.parent
    names = {p.stem: load_suite(p, root) for p in (root / "configs" / "suites").glob("*.toml")}
    # The lab's suites (the rounds that chose today's variants) still load over today's presets.
    lab = sorted((root / "lab" / "suites").glob("*.toml"))
    assert len(lab) >= 19 and all(load_suite(p, root).runs for p in lab)
    assert {"smoke", "paper-quick", "paper"} <= set(names)
    paper = {(r.env, r.method) for r in names["paper"].runs}
    assert {("hopper", "m1"), ("walker2d", "m2"), ("roundabout-two", "m3")} <= paper
    assert len([r for r in names["paper"].runs if r.env == "hopper"]) == 6
    assert all(r.total_steps == 1_000_000 for r in names["paper"].runs if r.env == "halfcheetah")


def _finish(d: Path, step: int, eval_step=None):
    ck = d / "checkpoints" / "00000002"
    ck.mkdir(parents=True)
    (ck / "state.json").write_text(json.dumps({"iteration": 2, "global_step": step}))
    if eval_step is not None:
        (d / "eval.json").write_text(json.dumps({"global_step": eval_step, "mean": 1.0}))


def test_a_variant_unsets_keys_as_the_learner_does(tmp_path, presets):
    (presets / "variants").mkdir()
    (presets / "variants" / "stop.toml").write_text("[selector]\nstop_exploit_share = 0.9\n")
    (presets / "variants" / "nostop.toml").write_text('unset = ["selector.stop_exploit_share"]\n')
    body = '[[experiment]]\nenv = "mcc"\nmethods = ["m2"]\nvariant = ["stop", "nostop"]\n'
    (r,) = load(tmp_path, presets, body).runs
    assert r.variants == ("stop", "nostop") and not r.stop_early, "the early stop was unset again"


def test_variants_ride_between_the_preset_and_the_sets(tmp_path, presets):
    (presets / "variants").mkdir()
    (presets / "variants" / "short.toml").write_text(
        "[run]\ntotal_steps = 3072\n[selector]\nstop_exploit_share = 0.9\n"
    )
    (presets / "variants" / "other.toml").write_text('[env]\nid = "Pendulum-v1"\n')
    body = '[[experiment]]\nenv = "mcc"\nmethods = ["m2"]\nvariant = "other"\n'
    s = load(tmp_path, presets, body, head='variant = ["short"]')
    (r,) = s.runs
    # The runner reads what the variants set as the learner will (budget, env id, early stop).
    assert r.variants == ("short", "other") and r.total_steps == 3072 and r.env_id == "Pendulum-v1" and r.stop_early
    cmd = command(plan(s, tmp_path / "runs", tmp_path)[0], s, Path("/bin/valex-learner"), 7447)
    assert cmd[cmd.index("--variant") : cmd.index("--variant") + 4] == ["--variant", "short", "--variant", "other"]
    with pytest.raises(SuiteError, match="no variant 'nope'.*there: other, short"):
        load(tmp_path, presets, body.replace('"other"', '["nope"]'))


def test_plan_skips_finished_runs_and_resumes_interrupted_ones(tmp_path, presets):
    s = load(tmp_path, presets, GRID + '\n[[experiment]]\nenv = "mcc"\nmethods = ["m3"]\n')
    runs = tmp_path / "runs" / "t"
    _finish(runs / "mcc-m1-s1", 2048, eval_step=2048)  # done
    _finish(runs / "mcc-m1-s2", 1024)  # interrupted after a checkpoint
    (runs / "mcc-m2-s1").mkdir(parents=True)  # started, no checkpoint yet
    (runs / "mcc-m2-s1" / "learner.log").write_text("crashed")
    p = {x.run.name: x for x in plan(s, tmp_path / "runs", tmp_path)}
    assert {k: v.status for k, v in p.items()} == {
        "mcc-m1-s1": "done",
        "mcc-m1-s2": "resume",
        "mcc-m2-s1": "restart",
        "mcc-m2-s2": "new",
        "mcc-m3-s1": "blocked",
    }
    assert p["mcc-m1-s2"].steps_done == 1024 and "demos/not-there.npz" in p["mcc-m3-s1"].note
    learner = Path("/bin/valex-learner")
    resume = command(p["mcc-m1-s2"], s, learner, 7447)
    assert resume == [
        str(learner),
        "train",
        "--resume",
        str(runs / "mcc-m1-s2"),
        "--listen",
        "tcp/127.0.0.1:7447",
        "--total-steps",
        "2048",
    ]
    restart = command(p["mcc-m2-s1"], s, learner, 7447)
    assert restart[:4] == [str(learner), "train", "--config", str(presets / "mcc-m2.toml")]
    assert restart[-1] == "--overwrite" and "--resume" not in restart
    new = command(p["mcc-m2-s2"], s, learner, 7447)
    assert (
        "--overwrite" not in new
        and new[new.index("--seed") + 1] == "2"
        and new[new.index("--run-dir") + 1] == str(runs / "mcc-m2-s2")
        and new[new.index("--set") : new.index("--set") + 2] == ["--set", "eval.episodes=2"]
    )
    # Killed after its final checkpoint but before eval.json: resumed to be evaluated, not retrained.
    _finish(runs / "mcc-m2-s2", 2048)
    late = inspect(next(r for r in s.runs if r.name == "mcc-m2-s2"), runs / "mcc-m2-s2", tmp_path)
    assert (late.status, late.steps_done) == ("resume", 2048) and "lacks its evaluation" in late.note
    # A larger budget turns a finished run into one to resume.
    s2 = load(tmp_path, presets, GRID.replace("2048", "4096"))
    assert plan(s2, tmp_path / "runs", tmp_path)[0].status == "resume"


def test_dry_run_shows_the_plan_and_runs_nothing(tmp_path, presets, capsys, monkeypatch):
    monkeypatch.setenv("VALEX_LEARNER_BIN", str(tmp_path / "missing-learner"))
    assert (
        valex(
            [
                "experiment",
                "--suite",
                str(suite_file(tmp_path, presets, GRID)),
                "--dry-run",
                "--runs-dir",
                str(tmp_path / "runs"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert out.count("new ") == 4 and "--listen tcp/127.0.0.1:<free port>" in out and "8,192 env steps to train" in out
    assert "missing-learner not found" in out and not (tmp_path / "runs").exists()


def test_a_missing_learner_binary_is_an_error(tmp_path, presets, capsys, monkeypatch):
    monkeypatch.setenv("VALEX_LEARNER_BIN", str(tmp_path / "missing-learner"))
    assert (
        valex(["experiment", "--suite", str(suite_file(tmp_path, presets, GRID)), "--runs-dir", str(tmp_path / "r")])
        == 2
    )
    assert "VALEX_LEARNER_BIN" in capsys.readouterr().err


def test_a_suite_runs_once_then_is_skipped(tmp_path, presets, capsys, monkeypatch):
    fake = tmp_path / "fake-learner"
    fake.write_text(FAKE.format(python=sys.executable))
    fake.chmod(0o755)
    calls = tmp_path / "calls.jsonl"
    monkeypatch.setenv("VALEX_LEARNER_BIN", str(fake))
    monkeypatch.setenv("FAKE_LOG", str(calls))
    monkeypatch.setenv("FAKE_FAIL", "mcc-m2-s2")
    args = [
        "experiment",
        "--suite",
        str(suite_file(tmp_path, presets, GRID)),
        "--runs-dir",
        str(tmp_path / "runs"),
        "--local-actors",
        "3",
    ]
    assert valex(args) == 1  # one run failed; the others still ran
    err = capsys.readouterr().err
    assert "FAILED   mcc-m2-s2 (exit 1)" in err and "told to fail" in err and "learner.log" in err
    argvs = [json.loads(line) for line in calls.read_text().splitlines()]
    assert len(argvs) == 4 and all(a[a.index("--local-actors") + 1] == "3" for a in argvs)
    log = (tmp_path / "runs" / "t" / "mcc-m1-s1" / "learner.log").read_text()
    assert log.startswith("# valex experiment t: new") and "trained 2048 steps" in log
    monkeypatch.delenv("FAKE_FAIL")
    assert valex(args) == 0  # only the failed run again
    argvs = [json.loads(line) for line in calls.read_text().splitlines()]
    assert len(argvs) == 5 and "--overwrite" in argvs[-1] and "mcc-m2-s2" in " ".join(argvs[-1])
    assert valex(args) == 0
    assert len(calls.read_text().splitlines()) == 5
    assert "all 4 runs done" in capsys.readouterr().err


@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_kill_stops_the_suite_and_its_learner_and_the_next_call_resumes(tmp_path, presets, stop):
    import signal
    import subprocess
    import time

    fake = tmp_path / "fake-learner"
    fake.write_text(FAKE.format(python=sys.executable))
    fake.chmod(0o755)
    calls = tmp_path / "calls.jsonl"
    env = {
        **os.environ,
        "VALEX_LEARNER_BIN": str(fake),
        "FAKE_LOG": str(calls),
        "FAKE_HANG": "1",
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(Path(__import__("valex").__file__).parent.parent), os.environ.get("PYTHONPATH")])
        ),
    }
    suite = suite_file(tmp_path, presets, '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\ntotal_steps = 2048\n')
    args = [
        sys.executable,
        "-m",
        "valex.cli",
        "experiment",
        "--suite",
        str(suite),
        "--runs-dir",
        str(tmp_path / "runs"),
    ]
    p = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = tmp_path / "runs" / "t" / "mcc-m1-s1" / "checkpoints" / "00000001" / "state.json"
    deadline = time.time() + 30
    while not ck.exists():
        assert p.poll() is None and time.time() < deadline, p.communicate()
        time.sleep(0.05)
    time.sleep(0.3)
    p.send_signal(getattr(signal, stop))  # to the runner only: it passes SIGINT on to the learner
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "run the same command again" in err, err
    assert "interrupted" in (ck.parents[2] / "learner.log").read_text()
    env.pop("FAKE_HANG")
    r = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    last = json.loads(calls.read_text().splitlines()[-1])
    assert last[:3] == ["train", "--resume", str(ck.parents[2])] and last[-2:] == ["--total-steps", "2048"]
    log = (ck.parents[2] / "learner.log").read_text()
    assert "interrupted" in log and "# valex experiment t: resume" in log  # appended, not replaced


def test_a_real_short_run(tmp_path, presets, learner_bin, monkeypatch, capsys):
    """MountainCar M1, 2048 steps, through the real learner and a local actor."""
    monkeypatch.setenv("VALEX_LEARNER_BIN", str(learner_bin))
    suite = suite_file(tmp_path, presets, '[[experiment]]\nenv = "mcc"\nmethods = ["m1"]\ntotal_steps = 2048\n')
    args = ["experiment", "--suite", str(suite), "--runs-dir", str(tmp_path / "runs")]
    assert valex(args) == 0, capsys.readouterr().err
    run = tmp_path / "runs" / "t" / "mcc-m1-s1"
    assert json.loads((run / "eval.json").read_text())["global_step"] == 2048
    assert "final evaluation" in (run / "learner.log").read_text()
    assert (run / "actors" / "actor-0.log").exists()
    capsys.readouterr()
    assert valex(args + ["--dry-run"]) == 0
    assert "done     mcc-m1-s1" in capsys.readouterr().out
