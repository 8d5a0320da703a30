"""``valex-actor``: steps Gymnasium environments and streams rollouts to the learner (docs/design.md §3).

Start-up: client session (retried), liveliness token, subscriptions to weights and control, Hello,
then the current Weights from the learner's queryable (Hello is re-sent while waiting, in case the
learner started after us). Then chunk after chunk: collect T×K steps with the newest Behaviour,
publish the Rollout, and in sync mode wait for strictly newer weights. Control messages are
handled between chunks, while waiting, and every few dozen steps inside a chunk. When the
learner's liveliness token comes back after going away (a learner killed and resumed from its
checkpoint, or a session lost and re-established), the actor starts over from Hello and takes the
new learner's weights whatever their version.

When our link drops for longer than the lease, whatever crossed it meanwhile (our chunk, the
learner's next weights) may be lost; the learner sees our token flap and sends Resync naming the
version it collects, and we fetch those weights or collect that chunk again (docs/design.md §4).

Exit status: 0 after Stop, SIGTERM/SIGINT or --max-chunks; 1 on a user-facing error (bad env,
weights that do not fit the env, no learner within --timeout); 3 when the learner rejects us.
Run it as its own program: a zenoh session must never be inherited through fork (docs/design.md §7).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import sys
import time

import gymnasium as gym
import numpy as np
import zenoh

from . import __version__
from . import protocol as p
from .collector import Collector
from .envs import BACKENDS, EnvSpec, env_spec_summary, make_vector_env
from .evaluation import Evaluator, eval_seed
from .policy import Behaviour
from .protocol import keys
from .transport import DEFAULT_CONNECT, ConfigFileError, get_one, open_session_retry, reliable_publisher
from .weights_log import WeightsLog

EXIT_OK, EXIT_ERROR, EXIT_REJECTED = 0, 1, 3
HELLO_EVERY_S = 2.0  # re-send Hello this often while no weights have arrived
QUERY_TIMEOUT_S = 1.0
WAIT_POLL_S = 0.002


class Shutdown(Exception):
    """Stop command or SIGTERM/SIGINT: leave cleanly with status 0."""


class Rejected(Exception):
    """The learner refused our Hello (Control::Reject)."""


class LearnerBack(Exception):
    """The learner's liveliness token reappeared after going away: a new learner, perhaps resumed
    from a checkpoint at an older version than ours. Its weights replace ours, whatever their version."""


class ActorError(Exception):
    """A user-facing failure, reported as one line on stderr with status 1."""


def default_actor_id() -> str:
    host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname())[:100] or "actor"
    return f"{host}-{os.getpid()}"


def check_compatible(w: p.Weights, spec: EnvSpec, env_id: str) -> None:
    """Weights made for another env would act nonsense (or crash numpy): refuse them."""
    problems = []
    if (w.obs_dim, w.act_dim) != (spec.obs_dim, spec.act_dim):
        problems.append(f"obs_dim/act_dim {w.obs_dim}/{w.act_dim} vs the env's {spec.obs_dim}/{spec.act_dim}")
    elif not (
        np.array_equal(np.asarray(w.act_low, np.float32), spec.act_low)
        and np.array_equal(np.asarray(w.act_high, np.float32), spec.act_high)
    ):
        problems.append(
            f"action bounds {list(w.act_low)}..{list(w.act_high)} vs the env's "
            f"{list(spec.act_low)}..{list(spec.act_high)}"
        )
    if problems:
        raise ActorError(
            f"weights v{w.version} do not fit {env_id}: {'; '.join(problems)} "
            "(is the learner configured for another environment?)"
        )


class Actor:
    def __init__(self, session, args, envs, first_obs):
        self.args = args
        self.run_name, self.actor_id = args.run, args.actor_id
        self.session = session
        self.spec = env_spec_summary(envs)
        self.token = session.liveliness().declare_token(keys.alive(self.run_name, self.actor_id))
        self.weights_sub = session.declare_subscriber(keys.weights(self.run_name))
        self.control_sub = session.declare_subscriber(keys.control(self.run_name))
        self.learner_sub = session.liveliness().declare_subscriber(keys.learner(self.run_name), history=True)
        self._learner_gone = False
        self.hello_pub = reliable_publisher(session, keys.hello(self.run_name, self.actor_id))
        self.rollout_pub = reliable_publisher(session, keys.rollout(self.run_name, self.actor_id))
        self.episode_pub = reliable_publisher(session, keys.episode(self.run_name, self.actor_id))
        self.collector = Collector(envs, first_obs, self.spec, self.actor_id, args.seed, self._publish_episode)
        self.evaluator = Evaluator(args.env, self.spec)
        self.weights: p.Weights | None = None
        self.behaviour: Behaviour | None = None
        self.pending_evals: list = []
        # The newest version a Resync named, until a chunk or fetched weights answer it.
        self.resync: int | None = None
        self._bad_logged: set = set()
        self.weights_log = WeightsLog(session, self.run_name, args.weights_log) if args.weights_log else None

    # ------------------------------------------------------------------ messages in

    def _decode(self, payload: bytes, cls):
        try:
            return p.decode(payload, cls)
        except p.ProtocolError as e:
            if (cls, e.reason) not in self._bad_logged:  # once per kind of fault, not per message
                self._bad_logged.add((cls, e.reason))
                self.warn(f"dropped a bad {cls.__name__} message: {e}")
            return None

    def _offer_weights(self, w: p.Weights | None) -> None:
        """Keeps the highest version seen (queries and publications may arrive in any order)."""
        if w is None or (self.weights is not None and w.version <= self.weights.version):
            return
        check_compatible(w, self.spec, self.args.env)
        try:
            behaviour = Behaviour(w)
        except ValueError as e:
            raise ActorError(str(e)) from None
        self.weights, self.behaviour = w, behaviour

    def poll_weights(self) -> None:
        while (s := self.weights_sub.try_recv()) is not None:
            self._offer_weights(self._decode(s.payload.to_bytes(), p.Weights))

    def poll_learner(self) -> None:
        """Raises :class:`LearnerBack` when the learner's token returns after a loss: a learner
        killed and resumed, or our link to it cut long enough for the session to drop."""
        while (s := self.learner_sub.try_recv()) is not None:
            if s.kind == zenoh.SampleKind.DELETE:
                self._learner_gone = True
            elif self._learner_gone:
                self._learner_gone = False
                raise LearnerBack()

    def poll_control(self) -> None:
        while (s := self.control_sub.try_recv()) is not None:
            c = self._decode(s.payload.to_bytes(), p.Control)
            if c is None or c.target not in (None, self.actor_id):
                continue
            if isinstance(c.command, p.Stop):
                raise Shutdown("stop requested by the learner")
            if isinstance(c.command, p.Reject):
                raise Rejected(c.command.reason)
            if isinstance(c.command, p.Resync):
                self.resync = max(self.resync or 0, c.command.policy_version)
                continue
            self.pending_evals.append(c.command)

    # ------------------------------------------------------------------ messages out

    def hello(self) -> p.Hello:
        return p.Hello(
            self.actor_id,
            self.args.env,
            self.args.num_envs,
            self.spec.obs_dim,
            self.spec.obs_layout,
            self.spec.act_dim,
            self.spec.act_low,
            self.spec.act_high,
            self.args.seed,
            socket.gethostname(),
            os.getpid(),
            f"valex {__version__} actor ({engine(self.args.backend)})",
        )

    def _publish_episode(self, stats: p.EpisodeStats) -> None:
        self.episode_pub.put(p.encode(stats))

    # ------------------------------------------------------------------ waiting

    def fetch_initial_weights(self) -> None:
        """Sends Hello and takes the queryable's weights. It returns only once a Hello has gone
        out while the learner's Hello subscription was known to this session: one published
        before is dropped, and weights can arrive before the next one (re-sent every 2 s), which
        would leave us unregistered, our chunks refused."""
        deadline = time.monotonic() + self.args.timeout
        hello, last_hello, delivered = p.encode(self.hello()), -HELLO_EVERY_S, False
        while self.weights is None or not delivered:
            now = time.monotonic()
            if now >= deadline:
                what = "no weights from a learner" if self.weights is None else "no route for Hello to the learner"
                raise ActorError(
                    f"{what} on run {self.run_name!r} within {self.args.timeout:g} s "
                    f"(connected to {self.args.connect}; is valex-learner running with this --run?)"
                )
            routed = self.hello_pub.matching_status.matching
            if (routed and not delivered) or (self.weights is None and now - last_hello >= HELLO_EVERY_S):
                self.hello_pub.put(hello)
                last_hello, delivered = now, delivered or routed
            self.poll_control()
            self.poll_weights()
            if self.weights is None:
                reply = get_one(self.session, keys.weights(self.run_name), QUERY_TIMEOUT_S)
                self._offer_weights(None if reply is None else self._decode(reply, p.Weights))
            if self.weights is None or not delivered:
                time.sleep(0.05)

    def fetch_resync_weights(self) -> None:
        """A Resync named a version newer than ours: a publication was lost while our link was
        down, so ask the learner's queryable for its current weights (kept pending if it fails)."""
        if self.resync is not None and self.resync > self.weights.version:
            reply = get_one(self.session, keys.weights(self.run_name), QUERY_TIMEOUT_S)
            self._offer_weights(None if reply is None else self._decode(reply, p.Weights))
        if self.resync is not None and self.resync <= self.weights.version:
            self.resync = None

    def wait_for_version(self, min_version: int, why: str, resync: bool = False) -> None:
        """Blocks (handling control, running evaluations that are ready) until weights of at least
        ``min_version`` are here, or fails after --timeout. With ``resync`` (the sync wait after a
        chunk of ``min_version - 1``), a Resync for that version returns early: the learner has no
        chunk of ours for it, so the caller collects one again rather than wait for ever."""
        deadline = time.monotonic() + self.args.timeout
        while True:
            self.poll_learner()
            self.poll_control()
            self.poll_weights()
            if resync and self.resync is not None:
                if self.resync == min_version - 1 == self.weights.version:
                    self.resync = None
                    self.log(f"resync: the learner has no chunk of ours for v{min_version - 1}; collecting it again")
                    return
                self.fetch_resync_weights()
            if self.weights.version >= min_version:
                return
            self.run_ready_evals()
            if time.monotonic() >= deadline:
                raise ActorError(
                    f"no weights of version >= {min_version} ({why}) within {self.args.timeout:g} s; "
                    f"newest seen is v{self.weights.version}"
                )
            time.sleep(WAIT_POLL_S)

    def wait_for_route(self) -> None:
        """Blocks until the learner's rollout subscription has reached this session. Right after
        a reconnect, zenoh drops a publication for which it knows no subscriber yet, silently;
        waiting here keeps a chunk from being lost that way (Resync covers the rest)."""
        if self.rollout_pub.matching_status.matching:
            return
        deadline = time.monotonic() + self.args.timeout
        while not self.rollout_pub.matching_status.matching:
            self.poll_learner()
            self.poll_control()
            if time.monotonic() >= deadline:
                raise ActorError(
                    f"no route to the learner's rollout subscriber on run {self.run_name!r} within "
                    f"{self.args.timeout:g} s (connected to {self.args.connect})"
                )
            time.sleep(0.01)

    # ------------------------------------------------------------------ evaluation

    def run_ready_evals(self) -> None:
        """Runs the pending evaluations whose policy version is available, in arrival order."""
        while self.pending_evals and self.pending_evals[0].policy_version <= self.weights.version:
            self._evaluate(self.pending_evals.pop(0))

    def run_all_evals(self) -> None:
        while self.pending_evals:
            self.wait_for_version(self.pending_evals[0].policy_version, "evaluation request")
            self.run_ready_evals()

    def _evaluate(self, req: p.Evaluate) -> None:
        beh = self.behaviour
        seed = eval_seed(self.args.seed, req.request_id)
        for ret, length, success in self.evaluator.run(beh, req.episodes, seed):
            self._publish_episode(
                p.EpisodeStats(self.actor_id, beh.version, 0, ret, length, success, 1.0, req.request_id)
            )
        self.log(f"evaluation {req.request_id}: {req.episodes} episodes with weights v{beh.version}")

    # ------------------------------------------------------------------ main loop

    def run(self) -> int:
        self.fetch_initial_weights()
        self.log(
            f"{self.actor_id}: {self.args.env} x{self.args.num_envs} ({self.args.backend}), weights v{self.weights.version} "
            f"({self.weights.method.name}, {'sync' if self.weights.plan.sync else 'async'}, "
            f"T={self.weights.plan.steps_per_chunk})"
        )
        chunks, started = 0, time.monotonic()
        while self.args.max_chunks is None or chunks < self.args.max_chunks:
            try:
                self.run_all_evals()
                rollout = self.collector.collect(self.behaviour, self.weights.plan.steps_per_chunk, self.poll_control)
                self.wait_for_route()
                self.rollout_pub.put(p.encode(rollout))
                if self.resync is not None and self.resync <= rollout.policy_version:
                    self.resync = None  # this chunk answers it
                chunks += 1
                if chunks % self.args.log_every == 0:
                    steps = chunks * rollout.t * rollout.k
                    self.log(
                        f"chunk {rollout.chunk_seq}: {steps} steps, {steps / (time.monotonic() - started):.0f} "
                        f"steps/s, weights v{rollout.policy_version}"
                    )
                if self.weights.plan.sync:
                    self.wait_for_version(
                        rollout.policy_version + 1, "sync mode: next weights after a chunk", resync=True
                    )
                else:
                    self.poll_learner()
                    self.poll_control()
                    self.poll_weights()
                    self.fetch_resync_weights()
            except LearnerBack:
                # The new learner knows nothing of us or of the old learner's requests.
                self.weights, self.behaviour, self.pending_evals, self.resync = None, None, [], None
                self.fetch_initial_weights()
                self.log(f"the learner is back: Hello re-sent, weights v{self.weights.version}")
        return EXIT_OK

    def close(self) -> None:
        self.evaluator.close()
        if self.weights_log is not None:
            self.weights_log.close()
        self.token.undeclare()

    def log(self, msg: str) -> None:
        """Progress and start-up lines, silenced by --quiet."""
        if not self.args.quiet:
            self.warn(msg)

    @staticmethod
    def warn(msg: str) -> None:
        print(f"valex-actor: {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- program


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="valex-actor",
        description="Steps Gymnasium environments and streams "
        "rollouts to the valex learner over zenoh. Exit status: 0 after Stop, SIGTERM/SIGINT "
        "or --max-chunks; 1 on an error; 3 when the learner rejects this actor.",
    )
    ap.add_argument(
        "--env", required=True, metavar="ID", help="Gymnasium environment id (Box obs, bounded Box actions)"
    )
    ap.add_argument("--num-envs", type=int, default=1, metavar="K", help="environments stepped together (default 1)")
    ap.add_argument(
        "--backend",
        choices=BACKENDS,
        default="gymnasium",
        help="what steps the K envs: gymnasium (default, any id, one env at a time in Python) or "
        "envpool (one C++ batch; Hopper-v5, HalfCheetah-v5, Walker2d-v5; pip install 'valex[envpool]'); "
        "evaluation episodes always step Gymnasium's env",
    )
    ap.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"learner or router endpoint, repeatable (default {DEFAULT_CONNECT})",
    )
    ap.add_argument(
        "--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (mode and endpoints are set on top)"
    )
    ap.add_argument(
        "--run", default="default", metavar="NAME", help="run name: key namespace valex/<run>/... (default 'default')"
    )
    ap.add_argument(
        "--actor-id", default=default_actor_id(), metavar="ID", help="this actor's name (default <hostname>-<pid>)"
    )
    ap.add_argument(
        "--seed", type=int, default=0, metavar="S", help="env i is seeded with S+i on its first reset (default 0)"
    )
    ap.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        metavar="SECONDS",
        help="longest wait for the learner's (next) weights before giving up (default 300)",
    )
    ap.add_argument("--max-chunks", type=int, metavar="N", help="stop after N chunks (tests)")
    ap.add_argument("--log-every", type=int, default=50, metavar="N", help="progress line every N chunks (default 50)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines (errors are still printed)")
    ap.add_argument(
        "--weights-log",
        metavar="FILE",
        help="append '<version> <unix time>' per Weights arrival (broadcast latency, bench/perf/scaling.py)",
    )
    args = ap.parse_args(argv)
    args.connect = args.connect or [DEFAULT_CONNECT]
    for name, value, low in (
        ("--num-envs", args.num_envs, 1),
        ("--seed", args.seed, 0),
        ("--log-every", args.log_every, 1),
        ("--max-chunks", args.max_chunks or 1, 1),
    ):
        if value < low:
            ap.error(f"{name} must be at least {low}, got {value}")
    if args.timeout <= 0:
        ap.error(f"--timeout must be positive, got {args.timeout}")
    return args


def engine(backend: str) -> str:
    """The env engine and its version, for Hello's software string."""
    if backend == "envpool":
        import envpool

        return f"envpool {envpool.__version__}, gymnasium {gym.__version__}"
    return f"gymnasium {gym.__version__}"


def _on_signal(signum, frame):
    # Once is enough: a second signal during the clean-up must not interrupt it.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise Shutdown(f"signal {signal.Signals(signum).name}")


def run(args) -> int:
    keys.check_name("run", args.run)
    keys.check_name("actor", args.actor_id)
    if args.zenoh_config and not os.path.isfile(args.zenoh_config):
        raise ActorError(f"--zenoh-config {args.zenoh_config}: no such file")
    try:
        envs, first_obs = make_vector_env(args.env, args.num_envs, args.seed, args.backend)
    except ValueError as e:
        raise ActorError(str(e)) from None
    try:
        session = open_session_retry(args.connect, args.timeout, config_file=args.zenoh_config)
        try:
            actor = Actor(session, args, envs, first_obs)
            try:
                return actor.run()
            finally:
                actor.close()
        finally:
            session.close()
    finally:
        envs.close()


def main(argv=None) -> int:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        return run(args)
    except Shutdown:
        return EXIT_OK
    except Rejected as e:
        print(f"valex-actor: rejected by the learner: {e}", file=sys.stderr)
        return EXIT_REJECTED
    except (ActorError, p.ProtocolError, ConnectionError, ConfigFileError) as e:
        print(f"valex-actor: error: {e}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
