"""Training and tracking logs as pandas tables, and the statistics of the comparison.

Nothing here imports torch: a notebook or a script on a laptop reads the run directories
that ``python -m egac.train`` wrote (DESIGN.md §5) with pandas, numpy, PyYAML and
TensorBoard's event reader alone.

Loading (:func:`load`): a run directory, or a sweep directory with runs anywhere below it
(every directory holding an ``episodes.csv``), becomes a :class:`SweepData` of three tables:

- ``runs``: one row per run — ``run`` (its path below the root), ``algo``, ``overrides``
  (Hydra's override string, ``+algo=egac,seed=3``), ``seed``, ``path``, ``total_steps``
  (the budget), ``num_envs``, ``training_time_s``;
- ``scalars``: the TensorBoard scalars, tidy — run, algo, overrides, seed, step, tag, value;
- ``episodes``: ``episodes.csv`` of every run — run, algo, overrides, seed, step, episode,
  env, return, length, success, wall_time.

:meth:`SweepData.tidy` stacks scalars and episodes into one long table (run, algo,
overrides, seed, step, episode, tag, value; episode columns become tags ``episode/return``,
``episode/length``, ``episode/success``, ``episode/wall_time``).

The paper's views: :func:`episode_groups` (Fig. 7, 8, 10: every four episodes averaged,
steps per episode, steps per second), :func:`run_summary` (Fig. 9: training time),
:func:`scalar_curve` (Fig. 11: ``train/critic_loss``), :func:`load_evaluation`
(Fig. 12-20, the CSVs of :mod:`egac.evaluate`); :func:`subset` selects runs,
:func:`final_returns` (over :func:`final_window`) is the settled level of a run.

Learning efficiency (DESIGN.md §6; Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice"):

- :func:`steps_to_threshold`: per run, the environment steps (and training seconds) until
  the mean of ``metric`` over a group of four episodes first reaches ``threshold``. A run
  that never gets there is **censored**: it enters with its budget (``train.total_steps``,
  and its whole training time) as its value and ``censored=True``. Its true value is at
  least the budget, so statistics over censored values are lower bounds on time to
  threshold; :func:`aggregate` says when a censored run carries weight in the IQM
  (``censored_in_iqm``), i.e. when more than about a quarter of an algorithm's runs never
  reached the threshold. We keep censored runs rather than drop them: dropping them would
  hide the runs that learn worst and flatter the algorithm that fails most often.
- :func:`steps_to_threshold_from`: the same counted from a per-run step on, over the
  episodes that start there or later (the steps a guided learner needs acting alone).
- :func:`iqm`: the interquartile mean, the mean of the middle 50% of the sorted runs. When
  the number of runs n is not a multiple of 4 the quartile boundaries cut through a run,
  and that run enters with the fraction of it inside the middle half (so every n gives
  exactly 50% of the mass; for n = 4k this equals ``scipy.stats.trim_mean(x, 0.25)`` as
  ``rliable`` computes it; for other n rliable keeps whole runs and so slightly more).
- :func:`stratified_bootstrap`: resamples runs with replacement within each stratum (each
  algorithm) independently, ``reps`` times; :func:`aggregate` and :func:`ratio` take
  percentile 95% intervals of the IQM and of IQM(a)/IQM(b) (e.g. Eg-ac / DDPG: below 1
  means Eg-ac needs fewer steps) from it, as rliable does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

RUN_KEYS = ("run", "algo", "overrides", "seed")
"""The columns that identify a run in every table."""
EPISODE_TAGS = {"return": "episode/return", "length": "episode/length",
                "success": "episode/success", "wall_time": "episode/wall_time"}
"""``episodes.csv`` columns as tags of :meth:`SweepData.tidy`."""
GROUP_SIZE = 4
"""The paper groups every four episodes (Fig. 7, 8, 10)."""
APPROX_BAND = 1.25
""""≈ p" reproduces when the interval lies inside [p / APPROX_BAND, APPROX_BAND · p]: the
paper's values are read off its figures."""


# ---------------------------------------------------------------------------- loading
@dataclass
class SweepData:
    """The logs of one run or sweep (see the module docstring for the columns)."""

    root: Path
    runs: pd.DataFrame
    scalars: pd.DataFrame
    episodes: pd.DataFrame

    def tidy(self) -> pd.DataFrame:
        """Scalars and episodes in one long table: run, algo, overrides, seed, step, episode,
        tag, value (``episode`` is <NA> on scalar rows)."""
        eps = self.episodes.melt(id_vars=[*RUN_KEYS, "step", "episode"],
                                 value_vars=list(EPISODE_TAGS), var_name="tag")
        eps["tag"] = eps["tag"].map(EPISODE_TAGS)
        sc = self.scalars.assign(episode=pd.NA)
        cols = [*RUN_KEYS, "step", "episode", "tag", "value"]
        out = pd.concat([sc[cols], eps[cols]], ignore_index=True)
        out["episode"] = out["episode"].astype("Int64")
        out["value"] = out["value"].astype(float)
        return out


def find_runs(root: str | Path) -> list[Path]:
    """``root`` itself if it is a run (holds an ``episodes.csv``), else every run below it."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such directory")
    if (root / "episodes.csv").is_file():
        return [root]
    return sorted(p.parent for p in root.rglob("episodes.csv"))


def _flat(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _hparams(run_dir: Path) -> dict[str, Any]:
    """The run's config as TensorBoard's HPARAMS record holds it (runs made without Hydra)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    ea = EventAccumulator(str(run_dir), size_guidance={"scalars": 1})
    ea.Reload()
    content = ea.PluginTagToContent("hparams").get("_hparams_/session_start_info")
    if content is None:
        return {}
    info = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    return {k: (v.number_value if v.HasField("number_value") else
                v.bool_value if v.HasField("bool_value") else v.string_value)
            for k, v in info.hparams.items()}


def run_config(run_dir: str | Path) -> dict[str, Any]:
    """The config egac recorded for a run (``.hydra/config.yaml``), {} when absent."""
    f = Path(run_dir) / ".hydra" / "config.yaml"
    return (yaml.safe_load(f.read_text()) or {}) if f.is_file() else {}


def run_info(run_dir: str | Path, root: str | Path | None = None) -> dict[str, Any]:
    """One row of :attr:`SweepData.runs` (without the training time) for ``run_dir``."""
    run_dir = Path(run_dir)
    hydra_dir = run_dir / ".hydra"
    flat = (_flat(run_config(run_dir)) if (hydra_dir / "config.yaml").is_file()
            else _hparams(run_dir))
    overrides = ""
    hydra_file, over_file = hydra_dir / "hydra.yaml", hydra_dir / "overrides.yaml"
    if hydra_file.exists():
        job = ((yaml.safe_load(hydra_file.read_text()) or {}).get("hydra") or {}).get("job")
        overrides = str((job or {}).get("override_dirname") or "")
    elif over_file.exists():
        overrides = ",".join(yaml.safe_load(over_file.read_text()) or [])
    name = run_dir.name if root is None or Path(root) == run_dir else (
        run_dir.relative_to(root).as_posix())

    def num(key: str) -> int | None:
        v = flat.get(key)
        return None if v is None else int(v)

    return {"run": name, "algo": str(flat.get("algo.name", "")), "overrides": overrides,
            "seed": num("seed"), "path": str(run_dir), "total_steps": num("train.total_steps"),
            "num_envs": num("env.num_envs")}


def read_scalars(run_dir: str | Path, tags: Iterable[str] | None = None) -> pd.DataFrame:
    """A run's TensorBoard scalars: step, tag, value (the last write of a step wins, as after
    a resume)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    ea.Reload()
    wanted = set(tags) if tags is not None else None
    rows = [(e.step, tag, e.value) for tag in ea.Tags()["scalars"]
            if wanted is None or tag in wanted for e in ea.Scalars(tag)]
    df = pd.DataFrame(rows, columns=["step", "tag", "value"]).astype(
        {"step": "int64", "value": "float64"})
    return df.drop_duplicates(["tag", "step"], keep="last").reset_index(drop=True)


def read_episodes(run_dir: str | Path) -> pd.DataFrame:
    """A run's ``episodes.csv``: step, episode, env, return, length, success, wall_time.

    An empty file (a run stopped before its first episode table was written) gives an
    empty table with these columns, so one such run does not stop a sweep from loading.
    """
    path = Path(run_dir) / "episodes.csv"
    if path.stat().st_size == 0:
        return pd.DataFrame({k: pd.Series(dtype=t) for k, t in _EPISODE_DTYPES.items()})
    return pd.read_csv(path).astype(_EPISODE_DTYPES)


_EPISODE_DTYPES = {"step": "int64", "episode": "int64", "env": "int64", "return": "float64",
                   "length": "int64", "success": "int64", "wall_time": "float64"}


def load(root: str | Path, tags: Iterable[str] | None = None) -> SweepData:
    """Read every run at or below ``root`` (``tags``: only these scalars; default all)."""
    root = Path(root)
    dirs = find_runs(root)
    if not dirs:
        raise FileNotFoundError(f"{root}: holds no run (no episodes.csv at or below it)")
    tags = list(tags) if tags is not None else None
    infos, scalars, episodes = [], [], []
    for d in dirs:
        info = run_info(d, root)
        keys = {k: info[k] for k in RUN_KEYS}
        sc = read_scalars(d, tags).assign(**keys)
        ep = read_episodes(d).assign(**keys)
        elapsed = sc[sc["tag"] == "time/time_elapsed"].sort_values("step")["value"]
        info["training_time_s"] = (float(elapsed.iloc[-1]) if len(elapsed) else
                                   float(ep["wall_time"].max()) if len(ep) else math.nan)
        if info["total_steps"] is None:
            info["total_steps"] = int(max(sc["step"].max() if len(sc) else 0,
                                          ep["step"].max() if len(ep) else 0))
        infos.append(info)
        scalars.append(sc)
        episodes.append(ep)
    runs = pd.DataFrame(infos)
    sc = pd.concat(scalars, ignore_index=True)
    ep = pd.concat(episodes, ignore_index=True)
    return SweepData(root, runs,
                     sc[[*RUN_KEYS, "step", "tag", "value"]],
                     ep[[*RUN_KEYS, "step", "episode", "env", "return", "length", "success",
                         "wall_time"]])


def subset(data: SweepData, runs: Iterable[str] | pd.Series) -> SweepData:
    """The runs ``runs`` of ``data`` (run names, or a boolean mask over ``data.runs``), in
    all three tables, re-indexed; the root stays. E.g. one algorithm's runs:
    ``subset(data, data.runs["algo"] == "ddpg")``, seeds 0-4:
    ``subset(data, data.runs["seed"] < 5)``."""
    if isinstance(runs, pd.Series) and runs.dtype == bool:
        runs = data.runs.loc[runs, "run"]
    names = set(runs)

    def keep(df: pd.DataFrame) -> pd.DataFrame:
        return df[df["run"].isin(names)].reset_index(drop=True)

    return SweepData(data.root, keep(data.runs), keep(data.scalars), keep(data.episodes))


# ---------------------------------------------------------------------- paper's views
def episode_groups(episodes: pd.DataFrame, size: int = GROUP_SIZE) -> pd.DataFrame:
    """Every ``size`` consecutive episodes of a run averaged (the paper's grouping).

    Columns: the run keys, ``group`` (0, 1, ...), ``episodes`` (in the group; the last
    group may hold fewer), ``step`` and ``wall_time`` where its last episode ended, the
    means ``return`` (Fig. 7), ``length`` (steps per episode, Fig. 8), ``success``, and
    ``steps_per_second``: environment steps over training seconds since the previous
    group ended (Fig. 10; NaN where no time passed).
    """
    if size < 1:
        raise ValueError(f"size: must be >= 1, got {size}")
    cols = [*RUN_KEYS, "group", "episodes", "step", "wall_time", "return", "length",
            "success", "steps_per_second"]
    if episodes.empty:
        return pd.DataFrame(columns=cols)
    df = episodes.sort_values(["run", "episode"]).copy()
    df["group"] = df.groupby("run").cumcount() // size
    g = df.groupby([*RUN_KEYS, "group"], sort=False, dropna=False).agg(
        episodes=("episode", "size"), step=("step", "max"), wall_time=("wall_time", "max"),
        **{"return": ("return", "mean")}, length=("length", "mean"),
        success=("success", "mean")).reset_index()
    prev = g.groupby("run")[["step", "wall_time"]].shift(fill_value=0)
    dt = g["wall_time"] - prev["wall_time"]
    g["steps_per_second"] = ((g["step"] - prev["step"]) / dt).where(dt > 0)
    return g[cols]


def scalar_curve(scalars: pd.DataFrame, tag: str) -> pd.DataFrame:
    """One scalar of every run: the run keys, step, value (e.g. ``train/critic_loss``)."""
    df = scalars.loc[scalars["tag"] == tag, [*RUN_KEYS, "step", "value"]]
    return df.sort_values(["run", "step"]).reset_index(drop=True)


def run_summary(data: SweepData) -> pd.DataFrame:
    """One row per run: the run keys, ``total_steps``, ``episodes``, ``training_time_s``
    (Fig. 9), ``steps_per_second`` (over the whole run), ``mean_length`` (steps per
    episode), the last ``rollout/ep_rew_mean``, ``rollout/success_rate`` and
    ``train/critic_loss``."""
    runs = data.runs.copy()
    counts = data.episodes.groupby("run").agg(episodes=("episode", "size"),
                                              mean_length=("length", "mean"))
    runs = runs.join(counts, on="run")
    runs["episodes"] = runs["episodes"].fillna(0).astype(int)
    runs["steps_per_second"] = runs["total_steps"] / runs["training_time_s"]
    last = (data.scalars.sort_values("step").groupby(["run", "tag"])["value"].last()
            .unstack("tag"))
    for tag in ("rollout/ep_rew_mean", "rollout/success_rate", "train/critic_loss"):
        runs[tag] = runs["run"].map(last[tag]) if tag in last else math.nan
    return runs[[*RUN_KEYS, "total_steps", "episodes", "training_time_s", "steps_per_second",
                 "mean_length", "rollout/ep_rew_mean", "rollout/success_rate",
                 "train/critic_loss"]]


def final_window(frame: pd.DataFrame, runs: pd.DataFrame, fraction: float = 0.1
                 ) -> pd.DataFrame:
    """The rows of ``frame`` (episodes, or a :func:`scalar_curve`) in the last ``fraction``
    of their run's budget: ``step > (1 - fraction) · total_steps`` (``runs``: a
    :attr:`SweepData.runs`)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction: must be in (0, 1], got {fraction}")
    budget = frame["run"].map(runs.set_index("run")["total_steps"])
    return frame[frame["step"] > (1 - fraction) * budget]


def final_returns(data: SweepData, fraction: float = 0.1) -> pd.DataFrame:
    """Per run, the mean return of the episodes that end in the last ``fraction`` of its
    budget (:func:`final_window`; NaN for a run without one): how well it does once
    learning has settled, and for Eg-ac once the guide is gone. Columns: the run keys,
    ``final_return``."""
    tail = final_window(data.episodes, data.runs, fraction).groupby("run")["return"].mean()
    out = data.runs[list(RUN_KEYS)].copy()
    out["final_return"] = out["run"].map(tail).astype(float)
    return out.reset_index(drop=True)


def curve_bands(df: pd.DataFrame, x: str, y: str, by: str = "algo") -> pd.DataFrame:
    """Across the runs of each ``by`` value, at every ``x``: ``mean``, the quartiles ``q25``
    and ``q75`` and ``runs`` (how many runs have a point there)."""
    g = df.groupby([by, x])[y]
    out = g.agg(mean="mean", runs="count").join(g.quantile(0.25).rename("q25")).join(
        g.quantile(0.75).rename("q75"))
    return out.reset_index()[[by, x, "mean", "q25", "q75", "runs"]]


# ------------------------------------------------------------------- learning speed
def steps_to_threshold(data: SweepData, threshold: float, metric: str = "return",
                       group_size: int = GROUP_SIZE) -> pd.DataFrame:
    """Per run, the steps and training seconds until a group of ``group_size`` episodes
    first averages ``metric`` >= ``threshold`` (``return``: the Eq. 35 episode return, as
    in Fig. 7; ``success``: the share of episodes that reached the target).

    Columns: the run keys, ``steps``, ``wall_time``, ``reached``, ``censored`` (= not
    reached: ``steps`` and ``wall_time`` are then the run's budget, ``total_steps`` and
    ``training_time_s``), ``budget_steps``, ``budget_wall_time``.
    """
    if metric not in ("return", "success"):
        raise ValueError(f"metric: must be 'return' or 'success', got {metric!r}")
    groups = episode_groups(data.episodes, group_size)
    hit = groups[groups[metric] >= threshold].groupby("run").first()
    rows = []
    for r in data.runs.itertuples(index=False):
        reached = r.run in hit.index
        rows.append({
            "run": r.run, "algo": r.algo, "overrides": r.overrides, "seed": r.seed,
            "steps": float(hit.at[r.run, "step"]) if reached else float(r.total_steps),
            "wall_time": (float(hit.at[r.run, "wall_time"]) if reached
                          else float(r.training_time_s)),
            "reached": reached, "censored": not reached,
            "budget_steps": float(r.total_steps), "budget_wall_time": float(r.training_time_s),
        })
    return pd.DataFrame(rows)


def steps_to_threshold_from(data: SweepData, threshold: float,
                            start: Mapping[str, float], metric: str = "return",
                            group_size: int = GROUP_SIZE) -> pd.DataFrame:
    """Per run, the steps from ``start[run]`` until a group of ``group_size`` episodes that
    all *started* at or after it first averages ``metric`` >= ``threshold``: e.g. the steps
    a guided learner needs acting alone, ``start`` being where its guide stops acting.

    An episode of ``length`` steps that ends at global step ``step`` started at
    ``step - length · num_envs`` (global steps count transitions summed over envs), so an
    episode that straddles ``start`` does not count. A run that does not reach the
    threshold from there is censored at ``total_steps - start``; runs without a finite
    start, or whose start is at or past their budget, are left out. Columns: those of
    :func:`steps_to_threshold` (``steps`` and ``budget_steps`` counted from the start)
    plus ``start``.
    """
    starts = {r: float(s) for r, s in start.items() if s is not None and math.isfinite(s)}
    budget = data.runs.set_index("run")["total_steps"]
    keep = [r for r in data.runs["run"] if r in starts and starts[r] < budget[r]]
    ep = data.episodes[data.episodes["run"].isin(keep)]
    n_envs = ep["run"].map(data.runs.set_index("run")["num_envs"].fillna(1))
    first = ep["step"] - ep["length"] * n_envs
    ep = ep[first >= ep["run"].map(starts)]
    runs = data.runs[data.runs["run"].isin(keep)].reset_index(drop=True)
    cols = [*RUN_KEYS, "start", "steps", "wall_time", "reached", "censored", "budget_steps",
            "budget_wall_time"]
    if runs.empty:
        return pd.DataFrame(columns=cols)
    out = steps_to_threshold(SweepData(data.root, runs, data.scalars.iloc[0:0], ep),
                             threshold, metric, group_size)
    out["start"] = out["run"].map(starts).astype(float)
    out["steps"] -= out["start"]
    out["budget_steps"] -= out["start"]
    return out[cols]


def _iqm_weights(n: int) -> np.ndarray:
    """Weight of each of n sorted values in the middle half [n/4, 3n/4] of their ranks."""
    i = np.arange(n, dtype=float)
    return np.clip(np.minimum(i + 1, 0.75 * n) - np.maximum(i, 0.25 * n), 0.0, None)


def iqm(values: Sequence[float] | np.ndarray, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean along ``axis``: the mean of the middle 50% of the sorted values,
    boundary values entering with the fraction of them inside it (module docstring)."""
    x = np.sort(np.asarray(values, dtype=float), axis=axis)
    n = x.shape[axis]
    if n == 0:
        raise ValueError("iqm: no values")
    w = _iqm_weights(n)
    out = np.tensordot(np.moveaxis(x, axis, -1), w, axes=([-1], [0])) / w.sum()
    return float(out) if np.ndim(out) == 0 else out


def stratified_bootstrap(samples: Mapping[str, Sequence[float] | np.ndarray],
                         statistic: Callable[[Mapping[str, np.ndarray]], np.ndarray],
                         reps: int = 10_000, seed: int = 0) -> np.ndarray:
    """``reps`` bootstrap replicates of ``statistic``, resampling each stratum on its own.

    Each stratum's values (e.g. one algorithm's runs) are resampled with replacement, with
    their own count, ``reps`` times: ``statistic`` receives ``{stratum: (reps, n) array}``
    and returns ``(reps,)``.
    """
    rng = np.random.default_rng(seed)
    draws = {}
    for key, vals in samples.items():
        x = np.asarray(vals, dtype=float)
        if x.ndim != 1 or len(x) == 0:
            raise ValueError(f"stratified_bootstrap: stratum {key!r} needs a non-empty 1-D "
                             f"array, got shape {x.shape}")
        draws[key] = x[rng.integers(0, len(x), size=(reps, len(x)))]
    return np.asarray(statistic(draws), dtype=float)


def percentile_interval(replicates: np.ndarray, ci: float = 0.95) -> tuple[float, float]:
    """The central ``ci`` interval of bootstrap replicates (the percentile method)."""
    lo, hi = np.quantile(replicates, [(1 - ci) / 2, (1 + ci) / 2])
    return float(lo), float(hi)


def _censored_in_iqm(values: np.ndarray, censored: np.ndarray) -> bool:
    # Ties sort censored runs last: a reached run at exactly the budget counts first.
    order = np.lexsort((censored, values))
    return bool((_iqm_weights(len(values))[censored[order]] > 0).any())


def aggregate(per_run: pd.DataFrame, value: str = "steps", by: str = "algo",
              ci: float = 0.95, reps: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """IQM of ``value`` per ``by`` group with a stratified-bootstrap ``ci`` interval.

    Columns: ``by``, ``runs``, ``censored`` (how many), ``iqm``, ``ci_low``, ``ci_high``,
    ``median``, ``censored_in_iqm`` (a censored run carries weight in the IQM: then the
    IQM is a lower bound). ``per_run`` is e.g. :func:`steps_to_threshold`'s table; without
    a ``censored`` column no run is censored.
    """
    rows = []
    for name, g in per_run.groupby(by, sort=True):
        x = g[value].to_numpy(float)
        cens = (g["censored"].to_numpy(bool) if "censored" in g else np.zeros(len(x), bool))
        reps_ = stratified_bootstrap({str(name): x}, lambda d, k=str(name): iqm(d[k]),
                                     reps, seed)
        lo, hi = percentile_interval(reps_, ci)
        rows.append({by: name, "runs": len(x), "censored": int(cens.sum()), "iqm": iqm(x),
                     "ci_low": lo, "ci_high": hi, "median": float(np.median(x)),
                     "censored_in_iqm": _censored_in_iqm(x, cens)})
    return pd.DataFrame(rows, columns=[by, "runs", "censored", "iqm", "ci_low", "ci_high",
                                       "median", "censored_in_iqm"])


def ratio(per_run: pd.DataFrame, numerator: str, denominator: str, value: str = "steps",
          by: str = "algo", ci: float = 0.95, reps: int = 10_000, seed: int = 0
          ) -> dict[str, Any]:
    """IQM(numerator) / IQM(denominator) of ``value`` with a stratified-bootstrap interval:
    the two groups' runs are resampled independently in each replicate.

    E.g. ``ratio(t, "egac", "ddpg")`` on :func:`steps_to_threshold`'s steps: 0.8 means
    Eg-ac reaches the threshold in 80% of DDPG's steps (25% faster).
    """
    groups = {}
    for name in (numerator, denominator):
        g = per_run[per_run[by] == name]
        if g.empty:
            raise ValueError(f"ratio: no runs with {by}={name!r} (have "
                             f"{', '.join(map(str, sorted(per_run[by].unique())))})")
        groups[name] = g
    x = {k: g[value].to_numpy(float) for k, g in groups.items()}
    reps_ = stratified_bootstrap(x, lambda d: iqm(d[numerator]) / iqm(d[denominator]),
                                 reps, seed)
    lo, hi = percentile_interval(reps_, ci)

    def censored(name: str) -> int:
        g = groups[name]
        return int(g["censored"].sum()) if "censored" in g else 0

    return {"numerator": numerator, "denominator": denominator, "value": value,
            "ratio": iqm(x[numerator]) / iqm(x[denominator]), "ci_low": lo, "ci_high": hi,
            "runs_numerator": len(x[numerator]), "runs_denominator": len(x[denominator]),
            "censored_numerator": censored(numerator),
            "censored_denominator": censored(denominator)}


def efficiency_ratios(per_run: pd.DataFrame, numerator: str = "egac",
                      denominators: Sequence[str] = ("ddpg", "sac"),
                      values: Sequence[str] = ("steps", "wall_time"), **kwargs: Any
                      ) -> pd.DataFrame:
    """:func:`ratio` of ``numerator`` to each denominator present, for each value
    (Eg-ac / DDPG and Eg-ac / SAC in steps and in wall time)."""
    present = set(per_run["algo"])
    rows = [ratio(per_run, numerator, d, v, **kwargs) for d in denominators for v in values
            if numerator in present and d in present]
    return pd.DataFrame(rows, columns=["numerator", "denominator", "value", "ratio", "ci_low",
                                       "ci_high", "runs_numerator", "runs_denominator",
                                       "censored_numerator", "censored_denominator"])


def verdict(rule: str, value: float, est: Mapping[str, Any] | None,
            band: float = APPROX_BAND) -> str:
    """Does an estimate reproduce a claim "below ``value``", "above ``value``" or "≈
    ``value``" (``rule``: ``below``, ``above``, ``approx``)? From its interval
    (``ci_low``, ``ci_high`` of :func:`aggregate` or :func:`ratio`): *yes* when the whole
    interval lies on the claimed side (inside [value / band, band · value] for "≈"), *no*
    when it lies wholly on the other (misses that band), else *inconclusive*. A censored
    lower bound (``censored_in_iqm``, ``censored_in_iqm_numerator`` /
    ``_denominator``) never decides a verdict it might overturn: *inconclusive
    (censored)*. ``est`` None or without a finite interval: *n/a (no runs)*."""
    if est is None or not all(np.isfinite([est["ci_low"], est["ci_high"]])):
        return "n/a (no runs)"
    lo, hi = est["ci_low"], est["ci_high"]
    # Censoring: a lower-bound numerator cannot support "below", a lower-bound
    # denominator cannot support "not below" (and the reverse for "above").
    num_lb = bool(est.get("censored_in_iqm_numerator", est.get("censored_in_iqm", False)))
    den_lb = bool(est.get("censored_in_iqm_denominator", False))
    if rule == "below":
        if hi < value:
            return "inconclusive (censored)" if num_lb else "yes"
        if lo >= value:
            return "inconclusive (censored)" if den_lb else "no"
        return "inconclusive"
    if rule == "above":
        if lo > value:
            return "inconclusive (censored)" if den_lb else "yes"
        if hi <= value:
            return "inconclusive (censored)" if num_lb else "no"
        return "inconclusive"
    if rule == "approx":
        band_lo, band_hi = value / band, value * band
        if band_lo <= lo and hi <= band_hi:
            return "inconclusive (censored)" if num_lb or den_lb else "yes"
        if hi < band_lo or lo > band_hi:
            return "inconclusive (censored)" if num_lb or den_lb else "no"
        return "inconclusive"
    raise ValueError(f"unknown rule {rule!r}")




# ---------------------------------------------------------------------- evaluation
@dataclass
class Evaluation:
    """One ``python -m egac.evaluate`` output directory."""

    root: Path
    summary: pd.DataFrame
    """``summary.csv`` (columns: ``egac.evaluate.SUMMARY_COLUMNS``)."""
    tracks: pd.DataFrame
    """Every ``<label>/trajectory.csv`` stacked, with ``label``, ``algo`` and
    ``experiment_kind`` columns in front."""

    @property
    def experiment_kind(self) -> str:
        kinds = self.summary["experiment_kind"].unique()
        return str(kinds[0]) if len(kinds) == 1 else ",".join(map(str, kinds))


def find_evaluations(root: str | Path) -> list[Path]:
    """Every evaluation output directory (holding ``summary.csv``) at or below ``root``."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such directory")
    return sorted(p.parent for p in root.rglob("summary.csv"))


def load_evaluation(eval_dir: str | Path) -> Evaluation:
    """Read an evaluation directory written by :mod:`egac.evaluate`."""
    eval_dir = Path(eval_dir)
    summary = pd.read_csv(eval_dir / "summary.csv", dtype={"label": str})
    tracks = []
    for row in summary.itertuples(index=False):
        t = pd.read_csv(eval_dir / row.label / "trajectory.csv")
        t.insert(0, "experiment_kind", row.experiment_kind)
        t.insert(0, "algo", row.algo)
        t.insert(0, "label", row.label)
        tracks.append(t)
    return Evaluation(eval_dir, summary, pd.concat(tracks, ignore_index=True))
