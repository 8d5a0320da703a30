"""Faults on the multi-host harness (deploy/multihost/): a router, a learner and two actors, each
in its own network namespace, over TLS with mutual authentication and the router's access
control. After every fault the run's books must balance (`books.audit`)."""

import contextlib
import json
import re
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT, run_name, sigstop

sys.path.insert(0, str(ROOT / "deploy" / "multihost"))
import books  # noqa: E402
import netns  # noqa: E402
from books import jsonl  # noqa: E402
from cluster import Cluster, wait_for  # noqa: E402

WHY_NOT = netns.available()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"multi-host harness unavailable: {WHY_NOT}")

CONFIG = ROOT / "tests" / "configs" / "mountaincar-multihost.toml"
ENV_ID = "MountainCarContinuous-v0"
BATCH = 512
PYTHON = ROOT / ".venv" / "bin" / "python"
CLIENT = ROOT / "tests" / "multihost_client.py"


@pytest.fixture
def lab():
    with netns.Lab(["router", "learner", "actor0", "actor1", "actor2"]) as lab:
        yield lab


def make_cluster(lab, tmp_path, learner_bin, **kw):
    c = Cluster(lab, tmp_path, run_name("mh"), 2, learner_bin, PYTHON, **kw)
    if not c.learner_routes:
        c.start_router()
    return c


def train(c, run_dir, iterations, *extra):
    return c.start_learner(
        run_dir, "--config", str(CONFIG), "--name", c.run, "--total-steps", str(BATCH * iterations), *extra
    )


def client(c, host, *args, timeout=120):
    r = c.lab.run(host, [PYTHON, CLIENT, *map(str, args)], timeout=timeout, env=c.env)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.splitlines()[-1])


def finish(c, learner, timeout=180):
    try:
        code = learner.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(
            f"learner still running after {timeout} s:\n{c.log('learner').read_text()[-3000:]}"
        ) from None
    assert code == 0, c.log("learner").read_text()[-3000:]


def assert_books_balance(run_dir, actors=("actor-0", "actor-1")):
    rows, batches, problems = books.audit(run_dir, actors)
    assert not problems, problems
    return rows, batches


# The lease of the clusters whose actors a test freezes while its client talks to the learner: far
# longer than any client takes, so nobody is dropped there (the flap tests below drop them).
LONG_LEASE_MS = 600_000
# A short lease for the flap tests: a pause or an outage of 2 × LEASE_S drops the sessions.
LEASE_S = 2.0


def versions_of(batches, actor):
    return [ch["version"] for b in batches for ch in b["chunks"] if ch["actor"] == actor]


def checkpoints(run_dir):
    """The iterations of the complete checkpoints (an interrupted write leaves `.tmp-*`)."""
    return sorted(int(d.name) for d in (run_dir / "checkpoints").iterdir() if d.name.isdigit())


def iterations(run_dir):
    return len(jsonl(run_dir / "metrics.jsonl"))


def left(c, actor, times=1):
    return lambda: c.log("learner").read_text().count(f"actor {actor} left") >= times


# MountainCar iterations take ~20 ms on a fast CPU, so a run of a few dozen of them ends within a
# second or two: a poll that sees the third iteration may come late. So each fault is set up
# with the actors frozen, and the run is long enough to leave most of it after the fault.
RUN_ITERATIONS = 64


@contextlib.contextmanager
def frozen(run_dir, actors, budget=RUN_ITERATIONS):
    """SIGSTOPs the actors, so the sync learner can finish at most the batch whose chunks are
    already in, and what the block does (a fault, a client talking to the learner) lands before
    the run's end whatever the machine's speed; yields the iterations done by then."""
    for a in actors:
        sigstop(a)
    try:
        at = iterations(run_dir)
        assert at < budget - 2, f"the run was almost over before the fault ({at} of {budget} iterations)"
        yield at
    finally:
        for a in actors:
            a.send_signal(signal.SIGCONT)


def test_a_killed_actor_is_logged_and_a_restarted_one_rejoins_with_current_weights(lab, tmp_path, learner_bin):
    c = make_cluster(lab, tmp_path, learner_bin)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, 40)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("4 iterations", lambda: iterations(run_dir) >= 4, 60, [learner], poll=0.005)
    with frozen(run_dir, actors, 40):
        actors[1].send_signal(signal.SIGKILL)
    wait_for("the learner logs the loss", lambda: "actor actor-1 left" in c.log("learner").read_text(), 30, [learner])
    killed_at = len(jsonl(run_dir / "metrics.jsonl"))
    wait_for(
        "2 iterations without actor-1", lambda: len(jsonl(run_dir / "metrics.jsonl")) >= killed_at + 2, 60, [learner]
    )
    current = jsonl(run_dir / "metrics.jsonl")[-1]["policy_version"]
    c.start_actor(1, ENV_ID, seed=5000)
    finish(c, learner)
    log = c.log("learner").read_text()
    assert "actor actor-1 is back" in log, log[-3000:]
    first = re.findall(r"actor-1: \S+ x2 \(\w+\), weights v(\d+)", c.log("actor-1").read_text())
    assert len(first) == 2 and int(first[1]) >= current, first  # the restart started from current weights
    _, batches = assert_books_balance(run_dir)
    ones = versions_of(batches, "actor-1")
    assert any(v >= current for v in ones), ones
    assert len(ones) < len(batches), "actor-1 was in every batch: it was never missing"
    assert len(versions_of(batches, "actor-0")) == len(batches)


def test_actors_reconnect_after_their_links_are_down_for_5_s(lab, tmp_path, learner_bin):
    # A 2 s lease: the outage drops the sessions, so this is a reconnection, not TCP retransmission.
    c = make_cluster(lab, tmp_path, learner_bin, lease_ms=2000)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, 30)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("4 iterations", lambda: iterations(run_dir) >= 4, 60, [learner], poll=0.005)
    with frozen(run_dir, actors, 30):
        lab.link("actor0", False)
        lab.link("actor1", False)
    before = jsonl(run_dir / "metrics.jsonl")[-1]["policy_version"]
    time.sleep(5)
    lab.link("actor0", True)
    lab.link("actor1", True)
    finish(c, learner)
    log = c.log("learner").read_text()
    assert "actor actor-0 left" in log and "actor actor-0 is back" in log, log[-3000:]
    _, batches = assert_books_balance(run_dir)
    for a in ("actor-0", "actor-1"):
        assert any(v > before + 1 for v in versions_of(batches, a)), (a, before, versions_of(batches, a))


def test_a_killed_learner_resumes_from_its_checkpoint_and_the_same_actors_stream_again(lab, tmp_path, learner_bin):
    c = make_cluster(lab, tmp_path, learner_bin)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, 400)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("checkpoint 6", lambda: (run_dir / "checkpoints" / "00000006").exists(), 60, [learner])
    learner.send_signal(signal.SIGKILL)
    learner.wait()
    checkpoint = checkpoints(run_dir)[-1]
    # What a kill during a checkpoint write leaves (its own pid's temporary folder, complete or
    # not): --resume must neither use nor keep it.
    leftover = run_dir / "checkpoints" / f".tmp-{checkpoint + 2:08}-999999"
    leftover.mkdir()
    (leftover / "state.json").write_text("{}")
    total = checkpoint + 8
    resumed = c.start_learner(run_dir, "--resume", str(run_dir), "--total-steps", str(BATCH * total))
    finish(c, resumed)
    assert not leftover.exists(), "--resume kept the unfinished checkpoint write"
    # Ours, and the learner's own if the kill landed in a write (it does, now and then).
    assert re.search(r"removed [12] unfinished checkpoint write", c.log("learner").read_text())
    for a in actors:  # never restarted: they stop when the resumed learner says so
        assert a.wait(timeout=30) == 0
    rows, batches = assert_books_balance(run_dir)
    assert len(rows) == total and rows[-1]["global_step"] == BATCH * total
    for a in ("actor-0", "actor-1"):
        assert versions_of(batches, a) == list(range(total)), a
        assert "the learner is back" in c.log(a).read_text()


def test_a_client_without_a_valid_certificate_is_refused(lab, tmp_path, learner_bin):
    c = make_cluster(lab, tmp_path, learner_bin)
    other_ca = tmp_path / "other-ca"
    subprocess.run(
        ["bash", ROOT / "deploy/certs/make-certs.sh", other_ca, "actor=actor-0"], check=True, capture_output=True
    )
    subprocess.run(
        [
            sys.executable,
            ROOT / "deploy/zenoh/make-config.py",
            "client",
            "--certs",
            other_ca,
            "--name",
            "actor-0",
            "-o",
            tmp_path / "forged.json5",
        ],
        check=True,
    )
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(c.certs / "ca.pem")}}}}))
    time.sleep(0.5)
    assert client(c, "actor0", "connect", c.config("actor-0"), c.endpoint)["connected"], "the control case fails"
    for config in (no_cert, tmp_path / "forged.json5", ""):
        r = client(c, "actor0", "connect", config, c.endpoint if config else c.endpoint.replace("tls/", "tcp/"))
        assert not r["connected"], config
    # The actor program says so and gives up after its --timeout.
    r = lab.run(
        "actor0",
        [
            PYTHON,
            "-m",
            "valex.actor",
            "--env",
            ENV_ID,
            "--connect",
            c.endpoint,
            "--zenoh-config",
            no_cert,
            "--run",
            c.run,
            "--actor-id",
            "actor-0",
            "--timeout",
            "2",
        ],
        env=c.env,
    )
    assert r.returncode == 1 and "cannot reach a learner or router" in r.stderr, r.stderr[-2000:]


@pytest.mark.parametrize("learner_routes", [False, True], ids=["zenohd-role", "learner-as-router"])
def test_the_router_refuses_an_actor_on_another_actors_key_or_the_weights_key(
    lab, tmp_path, learner_bin, learner_routes
):
    c = make_cluster(
        lab, tmp_path, learner_bin, extra=("actor-2", "actor-3"), learner_routes=learner_routes, lease_ms=LONG_LEASE_MS
    )
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, RUN_ITERATIONS)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("2 iterations", lambda: iterations(run_dir) >= 2, 60, [learner], poll=0.005)
    with frozen(run_dir, actors):
        seen = client(c, "actor2", "intrude", c.config("actor-2"), c.endpoint, c.run, "actor-2", c.config("actor-3"))
    assert seen == {"weights_reply": True, "marker": 0, "forged_stop": 0}, seen
    finish(c, learner)
    rows, batches = assert_books_balance(run_dir)
    last = rows[-1]
    # Only the garbage on the intruder's own key got through: the path was open, the ACL closed the rest.
    assert last["ingest/invalid"] == 1 and last.get("ingest/invalid_bad_magic") == 1, last
    assert last["ingest/stale"] == 0 and last["ingest/refused"] == 0, last
    assert all(ch["seq"] < 10**9 for b in batches for ch in b["chunks"])
    assert rows[-1]["global_step"] == BATCH * RUN_ITERATIONS


def test_bad_messages_are_dropped_and_counted_by_reason(lab, tmp_path, learner_bin):
    c = make_cluster(lab, tmp_path, learner_bin, extra=("actor-2",), lease_ms=LONG_LEASE_MS)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, RUN_ITERATIONS)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("2 iterations", lambda: iterations(run_dir) >= 2, 60, [learner], poll=0.005)
    with frozen(run_dir, actors):
        sent = client(c, "actor2", "inject", c.config("actor-2"), c.endpoint, c.run, "actor-2")["sent"]
    finish(c, learner)
    rows, _ = assert_books_balance(run_dir)
    last = rows[-1]
    reasons = ["bad_magic", "short_header", "malformed", "too_large", "unsupported_version", "shape", "invalid"]
    for reason in reasons:
        assert last.get(f"ingest/invalid_{reason}") == 1, (reason, sent, last)
    assert last.get("ingest/invalid_non_finite") == 2  # the chunk and the episode
    assert last["ingest/invalid"] == len(reasons) + 2
    # The chunk of another env's spaces, and a well-formed chunk from a client that never sent a
    # Hello (the books audit above checks it was not trained).
    assert last["ingest/refused"] == 2
    assert last["global_step"] == BATCH * RUN_ITERATIONS


# Flaps: a session dropped for longer than the lease, then back. Whatever crossed the link
# meanwhile may be lost (a chunk, a weights publication); the learner sends Resync to each actor
# whose token flapped until it delivers, so every run completes with its books balanced.
ROLES = pytest.mark.parametrize("learner_routes", [False, True], ids=["zenohd-role", "learner-as-router"])


def flap_cluster(lab, tmp_path, learner_bin, learner_routes, budget=RUN_ITERATIONS, poll=0.005):
    c = make_cluster(lab, tmp_path, learner_bin, lease_ms=int(LEASE_S * 1000), learner_routes=learner_routes)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, budget)
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("3 iterations", lambda: iterations(run_dir) >= 3, 120, [learner], poll=poll)
    return c, run_dir, learner, actors


def assert_completed(c, run_dir, learner, budget=RUN_ITERATIONS):
    """Every step of the budget trained, the books balanced. An actor still reconnecting when the
    others have delivered is left out of that batch (partial after 5 s), so the budget may take
    an iteration or two more than the budget's iterations, never a step less."""
    finish(c, learner)
    rows, batches = assert_books_balance(run_dir)
    assert rows[-1]["global_step"] >= BATCH * budget, rows[-1]
    assert rows[-2]["global_step"] < BATCH * budget, [r["global_step"] for r in rows]


@ROLES
def test_actors_paused_past_the_lease_are_resynced_and_the_run_completes(lab, tmp_path, learner_bin, learner_routes):
    c, run_dir, learner, actors = flap_cluster(lab, tmp_path, learner_bin, learner_routes)
    with frozen(run_dir, actors, RUN_ITERATIONS):
        for a in c.actor_ids:  # dropped: the learner saw their tokens go
            wait_for(f"{a} dropped", left(c, a), 120, [learner])
        time.sleep(LEASE_S)  # paused for at least 2 × the lease in all
    assert_completed(c, run_dir, learner)
    log = c.log("learner").read_text()
    assert all(f"actor {a} is back" in log for a in c.actor_ids), log[-3000:]


@ROLES
def test_one_actors_link_cut_past_the_lease_is_resynced_and_the_run_completes(
    lab, tmp_path, learner_bin, learner_routes
):
    c, run_dir, learner, actors = flap_cluster(lab, tmp_path, learner_bin, learner_routes)
    with frozen(run_dir, actors, RUN_ITERATIONS):  # cut while nothing moves: the run cannot end meanwhile
        lab.link("actor0", False)
    try:
        wait_for("actor-0 dropped", left(c, "actor-0"), 120, [learner])
        time.sleep(LEASE_S)
    finally:
        lab.link("actor0", True)
    cut_at = iterations(run_dir)
    assert_completed(c, run_dir, learner)
    assert "actor actor-0 is back" in c.log("learner").read_text()
    _, batches = assert_books_balance(run_dir)
    assert any(v >= cut_at for v in versions_of(batches, "actor-0")), (cut_at, versions_of(batches, "actor-0"))


@ROLES
def test_a_learner_paused_past_the_lease_resumes_with_the_same_actors(lab, tmp_path, learner_bin, learner_routes):
    # Where the pause landed is read while the learner is stopped (every finished iteration's
    # row is flushed).
    budget = RUN_ITERATIONS
    c, run_dir, learner, actors = flap_cluster(lab, tmp_path, learner_bin, learner_routes, budget)
    sigstop(learner)
    paused_at = iterations(run_dir)
    try:
        assert paused_at < budget - 1, f"the run ended before the pause ({paused_at} of {budget} iterations)"
        # The actors' side: with the learner silent, each one's session (or the router's copy of
        # the learner's) lapses after the lease; nothing here to wait on but the clock.
        time.sleep(2.5 * LEASE_S)
    finally:
        learner.send_signal(signal.SIGCONT)
    assert_completed(c, run_dir, learner, budget)
    _, batches = assert_books_balance(run_dir)
    for a in c.actor_ids:
        assert any(v > paused_at for v in versions_of(batches, a)), (a, paused_at, versions_of(batches, a))
    for a in actors:  # never restarted: they stop when the learner says so
        assert a.wait(timeout=60) == 0


def test_a_stalled_run_names_the_links_it_has_and_when_each_actor_was_last_seen(lab, tmp_path, learner_bin):
    c = make_cluster(lab, tmp_path, learner_bin, lease_ms=LONG_LEASE_MS)
    run_dir = tmp_path / "run"
    learner = train(c, run_dir, 40, "--set", "actors.stall_timeout_s=3")
    actors = [c.start_actor(i, ENV_ID) for i in range(2)]
    wait_for("2 iterations", lambda: iterations(run_dir) >= 2, 120, [learner], poll=0.005)
    with frozen(run_dir, actors, 40):  # connected but silent: the learner gives up after 3 s
        code = learner.wait(timeout=120)
    log = c.log("learner").read_text()
    assert code == 1 and "no message from any actor for 3 s" in log, log[-3000:]
    # The link it actually has (to the router on its TLS endpoint), not the config's default.
    assert f"→ {c.endpoint}" in log, log[-3000:]
    assert re.search(r"actor-0 \d+ s ago \(live\), actor-1 \d+ s ago \(live\)", log), log[-3000:]
