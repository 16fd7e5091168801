"""benchmarks/learning_efficiency.py end to end at a tiny scale: real joblib multiruns, real
evaluations, the RESULTS section, the JSON, and resuming (behaviour only: no number of a
200-step run means anything)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "learning_efficiency.py"
OTHER = "## Simulator throughput\n\nA section another benchmark wrote.\n"
# 10-step episodes, so a 200-step run finishes about 20 of them (several 4-episode groups).
ARGS = ["--steps", "200", "--seeds", "2", "--ablations", "eta_cap", "--ablation-seeds", "1",
        "--n-jobs", "2", "--extra-overrides", "+experiment=smoke env.max_episode_steps=10",
        "--eval-overrides", "steps=40", "--bootstrap-reps", "500"]
VERDICTS = {"yes", "no", "inconclusive", "inconclusive (censored)", "n/a (no runs)"}


@pytest.fixture(scope="module")
def le():
    return load_benchmark("learning_efficiency")


def _run(tmp: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *ARGS, "--out", str(tmp / "out"),
         "--results", str(tmp / "RESULTS.md")],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _checkpoints(tmp: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in (tmp / "out" / "sweeps").rglob("step_*.pt")}


INTERRUPTED = Path("compare", "+algo=sac,seed=1", "checkpoints", "step_000000200.pt")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Two invocations of the same command on a results file that already holds another
    section. The first trains and evaluates everything; then one run loses its final
    checkpoint, as if it had been killed before the end; the second invocation finds the
    rest done."""
    tmp = tmp_path_factory.mktemp("le")
    (tmp / "RESULTS.md").write_text("# Benchmark results\n\n" + OTHER)
    first = _run(tmp)
    (tmp / "out" / "sweeps" / INTERRUPTED).unlink()
    ckpts = _checkpoints(tmp)
    second = _run(tmp)
    return {"tmp": tmp, "first": first, "second": second, "ckpts_1": ckpts,
            "ckpts_2": _checkpoints(tmp), "results": (tmp / "RESULTS.md").read_text(),
            "json": json.loads((tmp / "learning_efficiency.json").read_text()),
            "abl_json": json.loads((tmp / "learning_efficiency_ablations.json").read_text())}


def _section(text: str, begin: str, end: str) -> str:
    assert text.count(begin) == 1 and text.count(end) == 1
    assert text.index(begin) < text.index(end)
    return text[text.index(begin):text.index(end)]


def test_first_run_trains_through_joblib_multiruns_and_evaluates_both_experiments(study):
    out = study["first"].stdout
    assert "-m +algo=ddpg,sac,egac seed=0,1" in out and "hydra/launcher=local" in out
    # eta_cap=0.3 is the paper's setting: its seed-0 run is the comparison's Eg-ac run.
    assert "algo.arc.eta_cap=0.0,0.1,0.2,0.5 seed=0" in out
    sweeps = study["tmp"] / "out" / "sweeps"
    assert sorted(p.parent.parent.name for p in (sweeps / "compare").glob(
        "*/checkpoints/step_000000200.pt")) == [
        "+algo=ddpg,seed=0", "+algo=ddpg,seed=1", "+algo=egac,seed=0", "+algo=egac,seed=1",
        "+algo=sac,seed=0", "+algo=sac,seed=1"]
    assert len(list((sweeps / "ablation_eta_cap").glob("*/checkpoints/step_*.pt"))) == 4
    for exp in ("exp1", "exp2"):
        assert f"[eval {exp}] 0 of 10 checkpoints evaluated; 10 to go" in out


def test_second_invocation_skips_finished_runs_and_retrains_the_interrupted_one(study):
    out = study["second"].stdout
    assert "[compare] 5 of 6 runs finished" in out and "1 to train" in out
    assert "egac.train -m +algo=sac seed=1 " in out
    assert "[ablation_eta_cap] 5 of 5 runs finished" in out and "0 to train" in out
    assert out.count("egac.train -m") == 1
    for exp in ("exp1", "exp2"):
        assert f"[eval {exp}] 9 of 10 checkpoints evaluated; 1 to go" in out
    before, after = study["ckpts_1"], study["ckpts_2"]
    retrained = study["tmp"] / "out" / "sweeps" / INTERRUPTED
    assert {p for p in after if after[p] != before.get(p)} == {retrained}
    assert set(after) == {*before, retrained}
    # The unfinished run was moved aside, not deleted.
    assert list((study["tmp"] / "out" / "incomplete").glob("*/compare/+algo=sac,seed=1"))


def test_results_section_replaces_only_its_own_markers(study, le):
    text = study["results"]
    assert text.startswith("# Benchmark results\n\n" + OTHER)
    body = _section(text, le.BEGIN, le.END)
    ablations = _section(text, le.ABL_BEGIN, le.ABL_END)
    assert text.index(le.END) < text.index(le.ABL_BEGIN)
    common = ("| command | `python benchmarks/learning_efficiency.py --steps 200",
              "| machine |", "torch ", "| date |", "N = 200 steps per run",
              "`+experiment=smoke env.max_episode_steps=10`", "| \"learned\" |")
    for field in (*common, "2 seeds (0-1) per algorithm", "| claim | paper |"):
        assert field in body, field
    for field in (*common, "1 seed (0) per ablation value", "### Ablation: adoption-rate cap"):
        assert field in ablations, field
    assert "### Ablation" not in body and "| claim | paper |" not in ablations


def test_claims_table_has_a_row_per_claim_with_a_computed_verdict(study, le):
    lines = study["results"].splitlines()
    head = lines.index("| claim | paper | egac | reproduces? |")
    rows = [line for line in lines[head + 2:] if line.startswith("| ")]
    rows = rows[:len(le.CLAIMS)]
    for claim, row in zip(le.CLAIMS, rows, strict=True):
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        assert cells[0] == claim.text and cells[1] == claim.paper
        assert cells[2] != "—" and cells[3] in VERDICTS, row
    texts = " ".join(c.text for c in le.CLAIMS)
    for topic in ("20% faster than DDPG", "20% faster than SAC", "Episodes within N, SAC",
                  "Episodes within N, DDPG", "Episodes within N, Eg-ac", "critic loss",
                  "Exp. 1", "Exp. 2", "Training time"):
        assert topic in texts
    assert "| 0.3 (paper) | 1 |" in study["results"]


def test_json_holds_every_number(study, le):
    d = study["json"]
    assert set(d) == {"meta", "threshold", "algos", "ratios", "claims", "missing", "runs"}
    assert d["missing"] == []
    meta = d["meta"]
    assert (meta["steps"], meta["seeds"], meta["ablation_seeds"]) == (200, 2, 1)
    assert meta["extra_overrides"] == ["+experiment=smoke", "env.max_episode_steps=10"]
    thr = d["threshold"]
    assert thr["source"] == "measured"
    assert thr["random_return"] < thr["threshold"] < thr["encourager_return"]
    assert thr["threshold"] == pytest.approx(
        thr["random_return"] + 0.9 * (thr["encourager_return"] - thr["random_return"]))
    assert set(d["algos"]) == {"ddpg", "sac", "egac"}
    for algo, stats in d["algos"].items():
        assert set(stats) == set(le.METRICS), algo
        steps = stats["steps"]
        assert steps["runs"] == 2 and steps["ci_low"] <= steps["iqm"] <= steps["ci_high"]
        assert 0 < stats["exp1_steady_state_error"]["iqm"] < 1
    assert {(r["denominator"], r["value"]) for r in d["ratios"]} == {
        (den, m) for den in ("ddpg", "sac") for m in le.RATIO_METRICS}
    assert [c["claim"] for c in d["claims"]] == [c.text for c in le.CLAIMS]
    assert all(c["reproduces"] in VERDICTS for c in d["claims"])
    assert {(r["algo"], r["seed"]) for r in d["runs"]} == {
        (a, s) for a in ("ddpg", "sac", "egac") for s in (0, 1)}
    a = study["abl_json"]
    assert set(a) == {"meta", "threshold", "ablations", "missing", "runs"}
    assert a["missing"] == [] and a["threshold"] == thr
    assert a["meta"]["json"].endswith("learning_efficiency_ablations.json")
    (abl,) = a["ablations"]
    assert [v["label"] for v in abl["values"]] == ["0.0", "0.1", "0.2", "0.3", "0.5"]
    assert [v["paper_setting"] for v in abl["values"]] == [False, False, False, True, False]
    assert all(v["stats"]["steps"]["runs"] == 1 for v in abl["values"])
    assert abl["values"][0]["ratio_to_paper"]["denominator"] == "0.3"
    # The paper setting's row is the comparison's Eg-ac seed-0 run.
    assert {(r["sweep"], r["variant"], r["seed"]) for r in a["runs"]} == {
        *(("ablation_eta_cap", v, 0) for v in ("0.0", "0.1", "0.2", "0.5")),
        ("compare", "0.3", 0)}
    for r in [*d["runs"], *a["runs"]]:
        assert r["episodes"] >= 10 and r["training_time_s"] > 0
        assert r["exp1_mean_error"] is not None and r["exp2_mean_error"] is not None


def test_ablations_alone_leave_the_comparison_section_in_place(study, le):
    """``--algos egac`` (the ablations and their paper setting only) rewrites the ablation
    section and its JSON and leaves the comparison of every algorithm as it was."""
    tmp = study["tmp"]
    results, other_json = tmp / "partial" / "RESULTS.md", tmp / "partial" / "cmp.json"
    results.parent.mkdir()
    results.write_text(study["results"])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *ARGS, "--algos", "egac", "--out", str(tmp / "out"),
         "--results", str(results), "--json", str(other_json)],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "egac.train -m" not in proc.stdout  # every run is reused
    assert "comparison section not written: --algos egac compares nothing" in proc.stdout
    text = results.read_text()
    assert _section(text, le.BEGIN, le.END) == _section(study["results"], le.BEGIN, le.END)
    assert "--algos egac" in _section(text, le.ABL_BEGIN, le.ABL_END)
    assert not other_json.exists()
    (abl,) = json.loads((results.parent / "learning_efficiency_ablations.json").read_text()
                        )["ablations"]
    assert abl["values"] == study["abl_json"]["ablations"][0]["values"]


def test_an_out_dir_of_another_budget_is_refused(study):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--steps", "300", "--seeds", "2", "--ablations", "none",
         "--extra-overrides", "+experiment=smoke env.max_episode_steps=10",
         "--out", str(study["tmp"] / "out"), "--results", str(study["tmp"] / "other.md")],
        env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "holds runs trained with other settings" in proc.stderr
    assert "train.total_steps=200" in proc.stderr
    assert not (study["tmp"] / "other.md").exists()


@pytest.mark.parametrize(("rule", "value", "ci", "expected"), [
    ("below", 0.8, (0.5, 0.7), "yes"),
    ("below", 0.8, (0.7, 0.9), "inconclusive"),
    ("below", 0.8, (0.8, 1.1), "no"),
    ("above", 1.0, (1.05, 1.3), "yes"),
    ("above", 1.0, (0.7, 1.0), "no"),
    ("approx", 4100, (3500, 5000), "yes"),
    ("approx", 4100, (3000, 4500), "inconclusive"),
    ("approx", 4100, (20, 22), "no"),
])
def test_verdicts_follow_the_intervals(le, rule, value, ci, expected):
    est = {"ci_low": ci[0], "ci_high": ci[1]}
    assert le.verdict(rule, value, est) == expected


def test_a_censored_lower_bound_never_decides_against_itself(le):
    # Eg-ac's IQM is a lower bound: "faster" cannot be claimed, "not faster" can.
    num_lb = {"ci_low": 0.5, "ci_high": 0.7, "censored_in_iqm_numerator": True,
              "censored_in_iqm_denominator": False}
    assert le.verdict("below", 0.8, num_lb) == "inconclusive (censored)"
    assert le.verdict("below", 0.8, {**num_lb, "ci_low": 0.9, "ci_high": 1.2}) == "no"
    # DDPG's IQM is a lower bound: "faster" stands, "not faster" cannot be claimed.
    den_lb = {**num_lb, "censored_in_iqm_numerator": False,
              "censored_in_iqm_denominator": True}
    assert le.verdict("below", 0.8, den_lb) == "yes"
    assert le.verdict("below", 0.8, {**den_lb, "ci_low": 0.9, "ci_high": 1.2}) == (
        "inconclusive (censored)")
    assert le.verdict("below", 0.8, None) == "n/a (no runs)"


def test_write_section_creates_appends_and_replaces(le, tmp_path):
    path = tmp_path / "sub" / "RESULTS.md"
    first = f"{le.BEGIN}\nA\n{le.END}\n"
    le.write_section(path, first)
    assert path.read_text().endswith(first)
    path.write_text(path.read_text() + "\n## Later section\n")
    le.write_section(path, f"{le.BEGIN}\nB\n{le.END}\n")
    text = path.read_text()
    assert "\nB\n" in text and "\nA\n" not in text and text.endswith("## Later section\n")


def test_pending_variants_become_as_few_multiruns_as_products_allow(le):
    def v(c, s):
        return le.Variant((("algo.arc.cutoff_step", c), ("algo.arc.schedule", s)))

    full = [v(c, s) for c in ("1000", "3000", "6000") for s in ("hard", "linear")]
    assert le.product_blocks(full) == [full]
    without_paper = [x for x in full if x != v("3000", "hard")]
    blocks = le.product_blocks(without_paper)
    assert sorted(map(len, blocks)) == [1, 4]
    assert [x for b in blocks for x in b if x not in without_paper] == []
    assert sum(map(len, blocks)) == len(without_paper)


def test_population_commands_carry_the_launcher_and_its_member_limit(le, tmp_path):
    sweep = le.Sweep("ablation_eta_cap", ["+algo=egac"], ["algo.arc.eta_cap"],
                     [le.Variant((("algo.arc.eta_cap", x),)) for x in ("0.0", "0.5")],
                     [0, 1])
    pending = {v: [0, 1] for v in sweep.variants}

    def command(**kw):
        (cmd,) = le.multirun_commands(sweep, pending, ["train.total_steps=200"], tmp_path, 2,
                                      [], **kw)
        return cmd

    pop = command(launcher="population", max_members=10)
    assert "algo.arc.eta_cap=0.0,0.5" in pop and "seed=0,1" in pop
    assert {"hydra/launcher=population", "hydra.launcher.processes=2",
            "hydra.launcher.threads=1", "hydra.launcher.max_members=10"} <= set(pop)
    assert not any("max_members" in a for a in command(launcher="population"))
    local = command()
    assert "hydra/launcher=local" in local and not any("max_members" in a for a in local)


def test_max_members_is_refused_without_the_population_launcher(le):
    with pytest.raises(SystemExit):
        le.parse_args(["--max-members", "8"])
    with pytest.raises(SystemExit):
        le.parse_args(["--launcher", "population", "--max-members", "0"])
    assert le.parse_args(["--launcher", "population", "--max-members", "8"]).max_members == 8
