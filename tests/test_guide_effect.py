"""benchmarks/guide_effect.py on sweeps with known episode logs: steps after the cutoff to
the threshold, grouped by algorithm or by swept overrides over several sweeps."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import load_benchmark

CUTOFF = 100


@pytest.fixture(scope="module")
def ge():
    return load_benchmark("guide_effect")


def _run(root: Path, overrides: str, algo: str, seed: int, learned_at: int,
         cutoff: int | None = None) -> None:
    """A run of 40 ten-step episodes returning -20 until step ``learned_at``, then -1
    (``cutoff``: its ``algo.arc.cutoff_step``)."""
    run = root / overrides
    (run / ".hydra").mkdir(parents=True)
    algo_cfg: dict = {"name": algo}
    if cutoff is not None:
        algo_cfg["arc"] = {"cutoff_step": cutoff}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(
        {"seed": seed, "algo": algo_cfg, "train": {"total_steps": 400},
         "env": {"num_envs": 1}}))
    (run / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump(
        {"hydra": {"job": {"override_dirname": overrides}}}))
    step = list(range(10, 401, 10))
    pd.DataFrame({"step": step, "episode": range(40), "env": 0,
                  "return": [-20.0 if s < learned_at else -1.0 for s in step],
                  "length": 10, "success": 0, "wall_time": [s / 100 for s in step]}
                 ).to_csv(run / "episodes.csv", index=False)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("ge")
    compare, ablation = root / "compare", root / "ablation_eta_cap"
    for seed in (0, 1):
        _run(compare, f"+algo=egac,seed={seed}", "egac", seed, learned_at=CUTOFF)
        _run(compare, f"+algo=ddpg,seed={seed}", "ddpg", seed, learned_at=200)
        _run(ablation, f"algo.arc.eta_cap=0.0,seed={seed}", "egac", seed, learned_at=200)
        _run(ablation, f"algo.encourager.theta_e=[0.5,0.0],seed={seed}", "egac", seed,
             learned_at=CUTOFF)
    return compare, ablation


def _steps(out: dict) -> dict[str, float]:
    return {r["algo"]: r["iqm"] for r in out["steps_to_threshold_after_cutoff"]}


def test_by_algorithm_counts_steps_after_the_cutoff(ge, sweeps) -> None:
    out = ge.main([str(sweeps[0]), "--threshold", "-5", "--cutoff", str(CUTOFF),
                   "--reps", "200"])
    # Eg-ac's first post-cutoff group (episodes ending at 100-130) already qualifies; DDPG's
    # returns turn at 200, so its group ending at 250 is the first.
    assert _steps(out) == {"egac": 30, "ddpg": 150}
    assert out["ratio_after_cutoff_egac_ddpg"]["ratio"] == pytest.approx(0.2)


def test_by_variant_groups_runs_of_several_sweeps_by_their_swept_overrides(ge, sweeps) -> None:
    out = ge.main([*map(str, sweeps), "--threshold", "-5", "--cutoff", str(CUTOFF),
                   "--by", "variant", "--reps", "200"])
    assert _steps(out) == {"egac": 30, "ddpg": 150, "algo.arc.eta_cap=0.0": 150,
                           "algo.encourager.theta_e=[0.5,0.0]": 30}
    assert all(r["runs"] == 2 for r in out["steps_to_threshold_after_cutoff"])
    # Each group against the reference (the comparison's Eg-ac runs).
    assert out["ratio_after_cutoff_algo.arc.eta_cap=0.0_egac"]["ratio"] == pytest.approx(5.0)
    assert set(k for k in out if k.startswith("ratio")) == {
        f"ratio_after_cutoff_{g}_egac" for g in
        ("ddpg", "algo.arc.eta_cap=0.0", "algo.encourager.theta_e=[0.5,0.0]")}


def test_an_unknown_reference_is_refused_with_the_groups(ge, sweeps, capsys) -> None:
    with pytest.raises(SystemExit):
        ge.main([str(sweeps[1]), "--threshold", "-5", "--cutoff", str(CUTOFF), "--by",
                 "variant", "--reference", "paper"])
    err = capsys.readouterr().err
    assert "--reference 'paper': no such group" in err and "algo.arc.eta_cap=0.0" in err


def test_variant_keeps_bracketed_values_whole(ge) -> None:
    assert ge.variant("algo.encourager.theta_e=[0.5,0.05],seed=3", "egac") == (
        "algo.encourager.theta_e=[0.5,0.05]")
    assert ge.variant("+algo=sac,seed=0", "sac") == "sac"


def test_own_cutoff_counts_each_run_from_its_own_cutoff_step(ge, tmp_path) -> None:
    # Both variants' returns turn at step 260. Groups of four episodes are counted from
    # each run's cutoff, so the first all-learned group ends at 290 for both: 190 steps
    # after cutoff 100, 70 after cutoff 220.
    for seed in (0, 1):
        _run(tmp_path, f"algo.arc.cutoff_step=100,seed={seed}", "egac", seed, 260, cutoff=100)
        _run(tmp_path, f"algo.arc.cutoff_step=220,seed={seed}", "egac", seed, 260, cutoff=220)
    out = ge.main([str(tmp_path), "--threshold", "-5", "--cutoff", "own", "--by", "variant",
                   "--reference", "algo.arc.cutoff_step=100", "--reps", "200"])
    assert _steps(out) == {"algo.arc.cutoff_step=100": 190, "algo.arc.cutoff_step=220": 70}
    assert out["cutoff"] == "own"
    assert out["ratio_after_cutoff_algo.arc.cutoff_step=220_algo.arc.cutoff_step=100"][
        "ratio"] == pytest.approx(70 / 190)
    # One fixed cutoff for both measures both from step 100.
    fixed = ge.main([str(tmp_path), "--threshold", "-5", "--cutoff", "100", "--by", "variant",
                     "--reference", "algo.arc.cutoff_step=100", "--reps", "200"])
    assert _steps(fixed) == {"algo.arc.cutoff_step=100": 190, "algo.arc.cutoff_step=220": 190}


def test_own_cutoff_refuses_a_run_without_one(ge, sweeps, capsys) -> None:
    with pytest.raises(SystemExit, match="has no algo.arc.cutoff_step"):
        ge.main([str(sweeps[0]), "--threshold", "-5", "--cutoff", "own"])


@pytest.mark.parametrize("bad", ["-1", "late", "1.5"])
def test_a_bad_cutoff_is_refused(ge, sweeps, capsys, bad) -> None:
    with pytest.raises(SystemExit):
        ge.main([str(sweeps[0]), "--threshold", "-5", "--cutoff", bad])
    assert "must be a step >= 0 or 'own'" in capsys.readouterr().err


def test_a_cutoff_past_the_budget_is_refused(ge, sweeps, capsys) -> None:
    with pytest.raises(SystemExit):
        ge.main([str(sweeps[0]), "--threshold", "-5", "--cutoff", "400"])
    assert "at or past the budget" in capsys.readouterr().err
