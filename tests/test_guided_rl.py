"""benchmarks/guided_rl.py: the study in parts through real smoke multiruns, analysed
together, and its guide stop / guide budget per guide on known logs."""

from __future__ import annotations

import math
import shutil

import pandas as pd
import pytest
from conftest import load_benchmark

from egac import provenance

PAIRS = "ddpg+none,ddpg+arc"


@pytest.fixture(scope="module")
def study():
    return load_benchmark("guided_rl")


@pytest.fixture(scope="module")
def parts(study, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Two parts in two roots: seed 0 of DDPG and Eg-ac with tracking, seed 1 of Eg-ac
    without."""
    root = tmp_path_factory.mktemp("guided_rl")
    a = study.main(["--smoke", "--out", str(root / "a"), "--pairs", PAIRS, "--seeds", "1",
                    "--reps", "100", "--json", str(root / "a.json"),
                    "--markdown", str(root / "RESULTS.md")])
    b = study.main(["--smoke", "--out", str(root / "b"), "--pairs", "ddpg+arc",
                    "--first-seed", "1", "--seeds", "1", "--reps", "100", "--no-tracking"])
    return {"root": root, "a": a, "b": b}


def test_a_part_reports_every_measure_of_every_run(study, parts) -> None:
    runs = pd.DataFrame(parts["a"]["runs"])
    assert list(runs.columns) == study.RUN_COLUMNS
    assert sorted(runs["label"]) == ["ddpg+arc", "ddpg+none"] and set(runs["seed"]) == {0}
    finite = ["steps", "guide_stop", "steps_alone", "guide_steps", "episodes",
              "exp1_mean_error", "exp1_steady_state_error", "exp2_mean_error",
              "exp2_steady_state_error"]
    assert runs[finite].notna().all().all(), runs[finite]
    egac = runs.set_index("label").loc["ddpg+arc"]
    assert egac["guide_stop"] == 150 == egac["guide_steps"]  # SMOKE_GUIDE's cutoff
    assert 0 < egac["eta_mean"] <= 0.3  # η ~ U[0, cap 0.3]
    ddpg = runs.set_index("label").loc["ddpg+none"]
    assert ddpg["guide_stop"] == 0 == ddpg["guide_steps"]
    assert ddpg["steps_alone"] == ddpg["steps"]  # no guide: acting alone from step 0
    out = parts["root"] / "a"
    for r in parts["a"]["runs"]:  # relative to the repository where they lie inside it
        assert r["path"] == provenance.relative_path(out / r["label"] / f"seed_{r['seed']}")


def test_results_hold_provenance_ratios_and_a_markdown_section(study, parts) -> None:
    rep = parts["a"]
    assert {"command", "code", "machine", "date", "roots"} <= set(rep["meta"])
    assert rep["meta"]["command"].startswith("python benchmarks/guided_rl.py --smoke")
    assert [c.split()[:4] for c in rep["commands"]] == [
        ["python", "-m", "egac.train", "-m"]] * 2  # no interpreter path
    got = {(r["numerator"], r["denominator"], r["value"]) for r in rep["ratios"]}
    assert ("ddpg+arc", "ddpg+none", "steps") in got
    assert ("ddpg+none", "ddpg+arc", "exp2_steady_state_error") in got
    assert all(math.isfinite(r["ratio"]) for r in rep["ratios"])
    text = (parts["root"] / "RESULTS.md").read_text()
    assert study.BEGIN in text and study.END in text and "| Eg-ac | 1 |" in text
    assert "Ratios to DDPG" in text and "Ratios to Eg-ac" in text


def test_analyse_only_pools_the_parts_as_one_root_of_both(study, parts) -> None:
    root = parts["root"]
    both = study.main(["--analyse-only", str(root / "a"), str(root / "b"), "--no-tracking",
                       "--reps", "100", "--json", str(root / "both.json")])
    assert both["commands"] == [] and both["summary"]["ddpg+arc"]["seeds"] == [0, 1]
    assert both["summary"]["ddpg+none"]["seeds"] == [0]
    cols = [c for c in study.RUN_COLUMNS if not c.startswith("exp") and c != "path"]
    parts_rows = pd.concat([pd.DataFrame(parts["a"]["runs"]),
                            pd.DataFrame(parts["b"]["runs"])])[cols]
    pd.testing.assert_frame_equal(
        pd.DataFrame(both["runs"])[cols].sort_values(["label", "seed"], ignore_index=True),
        parts_rows.sort_values(["label", "seed"], ignore_index=True), check_dtype=False)
    # The same runs in one root give the same numbers.
    one = root / "one"
    shutil.copytree(root / "a", one)
    shutil.copytree(root / "b" / "ddpg+arc" / "seed_1", one / "ddpg+arc" / "seed_1")
    single = study.main(["--analyse-only", str(one), "--no-tracking", "--reps", "100",
                         "--json", str(root / "one.json")])
    assert single["summary"] == both["summary"] and single["ratios"] == both["ratios"]
    # --max-seeds: every pair on its lowest seeds only (Eg-ac's seed 1 left out, saying so).
    first = study.main(["--analyse-only", str(root / "a"), str(root / "b"), "--no-tracking",
                        "--reps", "100", "--max-seeds", "1", "--json", str(root / "m.json")])
    assert {k: v["seeds"] for k, v in first["summary"].items()} == {"ddpg+arc": [0],
                                                                    "ddpg+none": [0]}
    assert [s.endswith("ddpg+arc seed 1 beyond --max-seeds 1") for s in first["skipped"]
            ] == [True]


def test_a_rerun_trains_nothing_finished_and_an_unfinished_run_is_skipped(study,
                                                                         parts) -> None:
    root = parts["root"]
    again = study.main(["--smoke", "--out", str(root / "a"), "--pairs", PAIRS, "--seeds",
                        "1", "--dry-run"])
    assert again["commands"] == []
    damaged = root / "damaged"
    shutil.copytree(root / "b", damaged)
    for ckpt in (damaged / "ddpg+arc" / "seed_1" / "checkpoints").iterdir():
        ckpt.unlink()
    out = study.main(["--analyse-only", str(root / "a"), str(damaged), "--no-tracking",
                      "--reps", "100", "--json", str(root / "damaged.json")])
    assert out["summary"]["ddpg+arc"]["seeds"] == [0]
    assert len(out["skipped"]) == 1 and "seed_1: no final checkpoint" in out["skipped"][0]
    plan = study.main(["--smoke", "--out", str(damaged), "--pairs", "ddpg+arc",
                       "--first-seed", "1", "--seeds", "1", "--dry-run"])
    assert len(plan["commands"]) == 1 and "seed=1" in plan["commands"][0]


def test_pairs_choose_the_multiruns_one_per_guide(study) -> None:
    cmds = study.main(["--smoke", "--dry-run", "--out", "/nonexistent", "--pairs",
                       "ddpg+none,sac+none,sac+arc,ddpg+jsrl", "--first-seed", "4"])["commands"]
    assert [[o for o in c if o.startswith(("+algo=", "guide=", "seed="))] for c in cmds] == [
        ["+algo=ddpg,sac", "guide=none", "seed=4,5"], ["+algo=sac", "guide=arc", "seed=4,5"],
        ["+algo=ddpg", "guide=jsrl", "seed=4,5"]]
    assert "algo.jsrl.h0=40" in cmds[2] and not any("algo.jsrl" in o for o in cmds[0])
    with pytest.raises(SystemExit):
        study.main(["--dry-run", "--pairs", "ddpg+arc,egac+arc"])


def _scalars(rows: list[tuple[int, str, float]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["step", "tag", "value"])


def test_each_guide_stops_where_its_config_or_log_says(study) -> None:
    cfg = {"train": {"total_steps": 1000}, "algo": {"arc": {"cutoff_step": 300},
                                                    "demos": {"steps": 200},
                                                    "jsrl": {"h0": 64}}}
    none = _scalars([])
    assert study.guide_stop("none", cfg, none) == (0.0, "")
    assert study.guide_stop("arc", cfg, none) == (300.0, "")
    assert study.guide_stop("demos", cfg, none) == (200.0, "")
    stop, note = study.guide_stop("residual", cfg, none)
    assert math.isnan(stop) and note.startswith("n/a")
    h = [(200, "guide/jsrl_horizon", 64.0), (400, "guide/jsrl_horizon", 0.0),
         (600, "guide/jsrl_horizon", 0.0)]
    assert study.guide_stop("jsrl", cfg, _scalars(h)) == (400.0, "")
    stop, note = study.guide_stop("jsrl", cfg, _scalars(h[:1]))
    assert math.isnan(stop) and note.startswith("guide on at end")


def test_the_guide_budget_counts_the_steps_the_guide_acted_in(study) -> None:
    share = [(200, "guide/encourager_share", 0.5), (400, "guide/encourager_share", 0.25),
             (600, "guide/encourager_share", 0.0)]
    # 0.5 · 200 + 0.25 · 200 + 0 · 200 steps.
    assert study.guide_budget("jsrl", 400, 600, _scalars(share))[0] == 150.0
    eta = [(200, "guide/eta_mean", 0.1), (400, "guide/eta_mean", 0.2),
           (600, "guide/eta_mean", 0.0)]
    steps, mean = study.guide_budget("arc", 400, 600, _scalars(eta))
    assert steps == 400 and mean == pytest.approx(0.15)  # the log after the cutoff left out
    assert study.guide_budget("residual", math.nan, 600, _scalars([]))[0] == 600
    assert study.guide_budget("demos", 120, 600, _scalars(
        [(200, "guide/demo_transitions", 120.0)]))[0] == 120


def test_egac_runs_pool_with_ddpg_plus_arc(study) -> None:
    assert study.label_of("egac", "???") == ("ddpg+arc", "arc")
    assert study.label_of("egac", None) == ("ddpg+arc", "arc")
    assert study.label_of("sac", "arc") == ("sac+arc", "arc")
    assert study.label_of("td3", None) == ("td3+none", "none")


def test_without_guide_settings_guides_share_a_multirun(study) -> None:
    cmds = study.main(["--dry-run", "--out", "/nonexistent", "--seeds", "3",
                       "--n-jobs", "2"])["commands"]
    assert [[o for o in c if o.startswith(("+algo=", "guide=", "hydra.launcher.n_jobs"))]
            for c in cmds] == [
        ["+algo=ddpg,td3,sac", "guide=none,arc", "hydra.launcher.n_jobs=2"],
        ["+algo=ddpg", "guide=residual,jsrl,demos", "hydra.launcher.n_jobs=2"]]
