"""Experiment suites: a grid of env × method × seed over the presets in ``configs/``, written as a
TOML file a user copies and edits (``configs/suites/*.toml``), checked here before anything runs.

A suite names presets by env and method (``env = "hopper"``, ``methods = ["m1", "m2"]`` →
``configs/hopper-m1.toml``, ``configs/hopper-m2.toml``) so the grid is the one the presets
define; budgets and ``--set`` overrides ride on top. Keys are checked strictly, like the learner's
own config: a typo must not silently run the default. ``valex experiment`` (experiment.py) turns a
suite into learner runs.

    [suite]
    name = "smoke"                  # default: the file's stem; runs land in <runs-dir>/<name>/
    description = "..."
    seeds = [1]                     # default seeds of every experiment
    local_actors = 1                # default --local-actors (the CLI's --local-actors wins)
    total_steps = 20480             # optional default budget (else each preset's run.total_steps)
    set = { "eval.every_iterations" = 5 }   # --set overrides for every run (or ["K=V", ...])
    variant = ["recommended"]       # --variant overlays of every run (configs/variants/<name>.toml)
    configs_dir = "configs"         # where presets live, relative to the repository root

    [[experiment]]
    name = "mountaincar"            # default: env; run folders are <name>-<method>-s<seed>
    env = "mountaincar"             # preset prefix
    methods = ["m1", "m2"]
    seeds = [1, 2]                  # optional, else suite.seeds
    total_steps = 20480             # optional
    local_actors = 1                # optional
    set = { "eval.episodes" = 3 }   # optional, merged over suite.set
    variant = ["rnd_bonus"]         # optional, applied after suite.variant, before the sets
"""

from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

METHODS = ("m1", "m2", "m3")
SUITE_KEYS = {"name", "description", "seeds", "local_actors", "total_steps", "set", "variant", "configs_dir"}
EXPERIMENT_KEYS = {"name", "env", "methods", "seeds", "total_steps", "set", "variant", "local_actors"}
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class SuiteError(ValueError):
    """A suite the runner refuses, with the reason a user can act on."""


@dataclass(frozen=True)
class RunSpec:
    """One learner run of the grid."""

    name: str  # folder name inside the suite's folder: <experiment>-<method>-s<seed>
    experiment: str
    env: str  # preset prefix, e.g. "hopper"
    method: str  # m1 | m2 | m3
    seed: int
    preset: Path
    env_id: str  # [env].id of the preset (after overrides)
    total_steps: int  # the budget the run must reach
    budget_from_suite: bool  # True: pass --total-steps (else the preset's own budget)
    sets: tuple = ()  # "KEY=VALUE" strings for --set
    variants: tuple = ()  # names for --variant, in order
    local_actors: int = 1
    demos: str | None = None  # M3: gail.demos, relative to the repository root unless absolute
    stop_early: bool = False  # selector.stop_exploit_share is set: the run may end before total_steps


@dataclass
class Suite:
    name: str
    path: Path
    description: str
    runs: list = field(default_factory=list)


def repo_root() -> Path:
    """The repository the runs belong to: the first folder from the current one upwards holding
    ``configs/`` and ``actor-py/``, else the source tree this package was imported from."""
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "configs").is_dir() and (d / "actor-py").is_dir():
            return d
    src = Path(__file__).resolve().parents[3]  # actor-py/valex/tools/suite.py
    if (src / "configs").is_dir():
        return src
    raise SuiteError("cannot find the valex repository (a folder with configs/ and actor-py/): run from inside it")


def find_suite(name_or_path: str, root: Path) -> Path:
    """A path to a suite file as given, else ``configs/suites/<name>.toml``."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path:
        if not p.is_file():
            raise SuiteError(f"suite file {p} not found")
        return p
    cand = root / "configs" / "suites" / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    known = sorted(x.stem for x in (root / "configs" / "suites").glob("*.toml"))
    raise SuiteError(
        f"unknown suite {name_or_path!r}: give a .toml path or one of {', '.join(known) or '(none)'} (configs/suites/)"
    )


def toml_value(v) -> str:
    """A Python value from a suite's ``set`` table in the TOML value syntax ``--set`` reads."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise SuiteError(f"set: value {v!r} is not a TOML scalar or array")


def _sets(raw, where: str) -> dict:
    """``set`` as a table ``{key = value}`` or a list of ``"KEY=VALUE"`` strings → {key: "VALUE"}."""
    if raw is None:
        return {}
    if isinstance(raw, dict):
        return {k: toml_value(v) for k, v in _flatten(raw).items()}
    if isinstance(raw, list) and all(isinstance(x, str) and "=" in x for x in raw):
        return dict(x.split("=", 1) for x in raw)
    raise SuiteError(f'{where}.set must be a table of key = value or a list of "KEY=VALUE" strings, not {raw!r}')


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _check_keys(table: dict, allowed: set, where: str) -> None:
    bad = sorted(set(table) - allowed)
    if bad:
        raise SuiteError(
            f"{where}: unknown key{'s' if len(bad) > 1 else ''} {', '.join(bad)} "
            f"(allowed: {', '.join(sorted(allowed))})"
        )


def _seeds(v, where: str) -> list:
    if not (isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v)):
        raise SuiteError(f"{where}.seeds must be a non-empty list of non-negative integers, not {v!r}")
    if len(set(v)) != len(v):
        raise SuiteError(f"{where}.seeds repeats a seed: {v}")
    return v


def _positive(v, what: str) -> int:
    if not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
        raise SuiteError(f"{what} must be a positive integer, not {v!r}")
    return v


def _variants(raw, configs: Path, where: str) -> list:
    """``variant`` as a name or a list of names, each a file ``<configs>/variants/<name>.toml``."""
    names = [raw] if isinstance(raw, str) else raw
    if not (isinstance(names, list) and all(isinstance(n, str) and _SAFE.match(n) for n in names)):
        raise SuiteError(f"{where}: variant must be a name or a list of names, not {raw!r}")
    for n in names:
        if not (configs / "variants" / f"{n}.toml").is_file():
            have = sorted(p.stem for p in (configs / "variants").glob("*.toml"))
            raise SuiteError(f"{where}: no variant {n!r} in {configs / 'variants'}; there: {', '.join(have) or 'none'}")
    return names


def _merge(base: dict, over: dict) -> dict:
    """A variant over a preset as the learner merges it: its ``unset`` keys removed first (the
    learner refuses one that is not set), then tables key by key, other values replaced."""
    out = dict(base)
    for key in over.get("unset", []):
        *parents, leaf = key.split(".")
        table = out
        for p in parents:
            table[p] = dict(table.get(p, {}))
            table = table[p]
        table.pop(leaf, None)
    return _merge_tables(out, {k: v for k, v in over.items() if k != "unset"})


def _merge_tables(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _apply_sets(preset: dict, sets: dict) -> dict:
    """The preset's values with ``--set`` overrides applied, flattened, for the keys the runner
    reads itself (env id, budget, demos, early stop); the learner checks every key again."""
    flat = _flatten(preset)
    for k, v in sets.items():
        try:
            flat[k] = tomllib.loads(f"x = {v}")["x"]
        except tomllib.TOMLDecodeError as e:
            raise SuiteError(f"set {k}={v}: not a TOML value ({e}); quote strings: {k}='\"text\"'") from None
    return flat


def _preset(configs: Path, env: str, method: str, variants: list, sets: dict, where: str) -> tuple[Path, dict]:
    """The preset of ``env`` and ``method`` and its values, flattened, with the variants merged over
    it and then the sets applied, as the learner will read them."""
    preset = configs / f"{env}-{method}.toml"
    if not preset.is_file():
        have = sorted(p.stem for p in configs.glob(f"{env}-m*.toml"))
        raise SuiteError(
            f"{where}: unknown preset {preset} (env {env!r}, method {method}); presets for "
            f"{env!r}: {', '.join(have) or 'none'}; all presets are in {configs}"
        )
    try:
        doc = tomllib.loads(preset.read_text())
        for v in variants:
            doc = _merge(doc, tomllib.loads((configs / "variants" / f"{v}.toml").read_text()))
        return preset, _apply_sets(doc, sets)
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{preset} or its variants {variants}: not valid TOML: {e}") from None


def load_suite(path: Path, root: Path, local_actors: int | None = None) -> Suite:
    """Reads and checks a suite; every run's preset must exist and parse."""
    try:
        doc = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{path}: not valid TOML: {e}") from None
    _check_keys(doc, {"suite", "experiment"}, f"{path}")
    head = doc.get("suite", {})
    if not isinstance(head, dict):
        raise SuiteError(f"{path}: [suite] must be a table")
    _check_keys(head, SUITE_KEYS, f"{path} [suite]")
    name = head.get("name", Path(path).stem)
    if not (isinstance(name, str) and _SAFE.match(name)):
        raise SuiteError(f"{path}: suite.name {name!r} must be letters, digits, '.', '_' or '-'")
    experiments = doc.get("experiment")
    if not (isinstance(experiments, list) and experiments):
        raise SuiteError(f"{path}: no [[experiment]] tables: a suite needs at least one")
    configs = Path(head.get("configs_dir", "configs"))
    configs = configs if configs.is_absolute() else root / configs
    base_sets = _sets(head.get("set"), "suite")
    base_variants = _variants(head.get("variant", []), configs, "suite")
    suite = Suite(name, Path(path), head.get("description", ""))
    seen = set()
    for i, ex in enumerate(experiments):
        where = f"{path} [[experiment]] #{i + 1}"
        if not isinstance(ex, dict):
            raise SuiteError(f"{where} must be a table")
        _check_keys(ex, EXPERIMENT_KEYS, where)
        env = ex.get("env")
        if not (isinstance(env, str) and _SAFE.match(env)):
            raise SuiteError(
                f'{where}: env must name a preset prefix such as "hopper" (configs/hopper-m1.toml), not {env!r}'
            )
        label = ex.get("name", env)
        if not (isinstance(label, str) and _SAFE.match(label)):
            raise SuiteError(f"{where}: name {label!r} must be letters, digits, '.', '_' or '-'")
        methods = ex.get("methods")
        if not (isinstance(methods, list) and methods and all(m in METHODS for m in methods)):
            raise SuiteError(f"{where}: methods must be a non-empty list of {', '.join(METHODS)}, not {methods!r}")
        seeds = _seeds(ex.get("seeds", head.get("seeds", [1])), where)
        budget = ex.get("total_steps", head.get("total_steps"))
        if budget is not None:
            _positive(budget, f"{where}: total_steps")
        actors = local_actors or ex.get("local_actors", head.get("local_actors", 1))
        _positive(actors, f"{where}: local_actors")
        sets = {**base_sets, **_sets(ex.get("set"), where)}
        variants = base_variants + _variants(ex.get("variant", []), configs, where)
        for method in methods:
            preset, flat = _preset(configs, env, method, variants, sets, where)
            env_id = flat.get("env.id")
            if not isinstance(env_id, str):
                raise SuiteError(f"{preset}: no [env] id")
            target = budget if budget is not None else flat.get("run.total_steps")
            _positive(target, f"{preset}: run.total_steps")
            for seed in seeds:
                run_name = f"{label}-{method}-s{seed}"
                if run_name in seen:
                    raise SuiteError(
                        f"{where}: run {run_name} appears twice: give experiments with the same env distinct names"
                    )
                seen.add(run_name)
                suite.runs.append(
                    RunSpec(
                        name=run_name,
                        experiment=label,
                        env=env,
                        method=method,
                        seed=seed,
                        preset=preset,
                        env_id=env_id,
                        total_steps=target,
                        budget_from_suite=budget is not None,
                        sets=tuple(f"{k}={v}" for k, v in sets.items()),
                        variants=tuple(variants),
                        local_actors=actors,
                        demos=flat.get("gail.demos") if method == "m3" else None,
                        stop_early=flat.get("selector.stop_exploit_share") is not None and method != "m1",
                    )
                )
    return suite


def learner_binary(root: Path) -> Path:
    """``VALEX_LEARNER_BIN``, else ``target/release/valex-learner`` under the repository root."""
    env = os.environ.get("VALEX_LEARNER_BIN")
    return Path(env) if env else root / "target" / "release" / "valex-learner"
