"""notebooks/paper_figures.ipynb runs headless on a real tiny sweep and draws Fig. 7-20.

The test makes the logs the notebook reads: a 3-algorithm × 2-seed smoke sweep through
``python -m egac.train -m`` and both tracking experiments through ``python -m
egac.evaluate -m``. Any failing cell fails the test (nbclient raises CellExecutionError).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from matplotlib.figure import Figure
from nbclient import NotebookClient

from egac import analysis, plots

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "paper_figures.ipynb"
FIGURES = ["fig07_rewards", "fig08_episode_steps", "fig09_training_time",
           "fig10_execution_frequency", "fig11_critic_loss", "efficiency",
           "fig12_exp1_trajectory", "fig13_exp1_error", "fig14_exp1_displacement",
           "fig15_exp1_velocity", "fig16_exp2_trajectory", "fig17_exp2_error",
           "fig18_exp2_displacement", "fig19_exp2_velocity", "fig20_step_time"]


def _cli(*args: str, cwd: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(sweep dir, evaluation dir): short episodes, so each run finishes about 20."""
    root = tmp_path_factory.mktemp("paper")
    _cli("egac.train", "-m", "+algo=ddpg,sac,egac", "seed=0,1", "+experiment=smoke",
         "train.total_steps=200", "env.max_episode_steps=10", "device=cpu",
         "hydra.sweep.dir=sweep", cwd=root)
    _cli("egac.evaluate", "-m", f"checkpoints={root / 'sweep'}", "experiment_kind=exp1,exp2",
         "steps=40", "hydra.sweep.dir=eval", cwd=root)
    return root / "sweep", root / "eval"


def _execute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **env: str
             ) -> nbformat.NotebookNode:
    for k in ("EGAC_SWEEP_DIR", "EGAC_EVAL_DIR"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)  # the kernel inherits the environment
    monkeypatch.setenv("EGAC_FIGURES_DIR", str(tmp_path / "figures"))
    monkeypatch.setenv("EGAC_BOOTSTRAP_REPS", "500")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    return nb


def test_notebook_redraws_every_figure_from_the_logs(logs: tuple[Path, Path], tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    sweep, evals = logs
    nb = _execute(tmp_path, monkeypatch, EGAC_SWEEP_DIR=str(sweep), EGAC_EVAL_DIR=str(evals))
    saved = sorted(p.stem for p in (tmp_path / "figures").glob("*.png"))
    assert saved == sorted(FIGURES)
    for name in FIGURES:
        assert (tmp_path / "figures" / f"{name}.png").stat().st_size > 10_000, name
    shown = sum("image/png" in out.get("data", {}) for cell in nb.cells
                if cell.cell_type == "code" for out in cell.outputs)
    assert shown == len(FIGURES)  # each figure is also displayed inline
    errors = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs
              if out.output_type == "error"]
    assert not errors


def test_notebook_without_a_sweep_asks_for_one(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from nbclient.exceptions import CellExecutionError

    with pytest.raises(CellExecutionError, match="set EGAC_SWEEP_DIR"):
        _execute(tmp_path, monkeypatch)
    assert not any((tmp_path / "figures").glob("*.png"))  # it trains nothing itself


def test_a_real_sweep_loads_into_tidy_tables(logs: tuple[Path, Path]) -> None:
    data = analysis.load(logs[0])
    assert sorted(zip(data.runs["algo"], data.runs["seed"], strict=True)) == [
        ("ddpg", 0), ("ddpg", 1), ("egac", 0), ("egac", 1), ("sac", 0), ("sac", 1)]
    assert all("seed=" in o and "+algo=" in o for o in data.runs["overrides"])
    tags = data.scalars.groupby("algo")["tag"].agg(set)
    sb3 = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate",
           "train/critic_loss", "train/actor_loss", "time/fps"}
    for algo in ("ddpg", "sac", "egac"):
        assert sb3 <= tags[algo], algo
    assert "guide/eta_mean" in tags["egac"] and "guide/eta_mean" not in tags["ddpg"]
    groups = analysis.episode_groups(data.episodes)
    assert (groups.groupby("run")["group"].max() >= 3).all()  # >= 4 groups per run
    # With 10-step episodes the episode table accounts for (almost) every step.
    summary = analysis.run_summary(data)
    assert (summary["total_steps"] == 200).all()
    assert (summary["episodes"] * 10 >= summary["total_steps"] * 0.5).all()


def test_plots_are_functions_that_return_figures(logs: tuple[Path, Path]) -> None:
    data = analysis.load(logs[0])
    groups = analysis.episode_groups(data.episodes)
    per_run = analysis.steps_to_threshold(data, -2.0)
    ev = analysis.load_evaluation(analysis.find_evaluations(logs[1])[0])
    assert ev.experiment_kind == "exp1" and len(ev.summary) == 6
    figures = [
        plots.plot_rewards(groups), plots.plot_rewards(groups, x="step"),
        plots.plot_episode_steps(groups), plots.plot_execution_frequency(groups),
        plots.plot_training_time(groups, analysis.run_summary(data)),
        plots.plot_critic_loss(data.scalars),
        plots.plot_efficiency(analysis.aggregate(per_run, reps=200),
                              analysis.efficiency_ratios(per_run, reps=200)),
        plots.plot_trajectory_3d(ev.tracks), plots.plot_tracking_error(ev.tracks),
        plots.plot_displacement(ev.tracks), plots.plot_velocity(ev.tracks),
        plots.plot_step_time(ev.tracks),
    ]
    for fig in figures:
        assert isinstance(fig, Figure)
        assert any(ax.has_data() for ax in fig.axes)
    # Six policies plus the target in every tracking panel.
    assert len(figures[8].axes[0].get_lines()) == 6
    assert len(figures[9].axes[0].get_lines()) == 7
