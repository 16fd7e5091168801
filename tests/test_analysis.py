"""egac.analysis: loading run directories into tidy tables, the paper's grouping, and the
learning-efficiency statistics (IQM, stratified bootstrap, censoring) on known answers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from egac import analysis
from egac.logger import EPISODE_COLUMNS, Logger, flatten_hparams


# --------------------------------------------------------------------------- IQM
def test_iqm_of_one_to_eight_is_the_mean_of_three_to_six() -> None:
    assert analysis.iqm(range(1, 9)) == pytest.approx(4.5)
    assert analysis.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # order is irrelevant


def test_iqm_drops_the_outer_quartiles_entirely() -> None:
    # With 8 runs the two best and two worst carry no weight, however extreme.
    assert analysis.iqm([-1e9, -1e9, 3, 4, 5, 6, 1e9, 1e9]) == pytest.approx(4.5)


def test_iqm_weighs_the_runs_cut_by_a_quartile_by_their_share() -> None:
    # n = 10: the middle half spans ranks 2.5..7.5, so the 3rd and 8th sorted values
    # enter with weight 1/2: (0.5*3 + 4 + 5 + 6 + 7 + 0.5*8) / 5.
    assert analysis.iqm([1, 2, 3, 4, 5, 6, 7, 8, 9, 100]) == pytest.approx(5.5)
    # n = 9 (Wikipedia's example): ranks 2.25..6.75, weights 0.75 on the 3rd and 7th.
    assert analysis.iqm([1, 3, 5, 7, 9, 11, 13, 15, 17]) == pytest.approx(9.0)
    assert analysis.iqm([1, 2, 4, 8, 16, 32, 64, 128, 256]) == pytest.approx(
        (0.75 * 4 + 8 + 16 + 32 + 0.75 * 64) / 4.5)
    assert analysis.iqm([7.0]) == 7.0
    assert analysis.iqm([1.0, 3.0]) == pytest.approx(2.0)


def test_iqm_works_along_an_axis() -> None:
    x = np.array([np.arange(1, 9), np.arange(1, 9) * 10.0])
    np.testing.assert_allclose(analysis.iqm(x, axis=1), [4.5, 45.0])
    np.testing.assert_allclose(analysis.iqm(x.T, axis=0), [4.5, 45.0])
    with pytest.raises(ValueError, match="no values"):
        analysis.iqm([])


# --------------------------------------------------------------------- bootstrap
def test_stratified_bootstrap_resamples_each_stratum_within_itself() -> None:
    seen = {}

    def stat(d):
        seen.update({k: v for k, v in d.items()})
        return d["a"].mean(axis=1) - d["b"].mean(axis=1)

    reps = analysis.stratified_bootstrap({"a": [1.0, 2.0, 3.0], "b": [10.0, 20.0, 30.0, 40.0,
                                                                      50.0]}, stat, reps=500)
    assert reps.shape == (500,)
    assert seen["a"].shape == (500, 3) and seen["b"].shape == (500, 5)
    assert set(np.unique(seen["a"])) <= {1.0, 2.0, 3.0}
    assert set(np.unique(seen["b"])) <= {10.0, 20.0, 30.0, 40.0, 50.0}
    again = analysis.stratified_bootstrap({"a": [1.0, 2.0, 3.0],
                                           "b": [10.0, 20.0, 30.0, 40.0, 50.0]}, stat, reps=500)
    np.testing.assert_array_equal(reps, again)  # seeded: reproducible


def test_interval_of_identical_runs_collapses_to_their_value() -> None:
    per_run = pd.DataFrame({"algo": ["egac"] * 5, "steps": [1000.0] * 5})
    row = analysis.aggregate(per_run, reps=200).iloc[0]
    assert (row["iqm"], row["ci_low"], row["ci_high"]) == (1000.0, 1000.0, 1000.0)
    assert row["runs"] == 5 and row["censored"] == 0 and not row["censored_in_iqm"]


def _two_algos(rng: np.random.Generator, n: int) -> pd.DataFrame:
    # Symmetric distributions: the population IQM is the mean, so the true ratio is 0.8.
    egac = rng.normal(8000.0, 800.0, n)
    ddpg = rng.normal(10000.0, 1000.0, n)
    return pd.DataFrame({"algo": ["egac"] * n + ["ddpg"] * n,
                         "steps": np.concatenate([egac, ddpg])})


def test_ratio_interval_covers_the_true_ratio() -> None:
    # One sample; the next test checks how often such intervals cover 0.8.
    r = analysis.ratio(_two_algos(np.random.default_rng(0), 10), "egac", "ddpg", reps=2000)
    assert r["ci_low"] < 0.8 < r["ci_high"]
    assert r["ci_low"] < r["ratio"] < r["ci_high"]
    assert r["ci_high"] - r["ci_low"] < 0.3
    assert (r["runs_numerator"], r["runs_denominator"]) == (10, 10)


def test_ratio_interval_has_about_its_nominal_coverage() -> None:
    rng = np.random.default_rng(0)
    trials = 200
    covered = sum(
        r["ci_low"] <= 0.8 <= r["ci_high"]
        for r in (analysis.ratio(_two_algos(rng, 10), "egac", "ddpg", reps=1000, seed=i)
                  for i in range(trials)))
    # Percentile intervals of 10 runs per side cover a bit under 95%; far off means a bug.
    assert 0.85 <= covered / trials <= 0.99


def test_ratio_names_a_missing_algorithm() -> None:
    per_run = pd.DataFrame({"algo": ["egac", "ddpg"], "steps": [1.0, 2.0]})
    with pytest.raises(ValueError, match="no runs with algo='sac'"):
        analysis.ratio(per_run, "egac", "sac")
    ratios = analysis.efficiency_ratios(per_run, values=("steps",), reps=100)
    assert list(ratios["denominator"]) == ["ddpg"]  # SAC absent: no row, no error


def test_censored_runs_are_flagged_where_they_enter_the_iqm() -> None:
    budget = 20000.0
    # 8 runs, one censored at the budget: the top quarter absorbs it.
    one = pd.DataFrame({"algo": ["ddpg"] * 8,
                        "steps": [5000, 6000, 7000, 8000, 9000, 10000, 11000, budget],
                        "censored": [False] * 7 + [True]})
    row = analysis.aggregate(one, reps=200).iloc[0]
    assert row["censored"] == 1 and not row["censored_in_iqm"]
    assert row["iqm"] == pytest.approx(8500.0)
    # 4 runs, two censored: one of them is in the middle half, so the IQM is a lower bound.
    two = pd.DataFrame({"algo": ["ddpg"] * 4, "steps": [5000, 6000, budget, budget],
                        "censored": [False, False, True, True]})
    row = analysis.aggregate(two, reps=200).iloc[0]
    assert row["censored"] == 2 and row["censored_in_iqm"]
    assert row["iqm"] == pytest.approx((6000 + budget) / 2)


# ---------------------------------------------------------------- run directories
RETURNS_EGAC = [-10.0, -8.0, -6.0, -4.0, -3.0, -2.0, -1.0, -1.0, -0.5]
LENGTHS_EGAC = [40, 30, 20, 10, 8, 6, 4, 2, 2]


def _episodes(path: Path, returns: list[float], lengths: list[int], seconds_per_step: float
              ) -> None:
    step = np.cumsum(lengths)
    pd.DataFrame({"step": step, "episode": range(len(returns)), "env": 0, "return": returns,
                  "length": lengths, "success": [int(r > -2) for r in returns],
                  "wall_time": step * seconds_per_step})[list(EPISODE_COLUMNS)].to_csv(
        path / "episodes.csv", index=False)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two runs with known logs: one made by Hydra (``.hydra/``), one without (its config
    only in the TensorBoard HPARAMS record)."""
    root = tmp_path_factory.mktemp("sweep")
    egac = root / "+algo=egac,seed=0"
    hydra_dir = egac / ".hydra"
    hydra_dir.mkdir(parents=True)
    config = {"seed": 0, "algo": {"name": "egac"}, "train": {"total_steps": 200},
              "env": {"num_envs": 1}}
    (hydra_dir / "config.yaml").write_text(yaml.safe_dump(config))
    (hydra_dir / "hydra.yaml").write_text(yaml.safe_dump(
        {"hydra": {"job": {"override_dirname": "+algo=egac,seed=0"}}}))
    logger = Logger(egac, 1, flatten_hparams(config))
    for step, loss in [(50, 0.4), (100, 0.2), (150, 0.1)]:
        logger.log_scalars(step, {"train/critic_loss": loss, "time/time_elapsed": step / 100})
    logger.close()
    _episodes(egac, RETURNS_EGAC, LENGTHS_EGAC, 0.01)

    ddpg = root / "elsewhere" / "ddpg-run"  # not made by Hydra, one level deeper
    config = {"seed": 3, "algo": {"name": "ddpg"}, "train": {"total_steps": 400},
              "env": {"num_envs": 1}}
    logger = Logger(ddpg, 1, flatten_hparams(config))
    logger.log_scalars(100, {"train/critic_loss": 0.5, "time/time_elapsed": 2.5})
    logger.log_scalars(100, {"train/critic_loss": 0.6})  # rewritten after a resume: last wins
    logger.close()
    _episodes(ddpg, [-20.0] * 4, [50] * 4, 0.02)
    return root


def test_load_finds_every_run_and_reads_its_identity(sweep: Path, tmp_path: Path) -> None:
    data = analysis.load(sweep)
    runs = data.runs.set_index("run")
    assert list(runs.index) == ["+algo=egac,seed=0", "elsewhere/ddpg-run"]
    assert runs.loc["+algo=egac,seed=0", ["algo", "seed", "overrides", "total_steps"]].tolist() \
        == ["egac", 0, "+algo=egac,seed=0", 200]
    assert runs.loc["elsewhere/ddpg-run", ["algo", "seed", "total_steps"]].tolist() == [
        "ddpg", 3, 400]
    assert runs.loc["elsewhere/ddpg-run", "training_time_s"] == pytest.approx(2.5)
    # One run loads alone too, named after its directory.
    assert analysis.load(sweep / "elsewhere" / "ddpg-run").runs["run"].tolist() == ["ddpg-run"]
    with pytest.raises(FileNotFoundError, match="holds no run"):
        analysis.load(tmp_path)


def test_tidy_table_holds_scalars_and_episodes(sweep: Path) -> None:
    data = analysis.load(sweep)
    tidy = data.tidy()
    assert list(tidy.columns) == ["run", "algo", "overrides", "seed", "step", "episode", "tag",
                                  "value"]
    loss = tidy[(tidy["tag"] == "train/critic_loss") & (tidy["algo"] == "ddpg")]
    assert loss[["step", "value"]].values.tolist() == [[100, pytest.approx(0.6)]]
    assert loss["episode"].isna().all()
    ret = tidy[(tidy["tag"] == "episode/return") & (tidy["algo"] == "egac")]
    assert ret["value"].tolist() == RETURNS_EGAC
    assert ret["episode"].tolist() == list(range(9))
    assert set(tidy["tag"]) >= {"episode/length", "episode/success", "episode/wall_time",
                                "time/time_elapsed"}


def test_episode_groups_average_every_four_episodes(sweep: Path) -> None:
    data = analysis.load(sweep)
    g = analysis.episode_groups(data.episodes)
    egac = g[g["algo"] == "egac"]
    assert egac["group"].tolist() == [0, 1, 2]
    assert egac["episodes"].tolist() == [4, 4, 1]
    assert egac["return"].tolist() == pytest.approx([-7.0, -1.75, -0.5])
    assert egac["length"].tolist() == pytest.approx([25.0, 5.0, 2.0])
    assert egac["step"].tolist() == [100, 120, 122]
    # 0.01 s per step in this synthetic log: 100 steps per second in every group.
    assert egac["steps_per_second"].tolist() == pytest.approx([100.0] * 3)


def test_run_summary_gives_training_time_and_speed(sweep: Path) -> None:
    s = analysis.run_summary(analysis.load(sweep)).set_index("algo")
    assert s.loc["egac", "training_time_s"] == pytest.approx(1.5)  # last time/time_elapsed
    assert s.loc["egac", "episodes"] == 9
    assert s.loc["egac", "steps_per_second"] == pytest.approx(200 / 1.5)
    assert s.loc["egac", "train/critic_loss"] == pytest.approx(0.1)
    curve = analysis.scalar_curve(analysis.load(sweep).scalars, "train/critic_loss")
    assert curve[curve["algo"] == "egac"]["value"].tolist() == pytest.approx([0.4, 0.2, 0.1])


def test_steps_to_threshold_keeps_a_run_that_never_reaches_it_as_censored(sweep: Path) -> None:
    t = analysis.steps_to_threshold(analysis.load(sweep), threshold=-2.0).set_index("algo")
    # Eg-ac: the second group (episodes 4-7, mean -1.75) is the first at >= -2; it ends at
    # step 120, 1.2 s into training.
    assert t.loc["egac", ["steps", "wall_time", "reached", "censored"]].tolist() == [
        120.0, pytest.approx(1.2), True, False]
    # DDPG never gets there: it enters with its budget of steps and seconds, flagged.
    assert t.loc["ddpg", ["steps", "wall_time", "reached", "censored"]].tolist() == [
        400.0, pytest.approx(2.5), False, True]
    r = analysis.ratio(t.reset_index(), "egac", "ddpg", reps=100)
    assert r["ratio"] == pytest.approx(120 / 400)
    assert r["censored_denominator"] == 1 and r["censored_numerator"] == 0
    with pytest.raises(ValueError, match="metric"):
        analysis.steps_to_threshold(analysis.load(sweep), -2.0, metric="length")


def test_subset_keeps_the_chosen_runs_in_every_table(sweep: Path) -> None:
    data = analysis.load(sweep)
    for chosen in (data.runs["algo"] == "ddpg", ["elsewhere/ddpg-run"]):
        ddpg = analysis.subset(data, chosen)
        for table in (ddpg.runs, ddpg.scalars, ddpg.episodes):
            assert set(table["run"]) == {"elsewhere/ddpg-run"}
            assert list(table.index) == list(range(len(table)))
        assert len(ddpg.episodes) == 4 and ddpg.root == data.root
    assert analysis.subset(data, data.runs["seed"] < 0).episodes.empty


def test_final_returns_average_the_episodes_ending_in_the_last_part_of_each_budget(
        sweep: Path) -> None:
    data = analysis.load(sweep)
    # Eg-ac's budget is 200 steps: its last half holds the episodes ending at 108-122;
    # DDPG's (400) ends no episode after step 200.
    half = analysis.final_returns(data, 0.5).set_index("algo")["final_return"]
    assert half["egac"] == pytest.approx(np.mean([-3.0, -2.0, -1.0, -1.0, -0.5]))
    assert np.isnan(half["ddpg"])
    most = analysis.final_returns(data, 0.75).set_index("algo")["final_return"]
    assert most["egac"] == pytest.approx(np.mean(RETURNS_EGAC[1:]))  # steps > 50
    assert most["ddpg"] == -20.0  # steps 150 and 200 of 400
    curve = analysis.scalar_curve(data.scalars, "train/critic_loss")
    tail = analysis.final_window(curve, data.runs, 0.5)
    assert tail[tail["algo"] == "egac"]["value"].tolist() == pytest.approx([0.1])
    with pytest.raises(ValueError, match="fraction"):
        analysis.final_window(curve, data.runs, 0.0)


def test_analysis_and_plots_import_without_torch_or_pyplot() -> None:
    code = ("import sys, egac.analysis, egac.plots; "
            "bad = [m for m in ('torch', 'matplotlib.pyplot') if m in sys.modules]; "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120)
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------- acting alone
def _sweep_of(episodes: dict[str, list[tuple[int, int, float]]], num_envs: int = 1,
              budget: int = 400) -> analysis.SweepData:
    """Runs of (end step, length, return) episodes, without any files."""
    runs = pd.DataFrame([{"run": r, "algo": "ddpg", "overrides": "", "seed": 0, "path": r,
                          "total_steps": budget, "num_envs": num_envs,
                          "training_time_s": 1.0} for r in episodes])
    ep = pd.DataFrame([{"run": r, "algo": "ddpg", "overrides": "", "seed": 0, "step": s,
                        "episode": i, "env": 0, "return": ret, "length": n, "success": 0,
                        "wall_time": s / 100} for r, eps in episodes.items()
                       for i, (s, n, ret) in enumerate(eps)])
    return analysis.SweepData(Path("."), runs, pd.DataFrame(columns=["run", "step", "tag",
                                                                     "value"]), ep)


def test_steps_to_threshold_from_counts_only_episodes_starting_after_the_start() -> None:
    good, bad = -1.0, -20.0
    eps = [(s, 20, good if s <= 100 else bad) for s in range(20, 401, 20)]  # good early
    late = [(s, 20, bad if s <= 200 else good) for s in range(20, 401, 20)]
    data = _sweep_of({"early": eps, "late": late, "no_start": eps, "past_budget": eps})
    out = analysis.steps_to_threshold_from(
        data, -5.0, {"early": 100, "late": 110, "no_start": float("nan"),
                     "past_budget": 400}, group_size=2).set_index("run")
    # Threshold reached only before the start: censored at budget - start.
    assert out.at["early", "censored"] and out.at["early", "steps"] == 300
    assert out.at["early", "budget_steps"] == 300
    # The episode ending at 120 started at 100 < 110: the groups from 140 on count; the
    # first all-good pair ends at 240 (episodes ending 220 and 240): 130 steps after 110.
    assert not out.at["late", "censored"] and out.at["late", "steps"] == 240 - 110
    assert set(out.index) == {"early", "late"}  # no finite start, or none in the budget


def test_steps_to_threshold_from_dates_episode_starts_in_global_steps() -> None:
    # Two envs: an episode of 20 steps ending at global step 140 began at 100.
    eps = [(140, 20, -1.0), (150, 20, -1.0), (160, 20, -1.0)]
    data = _sweep_of({"r": eps}, num_envs=2)
    out = analysis.steps_to_threshold_from(data, -5.0, {"r": 100}, group_size=2)
    assert out["steps"].tolist() == [50.0]  # the group of the episodes ending 140 and 150
    out = analysis.steps_to_threshold_from(data, -5.0, {"r": 101}, group_size=2)
    assert out["steps"].tolist() == [160.0 - 101]  # the one from 100 is dropped
