"""The real ``valex-actor`` program against a fake learner written in Python (a zenoh router session
on a free loopback port): every Rollout invariant, sync pacing, async pick-up, evaluation, control
and exit statuses. Pendulum-v1 is deterministic given its seed and actions, so the test re-simulates
the actor's envs and checks every observation, reward and flag it sent."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import free_port, run_name
from fake_learner import FakeLearner, actor_env, make_weights, router, start_actor, wait_exit

from valex import protocol as p
from valex.envs import env_spec_summary, make_vector_env
from valex.evaluation import Evaluator, eval_seed
from valex.policy import Behaviour, Mlp, Normalizer, kl_divergence, log_prob

ENV, K, SEED, T = "Pendulum-v1", 2, 11, 16
LOW, HIGH = np.array([-2], np.float32), np.array([2], np.float32)


@pytest.fixture(scope="module")
def hub():
    port = free_port()
    session = router(port)
    yield port, session
    session.close()


@pytest.fixture
def learner(hub):
    port, session = hub
    fake = FakeLearner(session, run_name("actor"))
    yield port, fake
    fake.close()


def weights(rng, version, sync=True, **kw):
    """Random πi/πe with λ at the median KL over Pendulum-like states, so both policies act."""
    w = make_weights(rng, version, 3, 1, LOW, HIGH, steps=T, sync=sync, **kw)
    obs = rng.uniform([-1, -1, -8], [1, 1, 8], (256, 3)).astype(np.float32)
    mu_i, mu_e = (Mlp(q)(Normalizer(w.obs_norm)(obs)) for q in (w.exploit, w.explore))
    w.lambda_ = float(np.median(kl_divergence(mu_i, w.exploit.log_std, mu_e, w.explore.log_std)))
    return w


def check_decisions(r: p.Rollout, w: p.Weights):
    """KL, selection and behaviour log-prob recomputed from the weights that acted."""
    x = Normalizer(w.obs_norm)(r.obs[:-1].reshape(-1, 3))
    mu_i, mu_e = Mlp(w.exploit)(x), Mlp(w.explore)(x)
    kl = kl_divergence(mu_i, w.exploit.log_std, mu_e, w.explore.log_std)
    np.testing.assert_allclose(r.kl.ravel(), kl, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(r.selected.ravel(), (r.kl.ravel() <= np.float32(w.lambda_)).astype(np.uint8))
    explore = r.selected.ravel() == 1
    mu = np.where(explore[:, None], mu_e, mu_i)
    log_std = np.where(explore[:, None], w.explore.log_std, w.exploit.log_std)
    np.testing.assert_allclose(
        r.behavior_logp.ravel(), log_prob(r.actions.reshape(-1, 1), mu, log_std), rtol=1e-5, atol=1e-5
    )


def test_sync_actor_streams_exact_chunks_evaluates_and_stops(learner):
    port, fake = learner
    rng = np.random.default_rng(7)
    fake.serve(weights(rng, 1))
    actor = start_actor(
        port, fake.run, "--env", ENV, "--num-envs", str(K), "--seed", str(SEED), "--actor-id", "e2e-actor"
    )
    try:
        hello = fake.next(fake.hello, p.Hello, 20)
        assert hello is not None, "no Hello"
        assert (hello.actor_id, hello.env_id, hello.num_envs, hello.obs_dim, hello.act_dim, hello.seed) == (
            "e2e-actor",
            ENV,
            K,
            3,
            1,
            SEED,
        )
        assert hello.pid == actor.pid and list(hello.act_low) == [-2] and list(hello.act_high) == [2]
        alive = [
            str(r.ok.key_expr)
            for r in fake.session.liveliness().get(f"valex/{fake.run}/alive/*", timeout=5)
            if r.ok is not None
        ]
        assert alive == [f"valex/{fake.run}/alive/e2e-actor"], alive

        chunks = []
        for n in range(28):  # 448 steps: two Pendulum episodes (200 steps) per env
            r = fake.next(fake.rollout, p.Rollout, 20)
            assert r is not None, f"chunk {n} did not arrive"
            assert (r.actor_id, r.policy_version, r.chunk_seq, r.t, r.k, r.obs_dim, r.act_dim) == (
                "e2e-actor",
                n + 1,
                n,
                T,
                K,
                3,
                1,
            )
            if n in (0, 5):  # sync: one chunk per version, then it waits
                assert fake.next(fake.rollout, p.Rollout, 0.5) is None, "sent a second chunk for one version"
            if n == 3:  # a Stop for another actor is not ours
                fake.control(p.Stop(), target="someone-else")
            chunks.append(r)
            fake.serve(weights(rng, n + 2))

        # Every decision, and the env's answer to every (clipped) action, re-derived.
        envs, obs0 = make_vector_env(ENV, K, SEED)
        np.testing.assert_array_equal(chunks[0].obs[0], obs0)
        done_total = 0
        for prev, r in zip([None] + chunks, chunks, strict=False):
            if prev is not None:
                np.testing.assert_array_equal(r.obs[0], prev.obs[T])
            check_decisions(r, fake.sent[r.policy_version])
            assert np.isfinite(r.actions).all()
            finals = []
            for t in range(T):
                obs, rew, term, trunc, info = envs.step(np.clip(r.actions[t], LOW, HIGH))
                np.testing.assert_array_equal(r.obs[t + 1], obs.astype(np.float32))
                np.testing.assert_allclose(r.rewards[t], rew, rtol=1e-6)
                np.testing.assert_array_equal(r.terminated[t], term)
                np.testing.assert_array_equal(r.truncated[t], trunc)
                finals += [info["final_obs"][k] for k in np.flatnonzero(term | trunc)]
            assert r.final_obs.shape == (len(finals), 3)
            if finals:
                np.testing.assert_array_equal(r.final_obs, np.stack(finals).astype(np.float32))
            done_total += int((r.terminated | r.truncated).sum())
        assert (np.abs(np.concatenate([c.actions for c in chunks])) > 2).any(), "no action needed clipping"

        # One EpisodeStats per episode end, with return, length and exploit share of that episode.
        episodes = fake.drain(fake.episode, p.EpisodeStats, 0.5)
        assert done_total == 4 and len(episodes) == done_total
        rewards = np.concatenate([c.rewards for c in chunks]).astype(np.float64)
        selected = np.concatenate([c.selected for c in chunks])
        for e in episodes:
            assert e.eval_request is None and e.success is None and e.length == 200
            end = {0: 199, 1: 399}[[x.env_index for x in episodes[: episodes.index(e)]].count(e.env_index)]
            steps = slice(end - 199, end + 1)
            assert e.episode_return == pytest.approx(rewards[steps, e.env_index].sum(), rel=1e-5)
            assert e.exploit_share == pytest.approx(float((selected[steps, e.env_index] == 0).mean()), abs=1e-6)
            assert e.policy_version == end // T + 1

        # Evaluate now (current version) and for a version not yet published (the actor waits for it).
        current = max(fake.sent)  # the actor has collected with it and waits for the next
        fake.control(p.Evaluate(request_id=9, episodes=2, policy_version=current), target="e2e-actor")
        fake.control(p.Evaluate(request_id=10, episodes=1, policy_version=current + 1))
        evals = [fake.next(fake.episode, p.EpisodeStats, 20) for _ in range(2)]
        assert fake.next(fake.episode, p.EpisodeStats, 0.5) is None, "evaluated before the version existed"
        fake.serve(weights(rng, current + 1))
        evals.append(fake.next(fake.episode, p.EpisodeStats, 20))
        assert [(e.eval_request, e.policy_version) for e in evals] == [(9, current), (9, current), (10, current + 1)]
        spec = env_spec_summary(envs)
        for req, version, got in ((9, current, evals[:2]), (10, current + 1, evals[2:])):
            ref = list(Evaluator(ENV, spec).run(Behaviour(fake.sent[version]), len(got), eval_seed(SEED, req)))
            assert [(e.episode_return, e.length, e.exploit_share) for e in got] == [
                (pytest.approx(ret, rel=1e-9), length, 1.0) for ret, length, _ in ref
            ]

        fake.control(p.Stop())
        code, err = wait_exit(actor)
        assert code == 0, err
    finally:
        actor.kill()


def test_sync_actor_answers_resync_with_a_new_chunk_or_the_weights_it_missed(learner):
    """The two losses a dropped session can cause (docs/design.md §3): the actor's chunk of v
    never reached the learner, or the learner's v + 1 never reached the actor."""
    port, fake = learner
    rng = np.random.default_rng(5)
    fake.serve(weights(rng, 1))
    actor = start_actor(port, fake.run, "--env", ENV, "--num-envs", str(K), "--seed", str(SEED), "--actor-id", "rs")
    try:
        first = fake.next(fake.rollout, p.Rollout, 20)
        assert first is not None and (first.policy_version, first.chunk_seq) == (1, 0)
        assert fake.next(fake.rollout, p.Rollout, 0.5) is None, "waits for v2 after its chunk of v1"
        # "Lost" chunk: the learner still collects v1 and asks again; a Resync for another actor
        # is not ours.
        fake.control(p.Resync(1), target="someone-else")
        assert fake.next(fake.rollout, p.Rollout, 0.5) is None
        fake.control(p.Resync(1), target="rs")
        again = fake.next(fake.rollout, p.Rollout, 20)
        assert again is not None and (again.policy_version, again.chunk_seq) == (1, 1)
        np.testing.assert_array_equal(again.obs[0], first.obs[T])  # the envs went on: a new chunk
        assert fake.next(fake.rollout, p.Rollout, 0.5) is None, "one Resync, one chunk"
        # "Lost" weights: v2 exists (the queryable serves it) but its publication never came.
        fake.serve(weights(rng, 2), publish=False)
        fake.control(p.Resync(2), target="rs")
        third = fake.next(fake.rollout, p.Rollout, 20)
        assert third is not None and (third.policy_version, third.chunk_seq) == (2, 2)
        check_decisions(third, fake.sent[2])
        fake.control(p.Stop())
        code, err = wait_exit(actor)
        assert code == 0, err
    finally:
        actor.kill()


def test_async_actor_does_not_wait_and_picks_up_newer_weights(learner):
    port, fake = learner
    rng = np.random.default_rng(3)
    fake.serve(weights(rng, 1, sync=False))
    actor = start_actor(port, fake.run, "--env", ENV, "--num-envs", str(K), "--max-chunks", "40")
    try:
        first = fake.next(fake.rollout, p.Rollout, 20)
        assert first is not None and first.policy_version == 1
        fake.serve(weights(rng, 5, sync=False))
        got = [first] + fake.drain(fake.rollout, p.Rollout, 2.0)
        assert [r.chunk_seq for r in got] == list(range(40))
        versions = [r.policy_version for r in got]
        assert versions == sorted(versions) and versions[-1] == 5 and set(versions) == {1, 5}
        for r in got:
            check_decisions(r, fake.sent[r.policy_version])
        code, err = wait_exit(actor)
        assert code == 0, err
    finally:
        actor.kill()


def test_async_actor_fetches_the_weights_a_resync_names(learner):
    port, fake = learner
    rng = np.random.default_rng(4)
    fake.serve(weights(rng, 1, sync=False))
    actor = start_actor(port, fake.run, "--env", ENV, "--num-envs", str(K), "--max-chunks", "100000")
    try:
        assert fake.next(fake.rollout, p.Rollout, 20).policy_version == 1
        fake.serve(weights(rng, 3, sync=False), publish=False)  # a publication it never got
        fake.control(p.Resync(3))
        deadline = time.monotonic() + 30
        while (r := fake.next(fake.rollout, p.Rollout, 20)) is not None and r.policy_version == 1:
            assert time.monotonic() < deadline, "still on v1"
        assert r is not None and r.policy_version == 3
        check_decisions(r, fake.sent[3])
    finally:
        actor.kill()


def test_reject_exits_3_with_the_reason(learner):
    port, fake = learner
    actor = start_actor(port, fake.run, "--env", ENV, "--actor-id", "refused")
    try:
        assert fake.next(fake.hello, p.Hello, 20) is not None
        fake.control(p.Reject("obs_dim 3 does not match the run's 11"), target="refused")
        code, err = wait_exit(actor)
        assert code == 3 and "rejected by the learner: obs_dim 3 does not match the run's 11" in err, err
    finally:
        actor.kill()


def test_weights_for_another_env_exit_1_with_a_clear_message(learner):
    port, fake = learner
    fake.serve(make_weights(np.random.default_rng(0), 4, 4, 1, LOW, HIGH))
    code, err = wait_exit(start_actor(port, fake.run, "--env", ENV))
    assert code == 1 and "weights v4 do not fit Pendulum-v1: obs_dim/act_dim 4/1 vs the env's 3/1" in err, err
    assert "Traceback" not in err


def test_no_weights_within_timeout_exits_1(learner):
    port, fake = learner
    code, err = wait_exit(start_actor(port, fake.run, "--env", ENV, "--timeout", "2"))
    assert code == 1 and f"no weights from a learner on run '{fake.run}' within 2 s" in err, err


def test_bad_env_exits_1_without_traceback():
    proc = start_actor(free_port(), run_name("bad"), "--env", "CartPole-v1", "--timeout", "2")
    code, err = wait_exit(proc)
    assert code == 1 and "CartPole-v1: action space Discrete(2) is not a Box" in err and "Traceback" not in err, err


def test_missing_zenoh_config_exits_1():
    code, err = wait_exit(
        start_actor(free_port(), run_name("cfg"), "--env", ENV, "--zenoh-config", "/nonexistent.json5")
    )
    assert code == 1 and "--zenoh-config /nonexistent.json5: no such file" in err, err


def test_actor_started_before_the_learner_connects_and_exits_0_on_sigterm():
    port, run = free_port(), run_name("late")
    actor = start_actor(port, run, "--env", ENV, "--timeout", "30")
    try:
        time.sleep(1.5)  # the actor is retrying its connection
        session = router(port)
        fake = FakeLearner(session, run)
        try:
            assert fake.next(fake.hello, p.Hello, 20) is not None, "Hello was not re-sent"
            fake.serve(weights(np.random.default_rng(1), 1), publish=False)  # queryable only
            assert fake.next(fake.rollout, p.Rollout, 20) is not None
            actor.send_signal(signal.SIGTERM)  # waiting for v2 (sync)
            code, err = wait_exit(actor)
            assert code == 0, err
        finally:
            fake.close()
            session.close()
    finally:
        actor.kill()


def test_help_describes_the_options():
    r = subprocess.run(
        [sys.executable, "-m", "valex.actor", "--help"], capture_output=True, text=True, timeout=30, env=actor_env()
    )
    assert r.returncode == 0
    for option in (
        "--env",
        "--num-envs",
        "--connect",
        "--zenoh-config",
        "--run",
        "--actor-id",
        "--seed",
        "--timeout",
        "--max-chunks",
        "--quiet",
    ):
        assert option in r.stdout
