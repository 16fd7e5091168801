"""The paper's figures (Fig. 7-20) drawn from :mod:`egac.analysis` tables.

Every function returns a :class:`matplotlib.figure.Figure` on an Agg canvas, built without
pyplot: nothing here touches pyplot's global state or needs a display, so scripts, tests
and CI draw headless, and a notebook shows the returned figure inline. Save one with
``fig.savefig("fig07.png")``. Like analysis, this module does not import torch.

Curves over runs of one algorithm (several seeds) show the mean and, with two or more runs,
the band between the quartiles across runs; colours follow :data:`ALGO_COLORS`.

=================================  ===========  ========================================
function                           paper        input
=================================  ===========  ========================================
:func:`plot_rewards`               Fig. 7       :func:`egac.analysis.episode_groups`
:func:`plot_episode_steps`         Fig. 8       same
:func:`plot_training_time`         Fig. 9       groups + :func:`~egac.analysis.run_summary`
:func:`plot_execution_frequency`   Fig. 10      groups
:func:`plot_critic_loss`           Fig. 11      ``SweepData.scalars``
:func:`plot_efficiency`            (§6 stats)   :func:`~egac.analysis.aggregate`, ratios
:func:`plot_trajectory_3d`         Fig. 12, 16  ``Evaluation.tracks``
:func:`plot_tracking_error`        Fig. 13, 17  same
:func:`plot_displacement`          Fig. 14, 18  same
:func:`plot_velocity`              Fig. 15, 19  same
:func:`plot_step_time`             Fig. 20      same
=================================  ===========  ========================================
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from egac.analysis import curve_bands

ALGO_COLORS = {"ddpg": "tab:blue", "sac": "tab:orange", "egac": "tab:green"}
"""One colour per learner in every figure; others take the remaining cycle colours."""
ALGO_NAMES = {"ddpg": "DDPG", "sac": "SAC", "egac": "Eg-ac"}
_EXTRA = ["tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive",
          "tab:cyan"]
_STYLES = ["-", "--", ":", "-."]


def algo_color(algo: str) -> str:
    if algo in ALGO_COLORS:
        return ALGO_COLORS[algo]
    return _EXTRA[sum(map(ord, algo)) % len(_EXTRA)]


def algo_name(algo: str) -> str:
    return ALGO_NAMES.get(algo, algo)


def new_figure(nrows: int = 1, ncols: int = 1, figsize: tuple[float, float] = (6.4, 4.0),
               sharex: bool = False, **subplot_kw: object) -> tuple[Figure, np.ndarray]:
    """A Figure on an Agg canvas and its axes as a 2-D array (``nrows``, ``ncols``)."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=sharex,
                        subplot_kw=subplot_kw or None)
    return fig, axes


def _by_algo(df: pd.DataFrame) -> Iterator[tuple[str, pd.DataFrame]]:
    order = {a: i for i, a in enumerate(ALGO_COLORS)}
    for algo in sorted(df["algo"].unique(), key=lambda a: (order.get(a, len(order)), a)):
        yield algo, df[df["algo"] == algo]


def _empty(ax: Axes, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what}", ha="center", va="center", transform=ax.transAxes,
            color="gray")


def _bands(ax: Axes, df: pd.DataFrame, x: str, y: str) -> None:
    """Mean line and quartile band across the runs of each algorithm."""
    if df.empty:
        _empty(ax, y)
        return
    for algo, g in _by_algo(df):
        b = curve_bands(g, x, y)
        color = algo_color(algo)
        runs = g["run"].nunique()
        ax.plot(b[x], b["mean"], color=color, lw=1.4,
                label=f"{algo_name(algo)} ({runs} run{'s' * (runs > 1)})")
        if runs > 1:
            ax.fill_between(b[x], b["q25"], b["q75"], color=color, alpha=0.2, lw=0)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)


def _per_run(ax: Axes, df: pd.DataFrame, x: str, y: str) -> None:
    """One thin line per run, coloured by algorithm (x values differ between runs)."""
    if df.empty:
        _empty(ax, y)
        return
    for algo, g in _by_algo(df):
        for i, (_, r) in enumerate(g.groupby("run")):
            ax.plot(r[x], r[y], color=algo_color(algo), lw=1.0, alpha=0.8,
                    label=algo_name(algo) if i == 0 else None)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)


_GROUP_X = {"group": "episode group (4 episodes each)", "step": "environment steps"}


def _group_figure(groups: pd.DataFrame, y: str, ylabel: str, title: str, x: str) -> Figure:
    if x not in _GROUP_X:
        raise ValueError(f"x: must be 'group' or 'step', got {x!r}")
    fig, axes = new_figure()
    ax = axes[0, 0]
    (_bands if x == "group" else _per_run)(ax, groups, x, y)
    ax.set(xlabel=_GROUP_X[x], ylabel=ylabel, title=title)
    return fig


def plot_rewards(groups: pd.DataFrame, x: str = "group") -> Figure:
    """Fig. 7: the mean episode return of every four-episode group."""
    return _group_figure(groups, "return", "mean episode return (Eq. 35)",
                         "Fig. 7: reward per four-episode group", x)


def plot_episode_steps(groups: pd.DataFrame, x: str = "group") -> Figure:
    """Fig. 8: mean steps per episode of every four-episode group."""
    return _group_figure(groups, "length", "steps per episode",
                         "Fig. 8: steps per episode", x)


def plot_execution_frequency(groups: pd.DataFrame, x: str = "group") -> Figure:
    """Fig. 10: environment steps per second of training, per four-episode group."""
    return _group_figure(groups, "steps_per_second", "steps per second",
                         "Fig. 10: execution frequency", x)


def plot_training_time(groups: pd.DataFrame, summary: pd.DataFrame) -> Figure:
    """Fig. 9: (a) training seconds against steps, per run; (b) total training time per
    algorithm (bar: mean over runs, dots: runs)."""
    fig, axes = new_figure(1, 2, figsize=(10.0, 4.0))
    ax, bx = axes[0]
    _per_run(ax, groups, "step", "wall_time")
    ax.set(xlabel="environment steps", ylabel="training time [s]",
           title="(a) training time against steps")
    if summary.empty:
        _empty(bx, "runs")
    for i, (algo, g) in enumerate(_by_algo(summary)):
        t = g["training_time_s"].to_numpy(float)
        bx.bar(i, np.nanmean(t), color=algo_color(algo), alpha=0.6)
        bx.scatter(np.full(len(t), i), t, color="k", s=12, zorder=3)
        bx.annotate(f"{np.nanmean(t):.1f} s", (i, np.nanmean(t)), ha="center",
                    va="bottom", fontsize="small")
    algos = [algo_name(a) for a, _ in _by_algo(summary)] if not summary.empty else []
    bx.set_xticks(range(len(algos)), algos)
    bx.set(ylabel="training time [s]", title="(b) total per run")
    fig.suptitle("Fig. 9: training time")
    return fig


def plot_critic_loss(scalars: pd.DataFrame, tag: str = "train/critic_loss",
                     algos: Sequence[str] | None = ("ddpg", "egac")) -> Figure:
    """Fig. 11: the critic's MSE loss against steps, for ``algos`` (the paper's DDPG and
    Eg-ac by default; SAC's loss sums its twin critics, so it is on another scale; None:
    every algorithm)."""
    df = scalars[scalars["tag"] == tag]
    if algos is not None:
        df = df[df["algo"].isin(list(algos))]
    fig, axes = new_figure()
    ax = axes[0, 0]
    _bands(ax, df, "step", "value")
    ax.set(xlabel="environment steps", ylabel="critic loss", title="Fig. 11: critic loss")
    return fig


def plot_efficiency(agg: pd.DataFrame, ratios: pd.DataFrame | None = None,
                    xlabel: str = "steps to threshold") -> Figure:
    """IQM and 95% interval per algorithm (:func:`egac.analysis.aggregate`), hollow where a
    censored run carries weight (a lower bound); with ``ratios``
    (:func:`~egac.analysis.efficiency_ratios`) a second panel of the ratios and intervals."""
    panels = 2 if ratios is not None and not ratios.empty else 1
    fig, axes = new_figure(1, panels, figsize=(5.0 * panels, 3.2))
    ax = axes[0, 0]
    if agg.empty:
        _empty(ax, "runs")
    for i, (algo, g) in enumerate(_by_algo(agg)):
        r = g.iloc[0]
        c = algo_color(algo)
        ax.errorbar(r["iqm"], i, xerr=[[r["iqm"] - r["ci_low"]], [r["ci_high"] - r["iqm"]]],
                    fmt="o", color=c, mfc="white" if r["censored_in_iqm"] else c, capsize=4)
    names = [f"{algo_name(a)} (n={int(g['runs'].iloc[0])}, {int(g['censored'].iloc[0])} cens.)"
             for a, g in _by_algo(agg)] if not agg.empty else []
    ax.set_yticks(range(len(names)), names)
    ax.set(xlabel=f"IQM {xlabel} (95% CI)", title="learning efficiency")
    ax.grid(alpha=0.3, axis="x")
    if panels == 2:
        bx = axes[0, 1]
        for i, r in enumerate(ratios.itertuples(index=False)):
            bx.errorbar(r.ratio, i, xerr=[[r.ratio - r.ci_low], [r.ci_high - r.ratio]],
                        fmt="o", color=algo_color(r.numerator), capsize=4)
        bx.axvline(1.0, color="gray", lw=0.8, ls="--")
        bx.set_yticks(range(len(ratios)),
                      [f"{algo_name(r.numerator)} / {algo_name(r.denominator)} ({r.value})"
                       for r in ratios.itertuples(index=False)])
        bx.set(xlabel="ratio of IQMs (95% CI)", title="< 1: fewer steps / seconds")
        bx.grid(alpha=0.3, axis="x")
    return fig


# ------------------------------------------------------------------------ tracking
def _labels(tracks: pd.DataFrame) -> Iterator[tuple[str, pd.DataFrame, dict[str, object]]]:
    """Each evaluated policy with its line style: colour by algorithm, dash by label."""
    seen: dict[str, int] = {}
    order = {a: i for i, a in enumerate(ALGO_COLORS)}
    labels = tracks.drop_duplicates("label")[["label", "algo"]]
    labels = sorted(labels.itertuples(index=False),
                    key=lambda r: (order.get(r.algo, len(order)), r.label))
    for r in labels:
        k = seen.get(r.algo, 0)
        seen[r.algo] = k + 1
        name = algo_name(r.algo) if r.label == r.algo else r.label
        yield r.label, tracks[tracks["label"] == r.label], {
            "color": algo_color(r.algo), "ls": _STYLES[k % len(_STYLES)], "label": name}


def _target(tracks: pd.DataFrame) -> pd.DataFrame:
    """The target path (the same for every policy of one evaluation)."""
    return tracks[tracks["label"] == tracks["label"].iloc[0]]


def _check_tracks(tracks: pd.DataFrame) -> None:
    if tracks.empty:
        raise ValueError("tracks: empty table; pass egac.analysis.load_evaluation(...).tracks")


def plot_trajectory_3d(tracks: pd.DataFrame, title: str = "tracking trajectory") -> Figure:
    """Fig. 12 / 16: the end-effector paths and the target's in 3-D (body frame)."""
    _check_tracks(tracks)
    fig, axes = new_figure(figsize=(6.4, 5.6), projection="3d")
    ax = axes[0, 0]
    t = _target(tracks)
    ax.plot(t["target_x"], t["target_y"], t["target_z"], color="k", lw=1.2, ls="--",
            label="target")
    for _, g, style in _labels(tracks):
        ax.plot(g["ee_x"], g["ee_y"], g["ee_z"], lw=1.0, **style)
        ax.scatter(g["ee_x"].iloc[0], g["ee_y"].iloc[0], g["ee_z"].iloc[0],
                   color=style["color"], s=14, marker="o")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=title)
    ax.legend(fontsize="small")
    return fig


def plot_tracking_error(tracks: pd.DataFrame, title: str = "tracking error") -> Figure:
    """Fig. 13 / 17: ‖p_t − p_a‖ against time."""
    _check_tracks(tracks)
    fig, axes = new_figure()
    ax = axes[0, 0]
    for _, g, style in _labels(tracks):
        ax.plot(g["time"], g["error"], lw=1.0, **style)
    ax.set(xlabel="time [s]", ylabel="tracking error [m]", title=title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return fig


def plot_displacement(tracks: pd.DataFrame, title: str = "displacement per axis") -> Figure:
    """Fig. 14 / 18: end-effector and target position along x, y and z against time."""
    _check_tracks(tracks)
    fig, axes = new_figure(3, 1, figsize=(6.4, 7.5), sharex=True)
    t = _target(tracks)
    for ax, c in zip(axes[:, 0], "xyz", strict=True):
        ax.plot(t["time"], t[f"target_{c}"], color="k", lw=1.2, ls="--", label="target")
        for _, g, style in _labels(tracks):
            ax.plot(g["time"], g[f"ee_{c}"], lw=1.0, **style)
        ax.set(ylabel=f"{c} [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small", ncols=2)
    axes[-1, 0].set(xlabel="time [s]")
    fig.suptitle(title)
    return fig


def plot_velocity(tracks: pd.DataFrame, title: str = "tracking velocity") -> Figure:
    """Fig. 15 / 19: end-effector velocity along x, y, z and its speed, with the target's."""
    _check_tracks(tracks)
    fig, axes = new_figure(4, 1, figsize=(6.4, 9.0), sharex=True)
    t = _target(tracks)
    target_speed = np.linalg.norm(t[["target_vx", "target_vy", "target_vz"]].to_numpy(), axis=1)
    cols = [("ee_vx", "target_vx", "v_x [m/s]"), ("ee_vy", "target_vy", "v_y [m/s]"),
            ("ee_vz", "target_vz", "v_z [m/s]"), ("ee_speed", None, "speed [m/s]")]
    for ax, (ee, tgt, ylabel) in zip(axes[:, 0], cols, strict=True):
        ax.plot(t["time"], t[tgt] if tgt else target_speed, color="k", lw=1.0, ls="--",
                label="target")
        for _, g, style in _labels(tracks):
            ax.plot(g["time"], g[ee], lw=1.0, **style)
        ax.set(ylabel=ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small", ncols=2)
    axes[-1, 0].set(xlabel="time [s]")
    fig.suptitle(title)
    return fig


def plot_step_time(tracks: pd.DataFrame, title: str = "Fig. 20: single-step computation time"
                   ) -> Figure:
    """Fig. 20: the wall time of each policy call during the rollout [µs], mean in the legend."""
    _check_tracks(tracks)
    fig, axes = new_figure()
    ax = axes[0, 0]
    for _, g, style in _labels(tracks):
        us = g["act_time_us"].dropna()
        style = {**style, "label": f"{style['label']} (mean {us.mean():.0f} µs)"}
        ax.plot(g.loc[us.index, "step"], us, lw=0.8, **style)
    ax.set(xlabel="control step", ylabel="act time [µs]", title=title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return fig
