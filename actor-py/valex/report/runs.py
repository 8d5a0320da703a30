"""Run folders as the report reads them (docs/design.md §5: ``config.toml``, ``metrics.jsonl``,
``eval.json``, ``snapshots.jsonl``), grouped into what a figure compares.

A group is (env id, method, variant): the seeds of one experiment. The variant is found, not
declared: runs of one env and method whose resolved configs differ in anything but the seed, the
names and the plumbing (``IGNORED``) are different experiments — λ = 0.06 and λ = 0.02 runs of M2
must not be averaged together — and are labelled by the keys that differ (``λ=0.02``).
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

# Config keys that do not change what a run measures: identity, where it ran, how often it was
# looked at. Everything else separates variants.
IGNORED = (
    "run.name",
    "run.seed",
    "run.dir",
    "transport.",
    "actors.",
    "checkpoint.",
    "snapshots.",
    "eval.timeout_s",
    "eval.every_iterations",
)
# Sections a method does not use (docs/design.md §2, Methods): resolved configs still carry their
# defaults, which changed between versions (M1 runs with λ = 0.5 and 0.01 are the same experiment).
UNUSED = {"m1": ("selector.", "icm.", "gail.", "reward.gail_weight"), "m2": ("gail.", "reward.gail_weight")}
SHORT = {"selector.lambda": "λ", "run.total_steps": "steps"}
METHOD_ORDER = {"m1": 0, "m2": 1, "m3": 2}
MUJOCO = (
    "Hopper",
    "HalfCheetah",
    "Walker2d",
    "Ant",
    "Humanoid",
    "HumanoidStandup",
    "Swimmer",
    "Reacher",
    "Pusher",
    "InvertedPendulum",
    "InvertedDoublePendulum",
)


def is_mujoco(env_id: str) -> bool:
    return env_id.split("/")[-1].split("-v")[0] in MUJOCO


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _read_jsonl(path: Path) -> list:
    """Rows of a JSON-lines file; a torn last line (a run still writing) is skipped."""
    rows = []
    with open(path) as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


@dataclass
class Run:
    path: Path
    config: dict  # flattened config.toml
    eval: dict | None  # eval.json, None while the run is unfinished
    variant: str = ""

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def env_id(self) -> str:
        return str(self.config.get("env.id", "?"))

    @property
    def method(self) -> str:
        return str(self.config.get("run.method", "?")).lower()

    @property
    def seed(self) -> int:
        return int(self.config.get("run.seed", 0))

    @property
    def budget(self) -> int:
        return int(self.config.get("run.total_steps", 0))

    @cached_property
    def rows(self) -> list:
        return _read_jsonl(self.path / "metrics.jsonl")

    @property
    def snapshots(self) -> Path | None:
        p = self.path / "snapshots.jsonl"
        return p if p.is_file() and p.stat().st_size > 0 else None

    @property
    def last_step(self) -> int:
        return int(self.rows[-1]["global_step"]) if self.rows else 0

    def series(self, key: str) -> tuple:
        """``(global_step, value)`` arrays of a per-iteration metric, non-finite values dropped."""
        pts = [
            (r["global_step"], r[key])
            for r in self.rows
            if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])
        ]
        return [s for s, _ in pts], [v for _, v in pts]

    def eval_curve(self, key: str = "return_mean") -> tuple:
        """Periodic deterministic evaluations of πi (``eval/<key>`` at ``eval/global_step``), then
        the final one from eval.json (``mean`` or ``success_rate``)."""
        pts = [
            (r["eval/global_step"], r[f"eval/{key}"])
            for r in self.rows
            if "eval/global_step" in r and isinstance(r.get(f"eval/{key}"), (int, float))
        ]
        final_key = {"return_mean": "mean", "success_rate": "success_rate"}.get(key)
        if self.eval and final_key and isinstance(self.eval.get(final_key), (int, float)):
            step = int(self.eval.get("global_step", self.last_step))
            if not pts or step > pts[-1][0]:
                pts.append((step, self.eval[final_key]))
        return [s for s, _ in pts], [v for _, v in pts]

    @property
    def final_return(self) -> float | None:
        return self.eval.get("mean") if self.eval else None

    @property
    def success_rate(self) -> float | None:
        return self.eval.get("success_rate") if self.eval else None


@dataclass
class Group:
    env_id: str
    method: str
    variant: str
    runs: list = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.method.upper() + (f" ({self.variant})" if self.variant else "")

    @property
    def seeds(self) -> list:
        return [r.seed for r in self.runs]

    @property
    def finished(self) -> list:
        return [r for r in self.runs if r.eval is not None]

    def seeds_text(self) -> str:
        n = len(self.runs)
        return f"{n} seed{'s' if n != 1 else ''}"


def find_runs(paths, exclude=()) -> list:
    """Every run folder (``metrics.jsonl`` beside ``config.toml``) at or under ``paths``, without
    descending into a run; folder names matching an ``exclude`` glob are left out."""
    from fnmatch import fnmatch

    found, seen = [], set()
    for top in map(Path, paths):
        if not top.exists():
            raise FileNotFoundError(f"{top} does not exist")
        for d, subdirs, files in os.walk(top):
            d = Path(d)
            if any(fnmatch(d.name, pat) for pat in exclude):
                subdirs[:] = []
                continue
            if "metrics.jsonl" in files and "config.toml" in files:
                subdirs[:] = []
                key = d.resolve()
                if key not in seen:
                    seen.add(key)
                    found.append(d)
            subdirs.sort()
    return found


def load_run(path: Path) -> Run:
    config = _flatten(tomllib.loads((path / "config.toml").read_text()))
    ev = None
    if (path / "eval.json").is_file():
        try:
            ev = json.loads((path / "eval.json").read_text())
        except ValueError:
            ev = None
    return Run(path, config, ev)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, bool):
        return str(v).lower()
    return str(v)


def _signature(run: Run) -> tuple:
    skip = IGNORED + UNUSED.get(run.method, ())
    return tuple(
        sorted(
            (k, json.dumps(v, sort_keys=True))
            for k, v in run.config.items()
            if not any(k == p or (p.endswith(".") and k.startswith(p)) for p in skip)
        )
    )


def group_runs(runs: list) -> list:
    """Groups by (env id, method, variant); labels variants by the config keys that tell them apart."""
    by_key: dict = {}
    for r in runs:
        by_key.setdefault((r.env_id, r.method), []).append(r)
    groups = []
    for (env_id, method), rs in by_key.items():
        sigs: dict = {}
        for r in rs:
            sigs.setdefault(_signature(r), []).append(r)
        dicts = {s: dict(s) for s in sigs}
        keys = sorted({k for d in dicts.values() for k in d})
        # A variant file's name (run.variants, `--variant`) says what it is and explains the keys
        # it sets; keys that differ between runs of the same variants are shown by value.
        by_variants: dict = {}
        for d in dicts.values():
            by_variants.setdefault(d.get("run.variants"), []).append(d)
        differ = [
            k
            for k in keys
            if k != "run.variants" and any(len({d.get(k) for d in ds}) > 1 for ds in by_variants.values())
        ]
        labels = {}
        for s, d in dicts.items():
            named = "+".join(json.loads(d["run.variants"])) if "run.variants" in d else ""
            parts = [f"{SHORT.get(k, k)}={_fmt(json.loads(d[k])) if k in d else '-'}" for k in differ[:3]]
            by_value = ", ".join(parts) + (", …" if len(differ) > 3 else "")
            labels[s] = ", ".join(x for x in (named, by_value) if x)
        for s, members in sigs.items():
            for r in members:
                r.variant = labels[s]
            groups.append(Group(env_id, method, labels[s], sorted(members, key=lambda r: (r.seed, r.name))))
    groups.sort(key=lambda g: (g.env_id, METHOD_ORDER.get(g.method, 9), g.variant))
    return groups


def load(paths, exclude=()) -> tuple:
    """``(runs, groups)`` of every run folder under ``paths``."""
    runs = [load_run(p) for p in find_runs(paths, exclude)]
    return runs, group_runs(runs)
