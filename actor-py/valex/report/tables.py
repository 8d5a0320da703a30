"""The report's tables, in Markdown: final returns, sample efficiency (steps to a return
threshold), the paper's Table I (success rates), and which run folders each row stands for.

Every figure is a final or periodic deterministic evaluation of πi (eval.json and ``eval/*`` in
metrics.jsonl, docs/design.md §5); mean ± std are over seeds, std the population one, and the IQM
comes with a 95 % stratified bootstrap CI over seeds (stats.py).
"""

from __future__ import annotations

import math

from . import stats

# Return thresholds for steps-to-threshold, by env id without its version: roughly where the gait
# (or the goal) is clearly there at these budgets — PPO at 1M steps passes them on Hopper and
# Walker2d, and on HalfCheetah where it runs rather than flips. MountainCarContinuous: Gymnasium's
# reward_threshold (90). Others fall back to Gymnasium's reward_threshold when the env has one.
DEFAULT_THRESHOLDS = {
    "Hopper": 3000.0,
    "Walker2d": 3000.0,
    "HalfCheetah": 1500.0,
    "Ant": 2000.0,
    "MountainCarContinuous": 90.0,
    "Pendulum": -200.0,
}


def threshold_for(env_id: str, overrides: dict) -> float | None:
    """``--threshold`` (by full id or id without version), the defaults above, else Gymnasium's."""
    base = env_id.split("-v")[0]
    for key in (env_id, base, base.split("/")[-1]):
        if key in overrides:
            return overrides[key]
    for key in (base, base.split("/")[-1]):
        if key in DEFAULT_THRESHOLDS:
            return DEFAULT_THRESHOLDS[key]
    try:
        import gymnasium as gym

        t = gym.spec(env_id).reward_threshold
        return float(t) if t is not None else None
    except Exception:  # unknown or unregistered ids: no threshold, the table says so
        return None


def _pm(m: float, sd: float, n: int, digits: int = 1) -> str:
    if n == 0 or math.isnan(m):
        return "–"
    return f"{m:.{digits}f} ± {sd:.{digits}f}" if n > 1 else f"{m:.{digits}f}"


def _steps(x) -> str:
    if x is None:
        return "never"
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.0f}k" if x >= 1e4 else f"{int(x):,}"


def _table(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def final_returns(groups: list) -> str:
    rows = []
    for g in groups:
        done = g.finished
        m, sd, n = stats.mean_std(r.final_return for r in done)
        steps = sorted({int(r.eval.get("global_step", 0)) for r in done})
        episodes = sorted({int(r.eval.get("episodes", 0)) for r in done})
        per_seed = ", ".join(f"s{r.seed}: {r.final_return:.1f}" for r in done)
        unfinished = len(g.runs) - len(done)
        rows.append(
            [
                g.env_id,
                g.label,
                f"{n}" + (f" (+{unfinished} unfinished)" if unfinished else ""),
                "/".join(_steps(s) for s in steps) or "–",
                "/".join(map(str, episodes)) or "–",
                _pm(m, sd, n),
                _iqm_ci([r.final_return for r in done]),
                per_seed or "–",
            ]
        )
    return _table(
        ["env", "method", "seeds", "steps", "episodes", "final return (mean ± std)", "IQM [95 % CI]", "per seed"], rows
    )


def _iqm_ci(values: list, digits: int = 1) -> str:
    """IQM over seeds with its 95 % bootstrap CI (stats.py); the CI needs 3 seeds at least."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "–"
    if len(v) < 3:
        return f"{stats.iqm(v):.{digits}f}"
    lo, hi = stats.stratified_bootstrap_ci({"task": v})
    return f"{stats.iqm(v):.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def sample_efficiency(groups: list, thresholds: dict) -> tuple:
    """``(markdown, envs without a threshold)``: env step of the first evaluation of πi whose
    mean return reached the threshold, per seed, and the median over seeds."""
    rows, missing = [], []
    for g in groups:
        t = threshold_for(g.env_id, thresholds)
        if t is None:
            if g.env_id not in missing:
                missing.append(g.env_id)
            continue
        firsts = [stats.first_reaching(*r.eval_curve(), t) for r in g.runs]
        reached = sum(f is not None for f in firsts)
        med = stats.median_with_never(firsts)
        rows.append(
            [
                g.env_id,
                f"{t:g}",
                g.label,
                f"{reached}/{len(firsts)}",
                _steps(med),
                ", ".join(f"s{r.seed}: {_steps(f)}" for r, f in zip(g.runs, firsts, strict=True)),
            ]
        )
    table = (
        _table(["env", "threshold", "method", "seeds reaching it", "median steps", "per seed"], rows) if rows else ""
    )
    return table, missing


def table1(groups: list) -> str | None:
    """Success rate of πi per scenario (rows) × method (columns); None without success rates."""
    with_sr = [g for g in groups if any(r.success_rate is not None for r in g.runs)]
    if not with_sr:
        return None
    labels = sorted({g.label for g in with_sr}, key=lambda s: (s[:2], s))
    envs = list(dict.fromkeys(g.env_id for g in with_sr))
    rows = []
    for env in envs:
        row = [env]
        for label in labels:
            g = next((g for g in with_sr if g.env_id == env and g.label == label), None)
            if g is None:
                row.append("–")
                continue
            m, sd, n = stats.mean_std(r.success_rate for r in g.runs)
            trials = "/".join(sorted({str(r.eval.get("episodes")) for r in g.runs if r.eval}))
            row.append(f"{_pm(m, sd, n, 2)} ({n} seed{'s' if n != 1 else ''} × {trials} trials)")
        rows.append(row)
    return _table(["scenario", *labels], rows)


def run_list(groups: list) -> str:
    rows = [
        [g.env_id, g.label, ", ".join(str(s) for s in g.seeds), ", ".join(f"`{r.name}`" for r in g.runs)]
        for g in groups
    ]
    return _table(["env", "method", "seeds", "run folders"], rows)
