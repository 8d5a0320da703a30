"""End to end on loopback: the Rust learner with local Python actors (`--local-actors`)."""

import dataclasses
import json
import os
import signal
import subprocess
import time
from pathlib import Path

from conftest import ROOT, free_port, run_name, sigstop

from valex.exported import load_policy

CONFIGS = ROOT / "tests" / "configs"
TIMING = ("wall_s", "time/", "ingest/mb", "ingest/queue_peak_mb")  # timing-dependent


def train(learner_bin, config, run_dir: Path, *extra, timeout=600, check=True):
    """Runs `valex-learner train` to the end; `config=None` resumes the run in `run_dir`."""
    source = (
        ["--config", str(config), "--run-dir", str(run_dir), "--name", run_name(Path(config).stem)]
        if config
        else ["--resume", str(run_dir)]
    )
    cmd = [str(learner_bin), "train", *source, "--listen", f"tcp/127.0.0.1:{free_port()}", *extra]
    env = {**os.environ, "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python")}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)
    if check:
        assert r.returncode == 0, f"exit {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr[-4000:]}"
    return r


def metrics(run_dir: Path) -> list:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def untimed(rows):
    return [{k: v for k, v in r.items() if not k.startswith(TIMING)} for r in rows]


def test_hopper_training_beats_the_barely_trained_policy(learner_bin, tmp_path):
    cfg = CONFIGS / "hopper-e2e.toml"
    train(learner_bin, cfg, tmp_path / "one", "--total-steps", "2048")
    before = json.loads((tmp_path / "one" / "eval.json").read_text())
    r = train(learner_bin, cfg, tmp_path / "full")
    after = json.loads((tmp_path / "full" / "eval.json").read_text())
    assert "final evaluation" in r.stdout
    assert after["episodes"] == 5 and before["episodes"] == 5
    # Untrained Hopper falls at once (return ≈ 10-100); 40k PPO steps make it hop.
    assert after["mean"] > before["mean"] + 100 and after["mean"] > 1.5 * before["mean"], (before, after)
    rows = metrics(tmp_path / "full")
    assert [r["iteration"] for r in rows] == list(range(1, 21))
    assert rows[-1]["global_step"] == 40960
    assert any((tmp_path / "full" / "tensorboard").iterdir())
    # The exported policy loads in Python without the learner and plays like the evaluated one.
    pol = load_policy(tmp_path / "full" / "policy")
    from valex.evaluation import Evaluator

    py_returns = [r for r, _, _ in Evaluator("Hopper-v5", pol.spec).run(pol, 3, seed=123)]
    assert abs(sum(py_returns) / 3 - after["mean"]) < 0.25 * after["mean"] + 50, (py_returns, after)


def test_async_mode_trains_with_bounded_policy_lag(learner_bin, tmp_path):
    r = train(learner_bin, CONFIGS / "pendulum-short.toml", tmp_path / "run", "--rollout-mode", "async")
    assert "trained" in r.stdout
    rows = metrics(tmp_path / "run")
    assert rows[-1]["global_step"] >= 3072
    lags = [x["charts/policy_lag"] for x in rows]
    assert all(0 <= lag <= 2 for lag in lags), lags  # max_policy_lag = 2 (default)
    assert json.loads((tmp_path / "run" / "eval.json").read_text())["episodes"] == 2


def test_a_second_run_into_the_same_folder_is_refused(learner_bin, tmp_path):
    cfg = CONFIGS / "pendulum-short.toml"
    train(learner_bin, cfg, tmp_path / "run", "--total-steps", "512")
    r = train(learner_bin, cfg, tmp_path / "run", "--total-steps", "512", check=False)
    assert r.returncode == 1 and "already holds a run" in r.stderr and "--resume" in r.stderr


def test_same_seed_in_sync_mode_gives_identical_metrics(learner_bin, tmp_path):
    cfg = CONFIGS / "pendulum-short.toml"
    train(learner_bin, cfg, tmp_path / "a")
    train(learner_bin, cfg, tmp_path / "b")
    a, b = untimed(metrics(tmp_path / "a")), untimed(metrics(tmp_path / "b"))
    assert len(a) == 6 and a == b
    assert (
        json.loads((tmp_path / "a" / "eval.json").read_text())["returns"]
        == json.loads((tmp_path / "b" / "eval.json").read_text())["returns"]
    )
    train(learner_bin, cfg, tmp_path / "c", "--seed", "4")
    c = untimed(metrics(tmp_path / "c"))
    assert c != a, "another seed gave the same run"


def test_resume_continues_versions_and_step_counters(learner_bin, tmp_path):
    cfg = CONFIGS / "pendulum-short.toml"
    run_dir = tmp_path / "run"
    cmd = [
        str(learner_bin),
        "train",
        "--config",
        str(cfg),
        "--run-dir",
        str(run_dir),
        "--name",
        run_name("resume"),
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--total-steps",
        str(512 * 400),
    ]
    env = {**os.environ, "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python")}
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 180
        while not (run_dir / "checkpoints" / "00000004").exists():
            assert p.poll() is None, p.communicate()[1][-3000:]
            assert time.time() < deadline, "no checkpoint at iteration 4"
            time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, err[-3000:]
    # SIGINT may land a few iterations after checkpoint 4: resume from the newest one, c.
    c = max(int(d.name) for d in (run_dir / "checkpoints").iterdir() if d.name.isdigit())
    assert c >= 4
    total = c + 3
    r = train(learner_bin, None, run_dir, "--total-steps", str(512 * total))
    assert f"trained {512 * total} steps in {total} iterations" in r.stdout, r.stdout
    rows = metrics(run_dir)
    assert [x["iteration"] for x in rows] == list(range(1, total + 1)), [x["iteration"] for x in rows]
    assert [x["policy_version"] for x in rows] == list(range(1, total + 1))
    assert [x["global_step"] for x in rows] == [512 * i for i in range(1, total + 1)]
    assert (run_dir / "checkpoints" / f"{total:08}").exists()
    # A finished run resumed without a larger budget says so.
    again = train(learner_bin, None, run_dir, "--total-steps", str(512 * total), check=False)
    assert again.returncode == 1 and "raise --total-steps" in again.stderr, again.stderr


def test_training_carries_on_when_an_actor_is_killed(learner_bin, tmp_path):
    cfg = CONFIGS / "pendulum-short.toml"
    run_dir = tmp_path / "run"
    env = {**os.environ, "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python")}
    name = run_name("kill")
    cmd = [
        str(learner_bin),
        "train",
        "--config",
        str(cfg),
        "--run-dir",
        str(run_dir),
        "--name",
        name,
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--total-steps",
        str(512 * 40),
    ]
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 180
        while not (run_dir / "metrics.jsonl").exists() or len(metrics(run_dir)) < 2:
            assert p.poll() is None and time.time() < deadline
            time.sleep(0.02)
        # Pendulum iterations take ~10 ms on a fast CPU: the kill lands with the learner stopped,
        # so the run cannot end before it.
        sigstop(p)
        try:
            assert len(metrics(run_dir)) < 38, "the run was almost over before the kill"
            pids = subprocess.run(
                ["pgrep", "-f", "--", f"--run {name} --actor-id actor-1"], capture_output=True, text=True
            ).stdout.split()
            assert pids, "actor-1 not found"
            for pid in pids:
                os.kill(int(pid), signal.SIGKILL)
        finally:
            p.send_signal(signal.SIGCONT)
        out, err = p.communicate(timeout=300)
    finally:
        p.kill()
    assert p.returncode == 0, err[-3000:]
    assert "trained 20480 steps in 40 iterations" in out
    assert "actor-1: died" in err and "restarting" in err, err[-3000:]


def test_learner_refuses_an_actor_of_another_environment(learner_bin, tmp_path):
    port = free_port()
    name = run_name("refuse")
    env = {**os.environ, "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python")}
    learner = subprocess.Popen(
        [
            str(learner_bin),
            "train",
            "--config",
            str(CONFIGS / "pendulum-short.toml"),
            "--run-dir",
            str(tmp_path / "run"),
            "--name",
            name,
            "--local-actors",
            "0",
            "--listen",
            f"tcp/127.0.0.1:{port}",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        actor = subprocess.run(
            [
                str(ROOT / ".venv" / "bin" / "python"),
                "-m",
                "valex.actor",
                "--env",
                "MountainCarContinuous-v0",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--run",
                name,
                "--actor-id",
                "stranger",
                "--timeout",
                "60",
            ],
            capture_output=True,
            text=True,
            timeout=90,
            env=env,
        )
    finally:
        learner.send_signal(signal.SIGINT)
        _, err = learner.communicate(timeout=30)
    assert actor.returncode == 3, actor.stderr
    assert "MountainCarContinuous-v0 differs from the run's Pendulum-v1" in actor.stderr
    assert "refused actor stranger" in err


def test_hostile_messages_during_training_are_dropped_and_counted(learner_bin, tmp_path):
    import numpy as np

    from valex import protocol as p
    from valex.protocol import keys
    from valex.transport import get_one, open_session_retry

    port, name, run_dir = free_port(), run_name("hostile"), tmp_path / "run"
    env = {**os.environ, "VALEX_PYTHON": str(ROOT / ".venv" / "bin" / "python")}
    proc = subprocess.Popen(
        [
            str(learner_bin),
            "train",
            "--config",
            str(CONFIGS / "pendulum-short.toml"),
            "--run-dir",
            str(run_dir),
            "--name",
            name,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--total-steps",
            str(512 * 200),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while not (run_dir / "metrics.jsonl").exists():
            assert proc.poll() is None and time.time() < deadline
            time.sleep(0.1)
        session = open_session_retry([f"tcp/127.0.0.1:{port}"], 10)
        t, k, d, a = 4, 1, 3, 1
        nan_obs = np.zeros((t + 1, k, d), np.float32)
        nan_obs[2, 0, 1] = np.nan
        z = lambda *s: np.zeros(s, np.float32)  # noqa: E731
        u = lambda *s: np.zeros(s, np.uint8)  # noqa: E731
        bad = p.Rollout(
            "mallory",
            0,
            0,
            t,
            k,
            d,
            a,
            nan_obs,
            z(t, k, a),
            z(t, k),
            u(t, k),
            z(t, k),
            z(t, k),
            u(t, k),
            u(t, k),
            z(0, d),
        )
        spoof = p.Rollout(
            "actor-0",
            0,
            0,
            t,
            k,
            d,
            a,
            z(t + 1, k, d),
            z(t, k, a),
            z(t, k),
            u(t, k),
            z(t, k),
            z(t, k),
            u(t, k),
            u(t, k),
            z(0, d),
        )
        pub = lambda key, b: session.put(key, b)  # noqa: E731
        route = session.declare_publisher(keys.rollout(name, "mallory"))
        deadline = time.time() + 60
        while not route.matching_status.matching:  # the learner's subscription has reached us
            assert time.time() < deadline, "no route to the learner's rollout subscriber"
            time.sleep(0.01)
        route.undeclare()
        pub(keys.rollout(name, "mallory"), b"\x00garbage")
        pub(keys.rollout(name, "mallory"), p.encode(bad))
        pub(keys.rollout(name, "mallory"), p.encode(spoof))  # actor-0's id on mallory's key
        newer = bytearray(p.encode(spoof))
        newer[4] = p.PROTOCOL_VERSION + 1
        pub(keys.hello(name, "mallory"), bytes(newer))
        # A Hello the learner accepts, then a chunk of another T than the plan's (128): before, a
        # registered actor's chunk of any T·K could fill a batch up to the payload limit.
        f64 = lambda *x: np.array(x, np.float64)  # noqa: E731
        hello = p.Hello("mallory", "Pendulum-v1", 1, d, "", a, f64(-2.0), f64(2.0), 0, "h", 1, "test")
        pub(keys.hello(name, "mallory"), p.encode(hello))
        pub(keys.rollout(name, "mallory"), p.encode(dataclasses.replace(spoof, actor_id="mallory")))
        # A round trip to the learner's queryable travels behind the puts: they have all arrived.
        assert get_one(session, keys.weights(name), 60) is not None
        session.close()
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    last = metrics(run_dir)[-1]
    assert last["ingest/invalid"] == 4, last
    # Logged once per sender per minute (the first reason), all counted.
    reasons = (
        "bad magic",
        "is not finite",
        "published on the key of",
        f"version {p.PROTOCOL_VERSION + 1} is not supported",
    )
    assert "dropped a message on valex/" in err and any(r in err for r in reasons), err[-3000:]
    assert "further ones from mallory are counted" in err
    assert err.count("dropped a message") == 1
    assert "actor mallory: chunk refused, T = 4, K = 1: the plan's T is 128" in err, err[-3000:]
    assert last["ingest/refused"] >= 1, last
