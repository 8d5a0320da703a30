"""``valex``: the actor-side command line: `probe` (transport self-check), `eval` (an exported
policy) and `record-expert` (demonstrations for GAIL)."""

from __future__ import annotations

import argparse
import sys

from .transport import DEFAULT_CONNECT


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="valex", description="valex actor-side tools")
    sub = ap.add_subparsers(dest="command", required=True)
    from . import report
    from .envserver import serve
    from .tools import experiment, onnx_export  # each adds its subcommand and runs it (args.func)

    for tool in (experiment, report, onnx_export, serve):
        tool.add_parser(sub)
    pr = sub.add_parser("probe", help="transport self-check against `valex-learner probe`")
    pr.add_argument("--connect", action="append", help=f"learner or router endpoint (default {DEFAULT_CONNECT})")
    pr.add_argument("--run", default="probe", help="run name (key namespace valex/<run>/...)")
    pr.add_argument("--actor", default="probe-actor", help="actor id")
    pr.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the learner")
    ev = sub.add_parser("eval", help="evaluate an exported policy (runs/<name>/policy) with its mean action")
    ev.add_argument("policy", help="policy folder written by valex-learner (runs/<name>/policy), or an .onnx file")
    ev.add_argument("--episodes", type=int, default=10)
    ev.add_argument(
        "--onnx", action="store_true", help="POLICY is an .onnx file (valex export-onnx): run it with onnxruntime"
    )
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--env", help="environment id (default: the one the policy was trained on)")
    ev.add_argument("--allow-import", action="store_true", help=_ALLOW_IMPORT_HELP)
    ev.add_argument(
        "--which",
        choices=["exploit", "explore"],
        default="exploit",
        help="πi (exploit, default) or, for M2/M3 runs, πe (explore)",
    )
    rec = sub.add_parser("record-expert", help="run an expert and write its demonstrations (.npz) for GAIL")
    rec.add_argument("--env", help="environment id (default with --policy: the one it was trained on)")
    rec.add_argument("--episodes", type=int, default=1000)
    rec.add_argument("--out", required=True, help="demonstrations file to write, e.g. demos/<name>.npz")
    rec.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    rec.add_argument(
        "--keep",
        choices=["success", "all"],
        help="episodes to keep (default: success where the env reports it, else all)",
    )
    rec.add_argument(
        "--policy",
        help="exported learner policy (runs/<run>/policy) as the expert, with its mean "
        "action; without it the roundabout autopilot drives",
    )
    rec.add_argument("--allow-import", action="store_true", help=_ALLOW_IMPORT_HELP)
    rec.add_argument("--no-yield", action="store_true", help="autopilot without its yield rule (a weaker baseline)")
    args = ap.parse_args(argv)
    try:
        if hasattr(args, "func"):
            return args.func(args)
        if args.command == "probe":
            from . import probe

            probe.run(args.connect or [DEFAULT_CONNECT], args.run, args.actor, args.timeout)
        elif args.command == "eval":
            _eval(args)
        elif args.command == "record-expert":
            _record_expert(args)
    except (TimeoutError, ConnectionError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


_ALLOW_IMPORT_HELP = (
    "let a policy file's env id of the form module:Env import its module (gymnasium does, "
    "running that module's code); without it such an id is refused unless --env names it"
)


def _policy_env_id(env_id: str, allow_import: bool) -> str:
    """The env id a policy file names, refused when gymnasium would import code for it: a policy
    folder is data someone handed over, and ``module:Env`` runs ``module`` on ``gym.make``."""
    if ":" in env_id and not allow_import:
        module = env_id.split(":", 1)[0]
        raise ValueError(
            f"the policy's env id {env_id!r} makes gymnasium import the module {module!r}: "
            "pass --env to name the environment yourself, or --allow-import if you trust the policy"
        )
    return env_id


def _eval(args) -> None:
    import json

    import numpy as np

    from .evaluation import Evaluator
    from .exported import load_policy

    if args.onnx or args.policy.endswith(".onnx"):
        from .tools.onnx_export import OnnxPolicy

        pol = OnnxPolicy(args.policy)
    else:
        pol = load_policy(args.policy, args.which)
    env_id = args.env or _policy_env_id(pol.env_id, args.allow_import)
    returns = [r for r, _, _ in Evaluator(env_id, pol.spec).run(pol, args.episodes, args.seed)]
    print(
        json.dumps(
            {
                "env_id": env_id,
                "policy": getattr(pol, "which", args.which),
                "episodes": len(returns),
                "returns": returns,
                "mean": float(np.mean(returns)),
                "std": float(np.std(returns)),
            }
        )
    )


def _record_expert(args) -> None:
    import json

    import numpy as np

    from .tools.experts import record

    env_id = args.env
    if env_id is None:
        if args.policy is None:
            raise ValueError("--env is required without --policy")
        from .exported import load_policy

        env_id = _policy_env_id(load_policy(args.policy).env_id, args.allow_import)
    s = record(
        env_id,
        args.episodes,
        args.out,
        seed=args.seed,
        keep=args.keep,
        policy_dir=args.policy,
        yield_=not args.no_yield,
    )
    print(
        json.dumps(
            {
                "env_id": s.env_id,
                "source": s.source,
                "out": str(args.out),
                "episodes": s.episodes,
                "successes": s.successes,
                "success_rate": s.success_rate,
                "kept": s.kept,
                "kept_episodes": s.kept_episodes,
                "transitions": s.transitions,
                "mean_return": float(np.mean(s.returns)),
                "seconds": round(s.seconds, 2),
            }
        )
    )


if __name__ == "__main__":
    sys.exit(main())
