"""The env server's own cost, this checkout against another revision, interleaved on one machine
(docs/design.md §4 "Environment server"): for when the machine is shared and absolute times drift.

    .venv/bin/python tools/dev/env_server_ab.py [--baseline main] [--blocks 20] [--block-steps 200] [--out FILE]

The baseline's ``actor-py/valex`` is taken with ``git archive`` into a scratch directory. Three
comparisons, each alternating A (baseline) and B (this checkout) block by block, medians over all:

- ``in_process``: the server's handler called in this process on fast-path step requests
  (``EnvServer.handle("act", …)``, as bench/perf/env_server_rtt.py's ``handle_k*_us``), its time and
  that beyond the envs' own step calls (``server.last_step_s``), per env and K; beside them, K
  local envs stepped one after the other in the same blocks (``local_k*_step_us``) and each
  side's handling over that;
- ``client_codec``: the Python client's share of a step (``client_encode``, ``client_decode``
  as in bench/perf/env_server_rtt.py's breakdown: decoding the reply and its info dicts);
- ``served``: a `valex serve-env` of each revision in its own process and a Python client of the
  same revision in another, driven by this one block by block: round trips through
  ``EnvClient.step`` (actions from the returned observation), and each server's own handling
  time p50 and that beyond the envs' step calls as it logs them when stopped.

Ratios are A / B (above 1: B is faster). Writes nothing unless ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, machine, write_result  # noqa: E402

CONFIGS = [("MountainCarContinuous-v0", 1), ("Hopper-v5", 16)]
RUN = "ab"

# Both sides run this with their own valex first on sys.path: argv = endpoint, K, warm-up steps;
# then one line per block on stdin (its step count), answered with the block's round trips in µs.
CLIENT = """
import json, sys, time
import numpy as np
from valex.envserver import EnvClient
c = EnvClient("ab", [sys.argv[1]], "ab", num_envs=int(sys.argv[2]))
obs, _ = c.reset(seed=0)
a = int(np.prod(c.action_space.shape))
def steps(n):
    global obs
    out = []
    for _ in range(n):
        t = time.perf_counter()
        obs, _, term, trunc, _ = c.step(np.tanh(obs[:, np.arange(a) % obs.shape[1]]))
        out.append((time.perf_counter() - t) * 1e6)
        done = term | trunc
        if done.any():
            obs, _ = c.reset(mask=done)
    return out
steps(int(sys.argv[3]))
print("ready", flush=True)
for line in sys.stdin:
    print(json.dumps(steps(int(line))), flush=True)
c.close()
"""

HANDLING = re.compile(
    r"handling time p50 ([0-9.]+) us, p99 ([0-9.]+) us; steps beyond the envs' own calls "
    r"p50 ([0-9.na]+) us, p99 ([0-9.na]+) us(?:, of which sending the reply p50 ([0-9.na]+) us)?"
)


def baseline_tree(rev: str, into: Path) -> Path:
    """``actor-py/valex`` of ``rev`` under ``into``; returns the directory to put on sys.path."""
    archive = subprocess.run(["git", "archive", rev, "actor-py/valex"], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "actor-py"


def import_as(name: str, path: Path):
    """The valex package at ``path``/valex under another top-level name (its imports are relative)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        name, path / "valex" / "__init__.py", submodule_search_locations=[str(path / "valex")]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def median(xs) -> float:
    return round(float(np.median(xs)), 2)


def side(a: list, b: list) -> dict:
    ma, mb = median(a), median(b)
    return {"a": ma, "b": mb, "a_over_b": round(ma / mb, 2) if mb else None}


def policy(obs, act_size):
    return np.tanh(obs[:, np.arange(act_size) % obs.shape[1]])


# ----------------------------------------------------------------------------- in process


class Handler:
    """One session on an in-process EnvServer of one revision, stepped by fast-path requests."""

    def __init__(self, pkg, env_id: str, k: int):
        from importlib import import_module

        self.p = import_module(pkg.__name__ + ".protocol")
        self.server = import_module(pkg.__name__ + ".envserver.server").EnvServer(env_id, "ab", num_envs=k)
        p = self.p
        self.sid = p.decode_any(self.server.handle("spec", p.encode(p.EnvOpen("ab", k)))[1]).session
        self.reset = p.encode(p.EnvReset(self.sid, 0, np.zeros(0, np.uint8), ""))
        self.obs = p.decode_any(self.server.handle("reset", self.reset)[1]).obs
        self.seq = 0

    def block(self, n: int) -> tuple[list, list]:
        p, server, handled, beyond = self.p, self.server, [], []
        for _ in range(n):
            self.seq += 1
            request = p.encode(
                p.EnvAct(self.sid, self.seq, np.zeros(0, np.uint8), False, policy(self.obs, server.act_size))
            )
            t = time.perf_counter_ns()
            _, raw = server.handle("act", request, key_session=self.sid)
            dt = (time.perf_counter_ns() - t) / 1e3
            handled.append(dt)
            beyond.append(dt - server.last_step_s * 1e6)
            reply = p.decode_any(raw)
            self.obs = reply.obs
            if reply.terminated.any() or reply.truncated.any():
                self.obs = p.decode_any(server.handle("reset", self.reset)[1]).obs
        return handled, beyond


class Local:
    """K envs of ``gymnasium.make`` stepped one after the other, as bench/perf/env_server_rtt.py's
    ``local_k16_step_us`` (ended envs reset outside the timing)."""

    def __init__(self, env_id: str, k: int):
        import gymnasium as gym

        self.envs = [gym.make(env_id) for _ in range(k)]
        self.obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(self.envs)]).astype(np.float64)
        self.act_size = int(np.prod(self.envs[0].action_space.shape))

    def block(self, n: int) -> list:
        times = []
        for _ in range(n):
            actions = policy(self.obs, self.act_size).astype(self.envs[0].action_space.dtype)
            done = np.zeros(len(self.envs), bool)
            t = time.perf_counter_ns()
            for i, env in enumerate(self.envs):
                self.obs[i], _, term, trunc, _ = env.step(actions[i])
                done[i] = term or trunc
            times.append((time.perf_counter_ns() - t) / 1e3)
            for i in np.flatnonzero(done):
                self.obs[i] = self.envs[i].reset()[0]
        return times


def in_process(a_pkg, b_pkg, blocks: int, n: int) -> dict:
    out = {}
    for env_id, k in CONFIGS:
        ha, hb, local = Handler(a_pkg, env_id, k), Handler(b_pkg, env_id, k), Local(env_id, k)
        res = {"a": ([], []), "b": ([], [])}
        local_us = []
        steps = n if k == 1 else max(n // 10, 20)
        for i in range(blocks):
            for name, h in (("a", ha), ("b", hb)) if i % 2 == 0 else (("b", hb), ("a", ha)):
                handled, beyond = h.block(steps)
                res[name][0].extend(handled)
                res[name][1].extend(beyond)
            local_us.extend(local.block(steps))
        row = out[f"{env_id}_k{k}"] = {
            "handle_us": side(res["a"][0], res["b"][0]),
            "beyond_env_step_us": side(res["a"][1], res["b"][1]),
            f"local_k{k}_step_us": median(local_us),
        }
        row["handle_over_local"] = {x: round(row["handle_us"][x] / row[f"local_k{k}_step_us"], 3) for x in "ab"}
        print(env_id, k, json.dumps(out[f"{env_id}_k{k}"]), flush=True)
    return out


def client_codec(a_pkg, b_pkg, blocks: int, n: int) -> dict:
    """Encoding a K = 1 MountainCar step request; decoding its reply and infos (the server's own)."""
    from importlib import import_module

    def cases(pkg):
        p = import_module(pkg.__name__ + ".protocol")
        h = Handler(pkg, CONFIGS[0][0], 1)
        actions = policy(h.obs, h.server.act_size)
        request = p.encode(p.EnvAct(h.sid, 1, np.zeros(0, np.uint8), False, actions))
        reply = h.server.handle("act", request, key_session=h.sid)[1]
        return {
            "client_encode": lambda: p.encode(p.EnvAct(h.sid, 1, np.zeros(0, np.uint8), False, actions)),
            "client_decode": lambda: [json.loads(i) for i in p.decode_any(reply).infos],
        }

    ca, cb = cases(a_pkg), cases(b_pkg)
    out = {}
    for name in ca:
        res = {"a": [], "b": []}
        for i in range(blocks):
            for side_, fn in (("a", ca[name]), ("b", cb[name])) if i % 2 == 0 else (("b", cb[name]), ("a", ca[name])):
                for _ in range(n):
                    t = time.perf_counter_ns()
                    fn()
                    res[side_].append((time.perf_counter_ns() - t) / 1e3)
        out[f"{name}_us"] = side(res["a"], res["b"])
    print("client codec", json.dumps(out), flush=True)
    return out


# ----------------------------------------------------------------------------- served


class Served:
    """`valex serve-env` and a client of one revision, each in its own process."""

    def __init__(self, pythonpath: str, env_id: str, k: int):
        env = {**os.environ, "PYTHONPATH": pythonpath}
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.server = subprocess.Popen(
            [sys.executable, "-m", "valex.envserver", "--env", env_id, "--name", "ab", "--run", RUN]
            + ["--num-envs", str(k), "--listen", self.endpoint],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        while "serving" not in (line := self.server.stderr.readline()):
            if not line:
                sys.exit(f"serve-env did not start ({pythonpath})")
        self.client = subprocess.Popen(
            [sys.executable, "-c", CLIENT, self.endpoint, str(k), "200"],
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.client.stdout.readline().strip() == "ready"

    def block(self, n: int) -> list:
        self.client.stdin.write(f"{n}\n")
        self.client.stdin.flush()
        return json.loads(self.client.stdout.readline())

    def stop(self) -> tuple:
        self.client.stdin.close()
        self.client.wait(30)
        self.server.terminate()
        found = HANDLING.search(self.server.communicate(timeout=30)[1])
        if not found:
            return None, None, None
        return float(found[1]), float(found[3]), float(found[5]) if found[5] else None


def served(a_path: str, b_path: str, blocks: int, n: int) -> dict:
    out = {}
    for env_id, k in CONFIGS:
        sa, sb = Served(a_path, env_id, k), Served(b_path, env_id, k)
        rtt = {"a": [], "b": []}
        steps = n if k == 1 else max(n // 4, 20)
        for i in range(blocks):
            for name, s in (("a", sa), ("b", sb)) if i % 2 == 0 else (("b", sb), ("a", sa)):
                rtt[name].extend(s.block(steps))
        (ha, oa, _), (hb, ob, sending) = sa.stop(), sb.stop()
        row = {
            "rtt_p50_us": side(rtt["a"], rtt["b"]),
            "rtt_p99_us": {
                "a": round(float(np.percentile(rtt["a"], 99)), 1),
                "b": round(float(np.percentile(rtt["b"], 99)), 1),
            },
            "server_handling_p50_us": {"a": ha, "b": hb, "a_over_b": round(ha / hb, 2) if ha and hb else None},
            "server_beyond_env_step_p50_us": {"a": oa, "b": ob, "a_over_b": round(oa / ob, 2) if oa and ob else None},
            "b_server_sending_p50_us": sending,  # of the above, B's publisher.put (the baseline does not log it)
            "steps_each": len(rtt["a"]),
        }
        out[f"{env_id}_k{k}"] = row
        print(env_id, k, json.dumps(row), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="main", help="git revision to compare against (default main)")
    ap.add_argument("--blocks", type=int, default=20, help="blocks per side, alternating (default 20)")
    ap.add_argument("--block-steps", type=int, default=200, help="K = 1 steps per block; fewer at K = 16")
    ap.add_argument("--parts", nargs="+", default=["in_process", "client_codec", "served"])
    ap.add_argument("--out", type=Path, help="write the figures here (nothing is written without it)")
    args = ap.parse_args()
    here = ROOT / "actor-py"
    load_at_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        base = baseline_tree(args.baseline, Path(tmp))
        a_pkg, b_pkg = import_as("valex_a", base), import_as("valex_b", here)
        figures = {"baseline": args.baseline, "blocks": args.blocks, "block_steps": args.block_steps}
        if "in_process" in args.parts:
            figures["in_process"] = in_process(a_pkg, b_pkg, args.blocks, args.block_steps)
        if "client_codec" in args.parts:
            figures["client_codec"] = client_codec(a_pkg, b_pkg, args.blocks, args.block_steps)
        if "served" in args.parts:
            figures["served"] = served(str(base), str(here), args.blocks, args.block_steps)
    figures["loadavg_1m_at_start"] = load_at_start
    figures["machine"] = machine()
    notes = (
        "A = --baseline, B = this checkout; blocks alternate A/B, medians over all steps; a_over_b > 1: B faster. "
        "Server and client on one host over loopback TCP, not pinned."
    )
    if args.out:
        write_result("env-server-ab", figures, notes=notes, path=args.out)
    else:
        print(json.dumps({"figures": figures, "notes": notes}, indent=2))


if __name__ == "__main__":
    main()
