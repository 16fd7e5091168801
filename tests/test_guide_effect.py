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


def _run(root: Path, overrides: str, algo: str, seed: int, learned_at: int) -> None:
    """A run of 40 ten-step episodes returning -20 until step ``learned_at``, then -1."""
    run = root / overrides
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(
        {"seed": seed, "algo": {"name": algo}, "train": {"total_steps": 400},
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
        ge.main([str(sweeps[1]), "--threshold", "-5", "--by", "variant",
                 "--reference", "paper"])
    err = capsys.readouterr().err
    assert "--reference 'paper': no such group" in err and "algo.arc.eta_cap=0.0" in err


def test_variant_keeps_bracketed_values_whole(ge) -> None:
    assert ge.variant("algo.encourager.theta_e=[0.5,0.05],seed=3", "egac") == (
        "algo.encourager.theta_e=[0.5,0.05]")
    assert ge.variant("+algo=sac,seed=0", "sac") == "sac"
