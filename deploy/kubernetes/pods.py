"""The pod layout of the manifests here, run as processes in network namespaces (one per pod,
deploy/multihost/netns.py) the way a cluster would run it: every container's command, args, env
(values and metadata.name), volume mounts (Secret items, ConfigMap, PersistentVolumeClaim) and
ports are read from the YAML, and a Service name resolves to its pod's address. So a wrong
argument, path, port or name in a manifest makes the layout fail as it would on a cluster.

What stands in for the cluster: the image is this checkout (valex-learner and valex-actor on
PATH, configs/ at /opt/valex/configs, as the Dockerfile lays them out); the Secrets and the
ConfigMap hold what `make-secrets.sh --files-only` writes (a Secret: its own folder's files only);
a volume is bind-mounted at its mountPath in the
pod's own mount namespace (a missing mount point is made, and removed afterwards); Services map
to pod addresses with no port translation, so a Service must use its pod's containerPort; an
emptyDir at /tmp is the host's /tmp; securityContext, resources and NetworkPolicies are checked
statically (tests/test_launchers.py), not enforced here (processes run as root).
Pods start in dependency order (the router listening first), where a cluster would restart a
learner that found no router yet. Root only.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "deploy" / "multihost"))
import netns  # noqa: E402

MANIFESTS = sorted(HERE.glob("*.yaml"))
# The image's file system as the Dockerfile builds it, from this checkout.
IMAGE_DIRS = {"/opt/valex/configs": ROOT / "configs"}
WORKDIR = "/opt/valex"
# Host settings that reach every process on a node (older OpenBLAS builds need them here).
NODE_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def load(paths=MANIFESTS) -> list:
    return [doc for p in paths for doc in yaml.safe_load_all(Path(p).read_text()) if doc]


def expand(text: str, env: dict) -> str:
    """Kubernetes' $(VAR) expansion of command and args: $(NAME) becomes the container's variable
    if it has one and stays as written if not; $$ is a literal $."""
    out, i = [], 0
    while i < len(text):
        if text[i] == "$" and i + 1 < len(text):
            nxt = text[i + 1]
            if nxt == "$":
                out.append("$")
                i += 2
                continue
            if nxt == "(":
                end = text.find(")", i + 2)
                if end != -1:
                    name = text[i + 2 : end]
                    out.append(env.get(name, f"$({name})"))
                    i = end + 1
                    continue
        out.append(text[i])
        i += 1
    return "".join(out)


@dataclass
class Pod:
    name: str
    labels: dict
    container: dict
    volumes: dict  # volume name -> its spec
    ports: list = field(default_factory=list)

    def env(self) -> dict:
        env = {}
        for e in self.container.get("env", []):
            if "value" in e:
                env[e["name"]] = str(e["value"])
            elif e.get("valueFrom", {}).get("fieldRef", {}).get("fieldPath") == "metadata.name":
                env[e["name"]] = self.name
            else:
                raise ValueError(
                    f"pod {self.name}: env {e['name']}: only value and fieldRef metadata.name are modelled"
                )
        return env

    def argv(self, env: dict) -> list:
        if "command" not in self.container:
            raise ValueError(f"pod {self.name}: no command (the image has no entry point of its own)")
        return [expand(str(a), env) for a in self.container["command"] + self.container.get("args", [])]


def pods(docs: list) -> list:
    """One Pod per replica of each Deployment and StatefulSet: a StatefulSet's pods are <name>-<i>,
    a Deployment's get a generated suffix, as on a cluster."""
    out = []
    for d in docs:
        if d["kind"] not in ("Deployment", "StatefulSet"):
            continue
        spec = d["spec"]
        template = spec["template"]
        (container,) = template["spec"]["containers"]
        volumes = {v["name"]: v for v in template["spec"].get("volumes", [])}
        for i in range(spec.get("replicas", 1)):
            name = f"{d['metadata']['name']}-{i}" if d["kind"] == "StatefulSet" else f"{d['metadata']['name']}-7c9d-{i}"
            ports = [p["containerPort"] for p in container.get("ports", [])]
            out.append(Pod(name, template["metadata"]["labels"], container, volumes, ports))
    return out


def services(docs: list, all_pods: list) -> dict:
    """Service name -> the pod it resolves to. Refuses a Service whose port differs from its pod's
    containerPort: without kube-proxy no translation happens here."""
    out = {}
    for d in docs:
        if d["kind"] != "Service":
            continue
        sel = d["spec"]["selector"]
        chosen = [p for p in all_pods if all(p.labels.get(k) == v for k, v in sel.items())]
        if not chosen:
            raise ValueError(f"service {d['metadata']['name']}: its selector {sel} matches no pod")
        for port in d["spec"].get("ports", []):
            target = port.get("targetPort", port["port"])
            if target not in chosen[0].ports or port["port"] != target:
                raise ValueError(
                    f"service {d['metadata']['name']}: port {port['port']} -> {target}, "
                    f"pod {chosen[0].name} declares {chosen[0].ports}"
                )
        out[d["metadata"]["name"]] = chosen[0]
    return out


def volume_source(pod: Pod, name: str, secrets: Path, claims: Path, stage: Path) -> Path:
    """The folder a volume shows: a Secret's keys (only ``items`` when listed), a ConfigMap's
    files, a claim's folder (shared by every pod that mounts it), or an empty folder."""
    v = pod.volumes.get(name)
    if v is None:
        raise ValueError(f"pod {pod.name}: volumeMount {name!r} names no volume")
    if "emptyDir" in v:
        d = stage / pod.name / name
        d.mkdir(parents=True)
        return d
    if "persistentVolumeClaim" in v:
        d = claims / v["persistentVolumeClaim"]["claimName"]
        d.mkdir(parents=True, exist_ok=True)
        return d
    if "secret" in v:
        src, items = secrets / "secret" / v["secret"]["secretName"], v["secret"].get("items")
        if not src.is_dir():
            raise ValueError(f"pod {pod.name}: secret {v['secret']['secretName']!r} is not made by make-secrets.sh")
    elif "configMap" in v:
        src, items = secrets / "zenoh", v["configMap"].get("items")
        if v["configMap"]["name"] != "valex-zenoh":
            raise ValueError(f"pod {pod.name}: configMap {v['configMap']['name']!r} is not made by make-secrets.sh")
    else:
        raise ValueError(f"pod {pod.name}: volume {name}: kind not modelled")
    d = stage / pod.name / name
    d.mkdir(parents=True)
    keys = [(i["key"], i["path"]) for i in items] if items else [(f.name, f.name) for f in src.iterdir() if f.is_file()]
    for key, path in keys:
        if not (src / key).is_file():
            raise ValueError(f"pod {pod.name}: volume {name}: key {key!r} is not in the Secret/ConfigMap")
        (d / path).parent.mkdir(parents=True, exist_ok=True)
        (d / path).write_bytes((src / key).read_bytes())
    return d


class Layout:
    """The pods on a namespace lab. ``overrides`` sets container env per workload (as `kubectl
    set env` would), e.g. a shorter training for a test."""

    def __init__(self, work: Path, bindir: Path, docs: list | None = None, overrides: dict | None = None):
        self.work, self.bindir = Path(work), Path(bindir)
        self.docs = docs if docs is not None else load()
        self.pods = pods(self.docs)
        self.services = services(self.docs, self.pods)
        self.overrides = overrides or {}
        self.secrets = self.work / "secrets"
        self._made_dirs: list[Path] = []
        self.procs: dict[str, subprocess.Popen] = {}

    def pod(self, prefix: str) -> list:
        return [p for p in self.pods if p.name.startswith(prefix)]

    def make_secrets(self, run: str, actors: int) -> None:
        subprocess.run(
            ["bash", str(HERE / "make-secrets.sh"), "--files-only", run, str(actors), str(self.secrets)],
            check=True,
            capture_output=True,
        )

    def _mount_point(self, path: str) -> None:
        p = Path(path)
        missing = []
        while not p.exists():
            missing.append(p)
            p = p.parent
        for m in reversed(missing):
            m.mkdir()
            self._made_dirs.append(m)

    def start(self, lab: netns.Lab, pod: Pod, workload: str) -> subprocess.Popen:
        env = {**pod.env(), **self.overrides.get(workload, {})}
        binds = [(src, dst, True) for dst, src in IMAGE_DIRS.items()]
        for m in pod.container.get("volumeMounts", []):
            if "emptyDir" in pod.volumes.get(m["name"], {}) and m["mountPath"] == "/tmp":
                continue  # the host's /tmp stands in: the harness's own files (the image's PATH) live there
            src = volume_source(pod, m["name"], self.secrets, self.work / "claims", self.work / "volumes")
            binds.append((src, m["mountPath"], m.get("readOnly", False)))
        prelude = [f"hostname {shlex.quote(pod.name)}"]  # in the pod's own UTS namespace (unshare below)
        for src, dst, ro in binds:
            self._mount_point(dst)
            prelude.append(f"mount --bind {shlex.quote(str(src))} {shlex.quote(dst)}")
            if ro:
                prelude.append(f"mount -o remount,bind,ro {shlex.quote(dst)}")
        self._mount_point(WORKDIR)
        container_env = {
            "PATH": f"{self.bindir}:/usr/bin:/bin",
            "HOME": "/root",
            "HOSTNAME": pod.name,
            **{k: os.environ[k] for k in NODE_ENV if k in os.environ},
            **env,
        }
        exports = " ".join(shlex.quote(f"{k}={v}") for k, v in container_env.items())
        # `ip netns exec` gives each process its own mount namespace: the binds stay in this pod.
        script = " && ".join([*prelude, f"cd {WORKDIR}", f'exec env -i {exports} "$@"'])
        log = self.work / f"{pod.name}.log"
        p = lab.start(pod.name, ["unshare", "--uts", "sh", "-c", script, "pod", *pod.argv(env)], log)
        self.procs[pod.name] = p
        return p

    def log(self, pod_name: str) -> str:
        return (self.work / f"{pod_name}.log").read_text()

    def cleanup(self) -> None:
        for d in reversed(self._made_dirs):
            with contextlib.suppress(OSError):
                d.rmdir()


class PodFailed(AssertionError):
    pass


def wait_running(layout: Layout, until, what: str, timeout: float) -> None:
    """Waits for ``until()``; fails at once when a pod exits non-zero (a crash loop on a cluster)."""
    end = time.monotonic() + timeout
    while not until():
        for name, p in layout.procs.items():
            if p.poll() not in (None, 0):
                raise PodFailed(f"pod {name} exited {p.returncode} before {what}:\n{layout.log(name)[-3000:]}")
        if time.monotonic() > end:
            raise PodFailed(f"{what}: not within {timeout:g} s")
        time.sleep(0.1)


def run_layout(work: Path, bindir: Path, docs: list | None = None, overrides: dict | None = None, timeout=600):
    """Runs router, learner and actors to the learner's end; returns (layout, learner pod, run dir).
    Raises PodFailed with the pod's log when a pod fails."""
    layout = Layout(work, bindir, docs, overrides)
    (router,), (learner,) = layout.pod("valex-router-"), layout.pod("valex-learner-")
    actors = layout.pod("valex-actor-")
    run = learner.env()["RUN"]
    layout.make_secrets(run, len(actors))
    hosts = [p.name for p in layout.pods]
    try:
        with netns.Lab(hosts) as lab:
            # The cluster DNS: pod names and Service names.
            lab.resolve({**{h: h for h in hosts}, **{svc: pod.name for svc, pod in layout.services.items()}})
            layout.start(lab, router, "valex-router")
            wait_running(layout, lambda: "listening on" in layout.log(router.name), "the router listens", 60)
            p = layout.start(lab, learner, "valex-learner")
            for a in actors:
                layout.start(lab, a, "valex-actor")
            wait_running(layout, lambda: p.poll() is not None, "the learner's end", timeout)
            if p.returncode != 0:
                raise PodFailed(f"pod {learner.name} exited {p.returncode}:\n{layout.log(learner.name)[-3000:]}")
            for a in actors:
                code = layout.procs[a.name].wait(timeout=60)
                if code != 0:
                    raise PodFailed(f"pod {a.name} exited {code}:\n{layout.log(a.name)[-3000:]}")
    finally:
        layout.cleanup()
    return layout, learner, work / "claims" / "valex-runs" / run
