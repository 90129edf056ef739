"""Evaluation plots saved as PNG: training curves (the paper's Fig. 4), example trajectories of one
lane change under each policy, metric distributions per policy, and learning curves.

Figures are built with matplotlib's object API on the Agg canvas (``matplotlib.figure.Figure``,
never ``pyplot``), so no GUI backend or global state is touched and plotting is safe in worker
processes. Every function returns the path of the PNG it wrote.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lcpipe.errors import DataFormatError
from lcpipe.eval.config import MetricsConfig
from lcpipe.eval.metrics import as_columns, lateral_signals

DPI = 120


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start); NaNs are skipped."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return x
    w = max(1, int(window))
    ok = np.isfinite(x)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    k = np.concatenate([[0], np.cumsum(ok)])
    hi = np.arange(1, x.size + 1)
    lo = np.maximum(0, hi - w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c[hi] - c[lo]) / (k[hi] - k[lo])


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    return path


def _default_window(n: int) -> int:
    return max(1, min(200, n // 20))


def plot_training_curves(
    loss: Mapping[str, Any],
    episodes: Mapping[str, Any],
    path: str | Path,
    *,
    loss_window: int | None = None,
    reward_window: int | None = None,
    title: str | None = None,
) -> Path:
    """TD loss against training step, and R with its three components per episode (Fig. 4).

    ``loss`` has arrays ``step`` and ``td_loss`` (one per gradient step or logging interval);
    ``episodes`` has ``step`` (training step at which the episode ended), ``R``, ``R_acce``,
    ``R_rate``, ``R_time``. Raw values are drawn faintly, a trailing moving average on top
    (windows default to 1/20 of the points, at most 200).
    """
    step = np.asarray(loss["step"], dtype=np.float64)
    td = np.asarray(loss["td_loss"], dtype=np.float64)
    ep = as_columns(episodes)
    for name in ("step", "R", "R_acce", "R_rate", "R_time"):
        if name not in ep:
            raise DataFormatError(f"training episodes lack column {name!r}")
    ep_step = np.asarray(ep["step"], dtype=np.float64)
    lw = loss_window or _default_window(td.size)
    rw = reward_window or _default_window(ep_step.size)

    fig = Figure(figsize=(10, 9), layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=(1.0, 1.0, 1.0))
    ax = fig.add_subplot(grid[0, :])
    ax.plot(step, td, color="tab:blue", alpha=0.25, lw=0.8, label="TD loss")
    ax.plot(step, moving_average(td, lw), color="tab:blue", lw=1.8, label=f"mean of {lw}")
    if td.size and np.all(td[np.isfinite(td)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("TD loss")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    panels = (
        ("R", "total reward R", "black"),
        ("R_acce", "R_acce (yaw acceleration)", "tab:red"),
        ("R_rate", "R_rate (yaw rate)", "tab:green"),
        ("R_time", "R_time (lateral deviation)", "tab:purple"),
    )
    for k, (name, label, colour) in enumerate(panels):
        ax = fig.add_subplot(grid[1 + k // 2, k % 2])
        ax.set_title(label, fontsize=10)
        if ep_step.size == 0:  # offline training: no lane changes happen while it learns
            ax.text(0.5, 0.5, "no lane changes during training\n(offline run: see the "
                    "evaluation)", ha="center", va="center", transform=ax.transAxes)  # fmt: skip
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        y = np.asarray(ep[name], dtype=np.float64)
        ax.plot(ep_step, y, ".", color=colour, alpha=0.2, ms=2.5)
        ax.plot(ep_step, moving_average(y, rw), color=colour, lw=1.8, label=f"mean of {rw}")
        ax.set_xlabel("training step")
        ax.set_ylabel("return per episode")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Training: TD loss and episode returns (paper eq. 6)")
    return _save(fig, path)


def plot_trajectories(
    episodes_by_policy: Mapping[str, Any],
    path: str | Path,
    *,
    cfg: MetricsConfig | None = None,
    title: str | None = None,
) -> Path:
    """Lateral position, heading, yaw rate, yaw acceleration and lateral acceleration vs time.

    ``episodes_by_policy`` maps a policy name to the agent rows of one episode (the same lane
    change under each policy: same vehicle and traffic). Time starts at each episode's first row;
    the yaw acceleration is the action, drawn as a step held over each dt (the final row has no
    action). The dashed line is the target-lane centre; the dotted ones are the ISO 11270 limit.
    """
    cfg = cfg or MetricsConfig()
    names = ("d_m", "heading_rad", "yaw_rate_radps", "action_yaw_accel_radps2", "step_index")
    fig = Figure(figsize=(9, 11), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    for k, (policy, rows) in enumerate(episodes_by_policy.items()):
        cols = as_columns(rows)
        missing = [n for n in names if n not in cols]
        if missing:
            raise DataFormatError(f"trajectory of {policy!r} lacks columns {missing}")
        order = np.argsort(cols["step_index"], kind="stable")
        cols = {n: v[order] for n, v in cols.items()}
        if "time_s" in cols:
            t = cols["time_s"] - cols["time_s"][0]
        else:
            t = cols["step_index"].astype(np.float64) * 0.1
        colour = f"C{k}"
        axes[0].plot(t, cols["d_m"], color=colour, label=policy)
        if k == 0 and "lateral_deviation_m" in cols:
            centre = cols["d_m"] + cols["lateral_deviation_m"]
            axes[0].plot(t, centre, "--", color="grey", lw=1, label="target centre")
        axes[1].plot(t, np.degrees(cols["heading_rad"]), color=colour)
        axes[2].plot(t, np.degrees(cols["yaw_rate_radps"]), color=colour)
        acting = ~cols["final"].astype(bool) if "final" in cols else np.ones(len(t), bool)
        axes[3].step(t[acting], cols["action_yaw_accel_radps2"][acting], where="post", color=colour)
        if {"speed_mps", "curvature_1pm", "episode_id"} <= set(cols):
            a_lat = lateral_signals(cols, cfg=cfg)["lat_accel_mps2"]
            axes[4].plot(t, a_lat, color=colour)
    lim = cfg.comfort_lat_accel_max_mps2
    for sign in (1, -1):
        axes[4].axhline(sign * lim, ls=":", color="grey", lw=1)
    labels = (
        "lateral offset d [m]",
        "heading to lane [°]",
        "yaw rate [°/s]",
        "yaw acceleration [rad/s²]",
        "lateral accel. [m/s²]",
    )
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=9)
    axes[-1].set_xlabel("time since the lane change began [s]")
    fig.suptitle(title or "The same lane change under each policy")
    return _save(fig, path)


#: Default metrics of :func:`plot_metric_distributions`: column, label, reference line or None.
DISTRIBUTION_METRICS: tuple[tuple[str, str, str | None], ...] = (
    ("duration_s", "duration [s]", "lane_change_time_max_s"),
    ("peak_lat_accel_mps2", "peak |lateral acceleration| [m/s²]", "comfort_lat_accel_max_mps2"),
    ("peak_yaw_rate_radps", "peak |yaw rate| [rad/s]", None),
    ("R", "return R (eq. 6)", None),
)


def plot_metric_distributions(
    episodes_by_policy: Mapping[str, Any],
    path: str | Path,
    *,
    metrics: Sequence[tuple[str, str, str | None]] = DISTRIBUTION_METRICS,
    only_completed: bool = True,
    cfg: MetricsConfig | None = None,
    title: str | None = None,
) -> Path:
    """Box plots with the individual episodes overlaid, one panel per metric, one box per policy.

    ``episodes_by_policy`` maps a policy name to its :func:`~lcpipe.eval.metrics.episode_metrics`
    columns; ``metrics`` are (column, axis label, name of a :class:`MetricsConfig` threshold to
    draw or None). With ``only_completed`` only completed lane changes are shown.
    """
    cfg = cfg or MetricsConfig()
    policies = list(episodes_by_policy)
    data: dict[str, dict[str, np.ndarray]] = {}
    for p in policies:
        cols = as_columns(episodes_by_policy[p])
        missing = [m for m, _, _ in metrics if m not in cols]
        if missing:
            raise DataFormatError(f"episode metrics of {p!r} lack columns {missing}")
        keep = np.ones(len(cols[metrics[0][0]]), dtype=bool)
        if only_completed and "outcome" in cols:
            keep = cols["outcome"].astype(str) == "completed"
        data[p] = {m: np.asarray(cols[m], dtype=np.float64)[keep] for m, _, _ in metrics}
    ncols = 2 if len(metrics) > 1 else 1
    nrows = int(np.ceil(len(metrics) / ncols))
    fig = Figure(figsize=(5.0 * ncols, 3.6 * nrows + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    rng = np.random.default_rng(0)
    for ax, (metric, label, threshold) in zip(axes, metrics, strict=False):
        values = [data[p][metric][np.isfinite(data[p][metric])] for p in policies]
        positions = np.arange(1, len(policies) + 1)
        nonempty = [i for i, v in enumerate(values) if v.size]
        if nonempty:
            ax.boxplot(
                [values[i] for i in nonempty],
                positions=positions[nonempty],
                widths=0.5,
                showfliers=False,
            )
        for i, v in enumerate(values):
            jitter = rng.uniform(-0.15, 0.15, v.size)
            ax.plot(positions[i] + jitter, v, ".", color=f"C{i}", alpha=0.35, ms=3)
        if threshold is not None:
            ax.axhline(getattr(cfg, threshold), ls=":", color="grey", lw=1.2, label="limit")
            ax.legend(loc="best", fontsize=8)
        ax.set_xticks(positions, [f"{p}\n(n={values[i].size})" for i, p in enumerate(policies)])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    what = "completed lane changes" if only_completed else "all lane changes"
    fig.suptitle(title or f"Metric distributions per policy ({what})")
    return _save(fig, path)


def plot_learning_curve(
    curve: Mapping[str, Any],
    path: str | Path,
    *,
    metrics: Sequence[tuple[str, str]] = (
        ("completion_rate", "completion rate"),
        ("R_mean", "mean R of completed"),
        ("duration_s_mean", "mean duration [s]"),
        ("peak_lat_accel_mps2_mean", "mean peak |a_lat| [m/s²]"),
    ),
    title: str | None = None,
) -> Path:
    """Evaluation metrics against checkpoint step, one line per policy x scenario, CI as a band.

    ``curve`` is :func:`lcpipe.eval.tables.learning_curve` output.
    """
    cols = as_columns(curve)
    if "checkpoint_step" not in cols:
        raise DataFormatError("learning curve lacks column 'checkpoint_step'")
    n = len(cols["checkpoint_step"])
    pol = cols["policy"].astype(str) if "policy" in cols else np.full(n, "")
    scen = cols["scenario"].astype(str) if "scenario" in cols else np.full(n, "")
    groups = list(dict.fromkeys(zip(pol.tolist(), scen.tolist(), strict=True)))
    ncols = 2 if len(metrics) > 1 else 1
    nrows = int(np.ceil(len(metrics) / ncols))
    fig = Figure(figsize=(5.0 * ncols, 3.4 * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, (metric, label) in zip(axes, metrics, strict=False):
        if metric not in cols:
            ax.set_visible(False)
            continue
        for k, (p, s) in enumerate(groups):
            sel = (pol == p) & (scen == s)
            order = np.argsort(cols["checkpoint_step"][sel])
            x = cols["checkpoint_step"][sel][order]
            y = np.asarray(cols[metric], float)[sel][order]
            name = " / ".join(v for v in (p, s) if v) or metric
            ax.plot(x, y, "o-", color=f"C{k}", ms=3, label=name)
            lo, hi = f"{metric}_ci_lo", f"{metric}_ci_hi"
            if lo in cols and hi in cols:
                ylo = np.asarray(cols[lo], float)[sel][order]
                yhi = np.asarray(cols[hi], float)[sel][order]
                ax.fill_between(x, ylo, yhi, color=f"C{k}", alpha=0.2, lw=0)
        if metric.endswith("_rate"):
            ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("checkpoint step")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    fig.suptitle(title or "Evaluation metrics against training step (95% bootstrap CI)")
    return _save(fig, path)
