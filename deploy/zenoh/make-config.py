#!/usr/bin/env python3
"""Writes the zenoh JSON5 configs of a secured valex deployment: TLS with mutual authentication
and, on routers, access control that binds every actor to its own keys by its certificate's
common name (CN = actor id). Standard library only, so it runs on a router host without valex.

  make-config.py router --run RUN --actors a0 a1 ... --certs DIR --name NAME [--learner CN] [--router CN ...]
                        [--env-server CN=ENV ...] [--env-client CN=ENV[+ENV...] ...]
  make-config.py client --certs DIR --name NAME

`router` is the config of whichever process the clients connect to: `zenohd -c FILE`, or the learner
itself (`valex-learner train --zenoh-config FILE --listen tls/0.0.0.0:7447`, the default topology).
`client` is an actor's (`valex-actor --zenoh-config FILE --connect tls/ROUTER:7447`) or, with a
zenohd router, the learner's. Zenoh 1.10 has no per-subject substitution in key expressions, so
the ACL holds one subject and one rule set per actor: regenerate it when the actor list changes.
Endpoints are not written: every valex program sets them from --listen / --connect.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

NAME = re.compile(r"[A-Za-z0-9_.\-]{1,128}")  # one key chunk, as protocol/src/keys.rs

ACTOR_STREAMS = ("hello", "rollout", "episode")  # keys an actor puts on, one per actor id


def tls(certs: Path, name: str, listens: bool) -> dict:
    """The TLS link section: the CA every side trusts and this participant's key pair.
    enable_mtls makes a listener demand a client certificate (where the router learns the CN)
    and a connecting side present one."""
    pem, key = str(certs / f"{name}.pem"), str(certs / f"{name}.key")
    section = {
        "root_ca_certificate": str(certs / "ca.pem"),
        "enable_mtls": True,
        "connect_certificate": pem,
        "connect_private_key": key,
        "verify_name_on_connect": True,
    }
    if listens:
        section.update(listen_certificate=pem, listen_private_key=key)
    return {"link": {"tls": section}}


def rule(rule_id: str, flow: str, messages: list, key_exprs: list) -> dict:
    return {"id": rule_id, "flows": [flow], "permission": "allow", "messages": messages, "key_exprs": key_exprs}


def env_rules(k: str, servers: dict, clients: dict) -> dict:
    """Rules per CN for the environment server (`valex serve-env --run RUN --name ENV`): a server CN
    may serve only its env's keys; a client CN may use, of the envs it is listed for, only its own
    subtree `env/ENV/client/CN/**` (open, reset, step, close queries and its sessions' fast-path
    `act/*` and `obs/*`) and the server's liveliness token (`alive`). The server ties each session
    to the subtree that opened it, so no client can step, read or answer for another's."""
    per_cn: dict = {}
    for cn, env in servers.items():
        keys = [f"{k}/env/{env}/**"]
        per_cn.setdefault(cn, []).extend(
            [
                rule(
                    f"env-server-{cn}-in",
                    "ingress",
                    ["declare_queryable", "reply", "declare_subscriber", "put", "liveliness_token"],
                    keys,
                ),
                rule(f"env-server-{cn}-out", "egress", ["query", "put", "declare_subscriber"], keys),
            ]
        )
    for cn, envs in clients.items():
        keys = [key for env in envs for key in (f"{k}/env/{env}/client/{cn}/**", f"{k}/env/{env}/alive")]
        per_cn.setdefault(cn, []).extend(
            [
                rule(
                    f"env-client-{cn}-in",
                    "ingress",
                    ["query", "put", "declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                    keys,
                ),
                rule(f"env-client-{cn}-out", "egress", ["reply", "put", "liveliness_token"], keys),
                # The server's declarations span every client's subtree (`client/*/...`): a client
                # must see them to route its queries and puts, and learns from them nothing but
                # that the server is there (the data it may send or receive stays its own subtree's).
                rule(
                    f"env-client-{cn}-declarations",
                    "egress",
                    ["declare_queryable", "declare_subscriber"],
                    [key for env in envs for key in (f"{k}/env/{env}/client/*/*", f"{k}/env/{env}/client/*/act/*")],
                ),
            ]
        )
    return per_cn


def acl(
    run: str,
    actors: list,
    learner: str | None,
    routers: list,
    env_servers: dict | None = None,
    env_clients: dict | None = None,
) -> dict:
    """Default deny. An actor may put only on its own hello / rollout / episode keys and hold only
    its own liveliness token; it may subscribe to and query the weights, subscribe to control,
    and receive what the learner sends. Only the learner (a client CN, when zenohd routes) may put
    on weights and control; peer routers forward everything under the run."""
    k = f"valex/{run}"
    rules, subjects, policies = [], [], []
    common = [
        rule("actor-in", "ingress", ["declare_subscriber"], [f"{k}/weights", f"{k}/control"]),
        rule("actor-query", "ingress", ["query"], [f"{k}/weights"]),
        rule(
            "actor-learner-token-in", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [f"{k}/learner"]
        ),
        rule("actor-from-learner", "egress", ["put"], [f"{k}/weights", f"{k}/control"]),
        rule("actor-replies", "egress", ["reply", "declare_queryable"], [f"{k}/weights"]),
        rule("actor-learner-token-out", "egress", ["liveliness_token"], [f"{k}/learner"]),
        # The learner's subscriptions, announced to actors so their publishers know someone listens.
        rule("actor-subscribers", "egress", ["declare_subscriber"], [f"{k}/{s}/*" for s in ACTOR_STREAMS]),
    ]
    rules += common
    common_ids = [r["id"] for r in common]
    for a in actors:
        own = [
            rule(f"actor-{a}-put", "ingress", ["put"], [f"{k}/{s}/{a}" for s in ACTOR_STREAMS]),
            rule(f"actor-{a}-token", "ingress", ["liveliness_token"], [f"{k}/alive/{a}"]),
        ]
        rules += own
        subjects.append({"id": f"actor-{a}", "cert_common_names": [a]})
        policies.append({"id": f"actor-{a}", "rules": common_ids + [r["id"] for r in own], "subjects": [f"actor-{a}"]})
    if learner:
        mine = [
            rule("learner-put", "ingress", ["put"], [f"{k}/weights", f"{k}/control"]),
            rule("learner-serve", "ingress", ["declare_queryable", "reply"], [f"{k}/weights"]),
            rule("learner-subscribe", "ingress", ["declare_subscriber"], [f"{k}/{s}/*" for s in ACTOR_STREAMS]),
            rule("learner-alive", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [f"{k}/alive/*"]),
            rule("learner-token", "ingress", ["liveliness_token"], [f"{k}/learner"]),
            rule(
                "learner-out",
                "egress",
                ["put", "query", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber"],
                [f"{k}/**"],
            ),
        ]
        rules += mine
        subjects.append({"id": "learner", "cert_common_names": [learner]})
        policies.append({"id": "learner", "rules": [r["id"] for r in mine], "subjects": ["learner"]})
    if routers:
        everything = [
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
            "liveliness_query",
            "declare_liveliness_subscriber",
        ]
        rules += [
            rule("router-in", "ingress", everything, [f"{k}/**"]),
            rule("router-out", "egress", everything, [f"{k}/**"]),
        ]
        subjects.append({"id": "routers", "cert_common_names": list(routers)})
        policies.append({"id": "routers", "rules": ["router-in", "router-out"], "subjects": ["routers"]})
    # A CN that is also an actor or the learner gets the env rules in its own policy (one subject per CN).
    by_cn = {cn: pol for s_, pol in zip(subjects, policies, strict=True) for cn in s_["cert_common_names"]}
    for cn, extra in env_rules(k, env_servers or {}, env_clients or {}).items():
        rules += extra
        if cn in by_cn:
            by_cn[cn]["rules"] += [r["id"] for r in extra]
        else:
            subjects.append({"id": f"env-{cn}", "cert_common_names": [cn]})
            policies.append({"id": f"env-{cn}", "rules": [r["id"] for r in extra], "subjects": [f"env-{cn}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def transport(a, listens: bool) -> dict:
    section = tls(a.mount or a.certs, a.name, listens)
    if a.lease_ms:
        section["link"]["tx"] = {"lease": a.lease_ms}
    return section


def router_config(a) -> dict:
    return {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}},
        "transport": transport(a, listens=True),
        "access_control": acl(a.run, a.actors, a.learner, a.router, dict(a.env_server), dict(a.env_client)),
    }


def client_config(a) -> dict:
    return {"mode": "client", "scouting": {"multicast": {"enabled": False}}, "transport": transport(a, listens=False)}


def render(a, argv: list) -> str:
    config = router_config(a) if a.role == "router" else client_config(a)
    head = f"// Generated by deploy/zenoh/make-config.py {' '.join(argv)}\n// Regenerate rather than edit.\n"
    return head + json.dumps(config, indent=2) + "\n"


def pair(value: str) -> tuple:
    cn, sep, env = value.partition("=")
    if not sep or not cn or not env:
        raise argparse.ArgumentTypeError(f"{value!r}: expected CN=ENV")
    return cn, env


def parse(argv):
    ap = argparse.ArgumentParser(
        prog="make-config.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="role", required=True)
    for role, text in (
        ("router", "config of zenohd or of the learner as router: TLS listener, mTLS, ACL"),
        ("client", "config of an actor, or of the learner as a zenohd client: TLS connect"),
    ):
        p = sub.add_parser(role, help=text)
        p.add_argument(
            "--certs",
            type=Path,
            required=True,
            help="folder of ca.pem and NAME.pem / NAME.key (deploy/certs/make-certs.sh)",
        )
        p.add_argument("--name", required=True, help="this participant's certificate name (its CN)")
        p.add_argument(
            "--mount",
            type=Path,
            help="where the certificates will be on the host running the config "
            "(e.g. a Kubernetes Secret's mount path; default: --certs)",
        )
        p.add_argument(
            "--lease-ms",
            type=int,
            help="zenoh lease (default 10000): a silent peer is dropped after it, and a client starts reconnecting",
        )
        p.add_argument("-o", "--out", type=Path, help="file to write (default: stdout)")
        if role == "router":
            p.add_argument("--run", required=True, help="run name: the ACL covers valex/<run>/...")
            p.add_argument("--actors", nargs="*", default=[], metavar="ID", help="actor ids = their certificates' CNs")
            p.add_argument(
                "--learner", metavar="CN", help="the learner's CN, when it connects as a client (zenohd routes)"
            )
            p.add_argument(
                "--router", nargs="*", default=[], metavar="CN", help="CNs of peer routers this one meshes with"
            )
            p.add_argument(
                "--env-server",
                nargs="*",
                action="extend",  # repeatable as well as a list
                default=[],
                type=pair,
                metavar="CN=ENV",
                help="a `valex serve-env --name ENV` whose certificate is CN (one env per CN)",
            )
            p.add_argument(
                "--env-client",
                nargs="*",
                action="extend",
                default=[],
                type=lambda v: (pair(v)[0], pair(v)[1].split("+")),
                metavar="CN=ENV[+ENV]",
                help="a client (RemoteEnv, valex-learner eval) allowed to use these envs",
            )
    a = ap.parse_args(argv)
    envs = [n for cn, env in getattr(a, "env_server", []) for n in (cn, env)]
    envs += [n for cn, names in getattr(a, "env_client", []) for n in (cn, *names)]
    for n in (
        [a.name]
        + getattr(a, "actors", [])
        + ([a.learner] if getattr(a, "learner", None) else [])
        + getattr(a, "router", [])
        + envs
    ):
        if not NAME.fullmatch(n):
            ap.error(f"{n!r}: names must be 1-128 characters of A-Z a-z 0-9 _ - .")
    if a.role == "router" and len(set(a.actors)) != len(a.actors):
        ap.error("--actors lists an id twice")
    if a.role == "router" and not (a.actors or a.env_server):
        ap.error("nothing to allow: give --actors (training) and/or --env-server (environment server)")
    if a.role == "router" and a.run and not NAME.fullmatch(a.run):
        ap.error(f"--run {a.run!r}: must be 1-128 characters of A-Z a-z 0-9 _ - .")
    return a


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    a = parse(argv)
    missing = [p for p in (a.certs / "ca.pem", a.certs / f"{a.name}.pem", a.certs / f"{a.name}.key") if not p.is_file()]
    if missing:
        print(
            f"error: missing {', '.join(map(str, missing))} (make them with deploy/certs/make-certs.sh)",
            file=sys.stderr,
        )
        return 1
    text = render(a, argv)
    if a.out:
        a.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
