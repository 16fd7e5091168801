"""benchmarks/pace_check.py: a real population and a real joblib worker side by side (tiny
networks; behaviour only, the times are never asserted)."""

from __future__ import annotations

import json
import statistics
import subprocess
from pathlib import Path

import pytest
from conftest import load_benchmark

from egac import analysis
from egac.run_names import NAME_MAX

TINY = ("device=cpu train.checkpoint_interval=0 env.max_episode_steps=40 env.num_envs=2 "
        "algo.actor_hidden=[32,32,32] algo.critic_state_hidden=[32] "
        "algo.critic_action_hidden=[32] algo.critic_joint_hidden=[32] algo.batch_size=32 "
        "algo.learning_starts=64 algo.buffer_size=1000 algo.compile=false "
        "train.final_eval_episodes=4 train.log_interval=20")


def test_a_pace_check_times_both_sides_and_stops_the_solo_one(tmp_path) -> None:
    pace = load_benchmark("pace_check")
    out, record_file = tmp_path / "pace", tmp_path / "pace.json"
    argv = ["--members", "2", "--solo-runs", "50", "--steps", "200", "--extra", TINY,
            "--out", str(out), "--json", str(record_file)]
    record = pace.main(argv)
    assert json.loads(record_file.read_text()) == record
    assert record["command"] == "python benchmarks/pace_check.py " + " ".join(
        a if " " not in a else f"'{a}'" for a in argv)  # what was run, not pytest's argv
    # 50 seeds queued, more than can train while the population does: stopped, not ended
    assert record["solo_side_ended_early_exit"] is None
    assert record["population_member_steps_per_s"] == pytest.approx(
        2 * 200 / record["population_wall_s"], rel=1e-2)
    runs = record["solo_runs"]
    assert runs and [r["seed"] for r in runs] == list(range(len(runs)))  # in start order
    for r in runs:
        assert (out / "local" / r["run"] / "final_eval.csv").exists() and r["wall_s"] > 0
    assert record["solo_steps_per_s"] == pytest.approx(
        200 * len(runs) / sum(r["wall_s"] for r in runs), rel=1e-2)
    assert record["population_over_solo_per_core"] == pytest.approx(
        record["population_member_steps_per_s"] / record["solo_steps_per_s"], rel=1e-2)
    # every seed on both sides compared: equal episodes, or the step where they part
    assert set(record["same_as_solo"]) == {str(r["seed"]) for r in runs if r["seed"] < 2}
    for v in record["same_as_solo"].values():
        assert v == "same" or 0 < v <= 200
    # what both sides learned, per seed both trained, as egac.analysis reads each run
    learned = record["learning"]
    assert set(learned["per_seed"]) == set(record["same_as_solo"])
    for seed, sides in learned["per_seed"].items():
        for side, sweep in (("population", out / "population"), ("solo", out / "local")):
            t = analysis.steps_to_threshold(analysis.load(sweep), learned["threshold"])
            row = t[t["seed"] == int(seed)].iloc[0]
            assert sides[side]["steps"] == row["steps"]
            assert sides[side]["censored"] == bool(row["censored"])
    for side in ("population", "solo"):
        assert learned["mean"][side]["steps"] == pytest.approx(
            sum(v[side]["steps"] for v in learned["per_seed"].values()) / len(learned["per_seed"]))
    # each side's pace over the second half of its runs, from the runs' own clocks
    st = record["steady"]
    assert st["from_step"] == 100
    members = [pace.steady_pace(d, 100) for d in pace.run_dirs(out / "population")]
    assert len(members) == 2
    assert st["population_ms_per_member_step"] == pytest.approx(
        statistics.median(members) / 2, abs=2e-3)
    solos = [pace.steady_pace(out / "local" / r["run"], 100) for r in runs]
    assert st["solo_ms_per_step"] == pytest.approx(sum(solos) / len(solos), abs=2e-3)
    for r, ms in zip(runs, solos, strict=True):  # a half of a run is part of its time
        assert 0 < ms * 100 / 1e3 <= r["wall_s"]
    assert st["population_over_solo"] == pytest.approx(
        st["solo_ms_per_step"] / st["population_ms_per_member_step"], rel=1e-2)
    # no solo run is left training once the check has returned
    left = subprocess.run(["pgrep", "-f", f"hydra.sweep.dir={out}/local"],
                          capture_output=True, text=True).stdout
    assert left == ""
    # these overrides name run dirs past 255 bytes: cut (egac/run_names.py), and read by
    # egac.analysis with their full overrides, on both sides
    for side, n in (("population", 2), ("local", len(runs))):
        data = analysis.load(out / side)
        finished = data.runs[[(Path(p) / "final_eval.csv").exists()
                              for p in data.runs["path"]]]
        assert len(finished) >= n
        for row in finished.itertuples():
            assert len(row.run.encode()) <= NAME_MAX and "train.final_eval_episodes=4" in \
                row.overrides and f"seed={row.seed}" in row.overrides
    with pytest.raises(SystemExit, match="already there"):
        pace.main(argv)  # never trains over an earlier check's runs


def test_the_steady_pace_is_the_slope_of_a_runs_clock_from_a_step_on(tmp_path: Path) -> None:
    from torch.utils.tensorboard import SummaryWriter

    pace = load_benchmark("pace_check")
    w = SummaryWriter(str(tmp_path))
    # a slow start (compile), then 4 ms per step from step 100 on
    for step, t in ((50, 10.0), (100, 12.0), (150, 12.2), (200, 12.4)):
        w.add_scalar("time/time_elapsed", t, step)
    w.close()
    assert pace.steady_pace(tmp_path, 100) == pytest.approx(4.0)
    assert pace.steady_pace(tmp_path, 60) == pytest.approx(4.0)  # from the first point after
    assert pace.steady_pace(tmp_path, 0) == pytest.approx(1e3 * 2.4 / 150)
    assert pace.steady_pace(tmp_path, 151) is None  # one point: no pace
