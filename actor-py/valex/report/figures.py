"""The paper's figures from run folders, as PNGs meant to be read at a glance: every axis says what
it measures and in which unit, every legend how many seeds stand behind a curve.

Each ``fig_*`` function takes the report's groups and an output folder and returns
``(path, None)`` when it wrote its figure or ``(None, reason)`` when the runs it needs are not
there, so a partial set of runs still gives a report that says what is missing.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import stats
from .runs import is_mujoco

DPI = 100
COLORS = {"m1": "tab:blue", "m2": "tab:orange", "m3": "tab:green"}
STYLES = ["-", "--", ":", "-."]
STATE_NAMES = {"MountainCarContinuous": ("position", "velocity")}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _steps_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter

    def fmt(x, _):
        if abs(x) >= 1e6:
            return f"{x / 1e6:g}M"
        if abs(x) >= 1e3:
            return f"{x / 1e3:g}k"
        return f"{x:g}"

    ax.xaxis.set_major_formatter(FuncFormatter(fmt))
    ax.set_xlabel("environment steps")
    ax.grid(alpha=0.3)


def _style(groups: list) -> dict:
    """Colour by method, line style by variant within a method."""
    out, seen = {}, {}
    for g in groups:
        k = seen.setdefault(g.method, [])
        if g.variant not in k:
            k.append(g.variant)
        out[id(g)] = (COLORS.get(g.method, "tab:gray"), STYLES[k.index(g.variant) % len(STYLES)])
    return out


def _curve_panel(ax, groups: list, curve, smooth_window=None, label=None) -> bool:
    """IQM over seeds of ``curve(run) -> (steps, values)`` with its 95 % bootstrap CI as a band,
    for each group; False if nothing drawn."""
    drawn = False
    style = _style(groups)
    for g in groups:
        curves = [curve(r) for r in g.runs]
        if smooth_window:
            curves = [(s, stats.smooth(v, smooth_window)) for s, v in curves]
        got = stats.seed_curves(curves)
        if got is None:
            continue
        x, ys = got
        mid, lo, hi = stats.iqm_band(ys)
        n = len(ys)
        color, ls = style[id(g)]
        name = label(g) if label else g.label
        ax.plot(x, mid, color=color, ls=ls, lw=1.6, label=f"{name}, {n} seed{'s' if n != 1 else ''}")
        if n > 1:
            ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
        drawn = True
    return drawn


def _panels(n: int, width: float = 5.0, height: float = 3.8):
    plt = _plt()
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows + 0.8), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return plt, fig, list(axes.flat[:n])


def _suptitle(fig, text: str, size: float = 11) -> None:
    """A title wrapped to the figure's width (a one-panel figure is narrow)."""
    import textwrap

    fig.suptitle(textwrap.fill(text, int(fig.get_figwidth() * 72 / (0.55 * size))), fontsize=size)


def _save(plt, fig, path: Path) -> Path:
    """Writes a 256-colour PNG: line plots and heat maps lose nothing visible, and the file is
    about a third of the RGBA one (the figures are committed in docs/results/)."""
    import io

    from PIL import Image

    fig.tight_layout(rect=(0, 0, 1, 0.97))
    buf = io.BytesIO()
    fig.savefig(buf, dpi=DPI, format="png")
    plt.close(fig)
    Image.open(buf).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path


def _by_env(groups: list, keep) -> dict:
    out: dict = {}
    for g in groups:
        if keep(g):
            out.setdefault(g.env_id, []).append(g)
    return out


def _eval_figure(groups: list, path: Path, title: str):
    envs = {
        e: gs
        for e, gs in _by_env(groups, lambda g: True).items()
        if any(len(r.eval_curve()[0]) for g in gs for r in g.runs)
    }
    if not envs:
        return None
    plt, fig, axes = _panels(len(envs))
    for ax, (env, gs) in zip(axes, envs.items(), strict=True):
        _curve_panel(ax, gs, lambda r: r.eval_curve())
        episodes = sorted({int(r.config.get("eval.episodes", 0)) for g in gs for r in g.runs})
        ax.set_title(env)
        ax.set_ylabel(f"evaluation return (πi mean action, {'/'.join(map(str, episodes))} episodes)", fontsize=8.5)
        _steps_axis(ax)
        ax.legend(fontsize=8, loc="best")
    _suptitle(fig, title)
    return _save(plt, fig, path)


def fig4_mujoco(groups: list, out: Path):
    """Paper Fig. 4: deterministic evaluation return of πi against env steps, one panel per MuJoCo env."""
    mj = [g for g in groups if is_mujoco(g.env_id)]
    if not mj:
        return None, "no MuJoCo runs"
    p = _eval_figure(
        mj,
        out / "fig4_mujoco_eval_return.png",
        "Fig. 4 analog: evaluation return of πi vs environment steps (IQM over seeds, band: 95 % bootstrap CI)",
    )
    return (p, None) if p else (None, "MuJoCo runs have no evaluation yet")


def fig_eval_other(groups: list, out: Path):
    """The same curves for every other env (MountainCarContinuous, roundabouts, test envs)."""
    other = [g for g in groups if not is_mujoco(g.env_id)]
    if not other:
        return None, "no runs outside MuJoCo"
    p = _eval_figure(
        other,
        out / "eval_return_other.png",
        "Evaluation return of πi vs environment steps (IQM over seeds, band: 95 % bootstrap CI)",
    )
    return (p, None) if p else (None, "those runs have no evaluation yet")


def _with_lambda(g) -> str:
    """A group's label with its λ, which the exploit share depends on most."""
    if "λ" in g.variant or "selector.lambda" not in g.runs[0].config:
        return g.label
    lam = f"λ={float(g.runs[0].config['selector.lambda']):.4g}"
    return f"{g.method.upper()} ({lam}{', ' + g.variant if g.variant else ''})"


def fig1_exploit_share(groups: list, out: Path):
    """Paper Fig. 1: the share of steps on which the Policy Selector chose πi (D > λ), M2/M3 runs."""
    envs = _by_env(groups, lambda g: g.method in ("m2", "m3"))
    if not envs:
        return None, "no M2/M3 runs (the selector exists from M2 on)"
    rows = max(len(r.rows) for gs in envs.values() for g in gs for r in g.runs)
    window = max(1, rows // 50)
    plt, fig, axes = _panels(len(envs))
    for ax, (env, gs) in zip(axes, envs.items(), strict=True):
        _curve_panel(ax, gs, lambda r: r.series("selector/exploit_share"), window, _with_lambda)
        ax.set_title(env)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("exploit share (steps acting with πi)")
        _steps_axis(ax)
        ax.legend(fontsize=8, loc="best")
    _suptitle(
        fig,
        "Fig. 1 analog: share of steps the Policy Selector gave to πi (KL(πi‖πe) > λ), IQM over seeds "
        f"(band: 95 % bootstrap CI), moving average over {window} iteration{'s' if window != 1 else ''}",
        10,
    )
    return _save(plt, fig, out / "fig1_exploit_share.png"), None


def _snapshot_run(groups: list, chosen=None):
    """The run Fig. 5 shows: the one asked for, else the lowest seed of the first M2/M3
    MountainCarContinuous run with snapshots (one without a variant first), else of any env."""
    cands = [r for g in groups if g.method in ("m2", "m3") for r in g.runs if r.snapshots]
    if chosen is not None:
        chosen = Path(chosen).resolve()
        for r in cands:
            if r.path.resolve() == chosen:
                return r
        return None
    cands.sort(key=lambda r: (not r.env_id.startswith("MountainCarContinuous"), r.variant != "", r.seed))
    return cands[0] if cands else None


def _grid(states: np.ndarray):
    """``(order, n0, n1)`` to reshape a 2-D state grid into (dim-0, dim-1) cells, or None."""
    if states.ndim != 2 or states.shape[1] != 2:
        return None
    n0, n1 = len(np.unique(states[:, 0])), len(np.unique(states[:, 1]))
    if n0 * n1 != len(states):
        return None
    return np.lexsort((states[:, 1], states[:, 0])), n0, n1


def fig5_policies(groups: list, out: Path, chosen=None, columns: int = 4):
    """Paper Fig. 5: μ and σ of πi and πe over training on a grid of states (snapshots.jsonl, §2)."""
    run = _snapshot_run(groups, chosen)
    if run is None:
        return None, (
            "run given for Fig. 5 has no snapshots or is not M2/M3"
            if chosen
            else "no M2/M3 run with snapshots.jsonl (set [snapshots] in its config)"
        )
    snaps = [json.loads(line) for line in run.snapshots.read_text().splitlines() if line.strip()]
    if not snaps:
        return None, f"{run.snapshots} is empty"
    steps = np.array([s["global_step"] for s in snaps], float)
    mu_i = np.array([np.asarray(s["mu_i"], float)[:, 0] for s in snaps])  # (snapshots, states), action dim 0
    mu_e = np.array([np.asarray(s["mu_e"], float)[:, 0] for s in snaps])
    sig_i = np.array([np.asarray(s["sigma_i"], float) for s in snaps])
    sig_e = np.array([np.asarray(s["sigma_e"], float) for s in snaps])
    exploit = np.array([np.mean(np.asarray(s["selected"]) == 0) for s in snaps])
    act_dim = sig_i.shape[1]
    lam = float(run.config.get("selector.lambda", np.nan))
    states = np.asarray(snaps[0]["states"], float)
    grid = _grid(states)
    plt = _plt()
    cols = columns if grid else 3
    heat_rows = 3 if grid else 0
    fig = plt.figure(figsize=(3.5 * cols + 0.6, 3.0 * (1 + heat_rows) + 0.5))
    # One narrow extra column holds the heat maps' colour bars, so every map has the same size.
    gs = fig.add_gridspec(1 + heat_rows, cols + 1, width_ratios=[1] * cols + [0.06])
    dim = " (action dim 0)" if act_dim > 1 else ""
    top = gs[0, :].subgridspec(1, 3, wspace=0.35)

    ax = fig.add_subplot(top[0, 0])
    for mu, name, c in ((mu_i, "πi", COLORS["m1"]), (mu_e, "πe", COLORS["m2"])):
        ax.plot(steps, mu.mean(1), color=c, label=f"{name}: mean over the grid")
        ax.fill_between(
            steps,
            np.percentile(mu, 10, 1),
            np.percentile(mu, 90, 1),
            color=c,
            alpha=0.12,
            lw=0,
            label=f"{name}: 10th–90th percentile",
        )
    ax.set_ylabel(f"μ(s) over the state grid{dim}")
    ax.set_title("mean action μ")
    _steps_axis(ax)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(top[0, 1])
    for sig, name, c in ((sig_i, "πi", COLORS["m1"]), (sig_e, "πe", COLORS["m2"])):
        for j in range(act_dim):
            ax.plot(
                steps, sig[:, j], color=c, ls=STYLES[j % 4], label=f"σ of {name}" + (f" dim {j}" if act_dim > 1 else "")
            )
    ax.set_ylabel("σ (state-independent), log scale")
    ax.set_yscale("log")
    ax.set_title("standard deviation σ")
    _steps_axis(ax)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(top[0, 2])
    ax.plot(steps, exploit, color="k")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("share of grid states acting with πi")
    ax.set_title(f"selector on the grid (πi where D > λ = {lam:g})")
    _steps_axis(ax)

    if grid:
        order, n0, n1 = grid
        picks = np.unique(np.linspace(0, len(snaps) - 1, cols).round().astype(int))
        names = STATE_NAMES.get(run.env_id.split("-v")[0], ("state dim 0", "state dim 1"))
        ext = [states[:, 0].min(), states[:, 0].max(), states[:, 1].min(), states[:, 1].max()]
        vmax = float(np.abs(np.concatenate([mu_i[picks], mu_e[picks]])).max()) or 1.0
        kl = np.array([np.asarray(snaps[k]["kl"], float) for k in picks])
        lkl = np.log10(np.maximum(kl, 1e-8))
        rows = [
            (mu_i, "μ of πi", f"μ of πi{dim}", "RdBu_r", -vmax, vmax),
            (mu_e, "μ of πe", f"μ of πe{dim}", "RdBu_r", -vmax, vmax),
            (None, "log10 D", "log10 D, D = KL(πi‖πe)", "viridis", lkl.min(), lkl.max()),
        ]
        for row, (src, short, label, cmap, lo, hi) in enumerate(rows, start=1):
            for c, k in enumerate(picks):
                vals = src[k] if src is not None else lkl[c]
                ax = fig.add_subplot(gs[row, c])
                img = vals[order].reshape(n0, n1).T
                im = ax.imshow(
                    img, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest"
                )
                if src is None and np.isfinite(lam) and lam > 0 and lo < np.log10(lam) < hi:
                    ax.contour(
                        np.linspace(ext[0], ext[1], n0),
                        np.linspace(ext[2], ext[3], n1),
                        img,
                        levels=[np.log10(lam)],
                        colors="white",
                        linewidths=1.2,
                        linestyles="solid",
                    )
                if row == 1:
                    ax.set_title(f"step {int(steps[k]):,}", fontsize=9)
                if c == 0:
                    ax.set_ylabel(f"{short}\n{names[1]}")
                if row == len(rows):
                    ax.set_xlabel(names[0])
                ax.tick_params(labelsize=7)
            cb = fig.colorbar(im, cax=fig.add_subplot(gs[row, cols]))
            cb.set_label(label, fontsize=8)
            cb.ax.tick_params(labelsize=7)
    _suptitle(
        fig,
        f"Fig. 5 analog: πi and πe on {run.env_id} during training ({run.method.upper()}, seed {run.seed}, "
        f"{run.name}); white line: D = λ",
    )
    return _save(plt, fig, out / "fig5_policies.png"), None


def table1_success(groups: list, out: Path):
    """Paper Table I as bars: final success rate of πi per scenario × method, mean ± std over seeds."""
    envs = _by_env(groups, lambda g: any(r.success_rate is not None for r in g.runs))
    if not envs:
        return None, "no run with a success rate in eval.json (roundabout scenarios report one)"
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(5.0, 2.2 * len(envs) + 2), 4.2))
    methods = sorted({g.label for gs in envs.values() for g in gs})
    width = 0.8 / len(methods)
    for i, gs in enumerate(envs.values()):
        for g in gs:
            m, sd, n = stats.mean_std(r.success_rate for r in g.runs)
            j = methods.index(g.label)
            x = i - 0.4 + width * (j + 0.5)
            ax.bar(
                x,
                m,
                width,
                yerr=sd if n > 1 else None,
                capsize=3,
                color=COLORS.get(g.method, "tab:gray"),
                alpha=0.85 if not g.variant else 0.55,
                label=g.label if i == 0 or g.label not in ax.get_legend_handles_labels()[1] else None,
            )
            ax.text(
                x,
                min(m + (sd if n > 1 else 0), 1.0) + 0.02,
                f"{m:.2f}\n{n} seed{'s' if n != 1 else ''}",
                ha="center",
                va="bottom",
                fontsize=7,
            )
    ax.set_xticks(range(len(envs)), list(envs), fontsize=8)
    ax.set_ylim(0, 1.18)
    ax.set_ylabel("success rate of πi (final evaluation)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    _suptitle(fig, "Table I analog: success rate of πi per scenario and method (mean ± std over seeds)", 10)
    return _save(plt, fig, out / "table1_success_rate.png"), None


VISIT_AXES = {"valex/Roundabout": ("ego x (m, east)", "ego y (m, south)", 100.0)}


def _visit_axes(env_id: str, dims: list) -> tuple:
    """Axis names and the scale back to the env's units: the roundabouts' first two observation
    numbers are the ego's position in metres / 100."""
    for prefix, (x, y, scale) in VISIT_AXES.items():
        if env_id.startswith(prefix) and list(dims) == [0, 1]:
            return x, y, scale
    return f"observation[{dims[0]}]", f"observation[{dims[1]}]", 1.0


def _visit_cube(lines: list, bins: list, key: str) -> np.ndarray:
    """Each window's ``key`` per cell, shaped (windows, *bins); NaN where a window has none (M1
    logs no intrinsic reward) or a cell has none."""
    return np.array(
        [[np.nan if v is None else v for v in ln.get(key) or [np.nan] * len(ln["counts"])] for ln in lines], float
    ).reshape(len(lines), *bins)


def fig_visits(groups: list, out: Path, max_rows: int = 8):
    """Where training went (visits.jsonl, `[visits]`): per run, the steps' cells in the first and
    the last quarter of training (log counts), and over all of training the mean intrinsic reward
    and the share of steps πe took per cell (M2/M3)."""
    runs = [r for g in groups for r in g.runs if (r.path / "visits.jsonl").is_file()]
    if not runs:
        return None, "no run with visits.jsonl (set [visits] in its config)"
    runs = sorted(runs, key=lambda r: (r.env_id, r.method, r.variant, r.seed))[:max_rows]
    plt = _plt()
    fig, axes = plt.subplots(len(runs), 4, figsize=(15, 3.4 * len(runs) + 0.6), squeeze=False)
    for row, run in zip(axes, runs, strict=True):
        lines = [json.loads(x) for x in (run.path / "visits.jsonl").read_text().splitlines() if x.strip()]
        if not lines:
            continue
        bins, low, high = lines[0]["bins"], lines[0]["low"], lines[0]["high"]
        xname, yname, scale = _visit_axes(run.env_id, lines[0]["dims"])
        ext = [low[0] * scale, high[0] * scale, high[1] * scale, low[1] * scale]  # y down: the env's south
        counts = _visit_cube(lines, bins, "counts")
        q = max(1, len(lines) // 4)
        panels = [
            (np.log10(1 + counts[:q].sum(0)), f"steps, first {q} windows (log10 1+n)", "magma"),
            (np.log10(1 + counts[-q:].sum(0)), f"steps, last {q} windows (log10 1+n)", "magma"),
        ]
        total = counts.sum(0)
        for key, title, cmap in (
            ("intrinsic_mean", "mean raw intrinsic reward", "viridis"),
            ("explore_share", "share of steps πe took", "coolwarm"),
        ):
            vals = _visit_cube(lines, bins, key)
            if np.isnan(vals).all():
                panels.append((None, f"{title}: M1 has none", None))
                continue
            w = np.where(np.isnan(vals), 0.0, vals * counts).sum(0)
            with np.errstate(invalid="ignore", divide="ignore"):
                panels.append((np.where(total > 0, w / total, np.nan), f"{title}, all of training", cmap))
        for c, (ax, (img, title, cmap)) in enumerate(zip(row, panels, strict=True)):
            ax.set_title(title, fontsize=9)
            if img is None:
                ax.axis("off")
                continue
            im = ax.imshow(img.T, extent=ext, origin="upper", aspect="equal", cmap=cmap, interpolation="nearest")
            fig.colorbar(im, ax=ax, fraction=0.046)
            ax.set_xlabel(xname, fontsize=8)
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel(f"{run.name}\n{yname}", fontsize=8)
    _suptitle(fig, "Where training went: the cells of the steps trained on (visits.jsonl), per run")
    return _save(plt, fig, out / "visits.png"), None


FIGURES = {
    "fig4": fig4_mujoco,
    "eval_other": fig_eval_other,
    "fig1": fig1_exploit_share,
    "fig5": fig5_policies,
    "table1": table1_success,
    "visits": fig_visits,
}
