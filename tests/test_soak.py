"""The reliability soak modes of benchmarks/soak.py at a tiny size (issue 14)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_benchmark

soak = load_benchmark("soak")


def test_env_steps_counts_no_non_finite_value_and_writes_its_subsection(tmp_path: Path
                                                                       ) -> None:
    results, js = tmp_path / "RESULTS.md", tmp_path / "env.json"
    res = soak.main(["--results", str(results), "--json", str(js), "env-steps",
                     "--steps", "8192", "--num-envs", "256", "--device", "cpu"])
    assert res["non_finite"] == 0 and res["env_steps"] >= 8192
    assert {(c["actions"], c["base_sway"]) for c in res["cases"]} == {
        (a, s) for a in soak.ACTION_KINDS for s in (False, True)}
    text = results.read_text()
    assert text.count(soak.SECTION_TITLE) == 1 and "<!-- soak-env-steps:begin -->" in text
    assert json.loads(js.read_text())["non_finite"] == 0
    # A rerun replaces its subsection and keeps the title once.
    soak.main(["--results", str(results), "config-fuzz", "--examples", "5", "--cli-cases", "0"])
    soak.main(["--results", str(results), "env-steps", "--steps", "512", "--num-envs", "64",
               "--device", "cpu"])
    text = results.read_text()
    assert text.count(soak.SECTION_TITLE) == 1 and text.count("soak-env-steps:begin") == 1
    assert "soak-config-fuzz:begin" in text


def test_constant_and_alternating_actions_are_at_the_bound() -> None:
    import torch

    gen = torch.Generator().manual_seed(0)
    for kind in ("bang_bang", "alternating", "constant"):
        act = soak.make_actions(kind, 8, 0.05, torch.device("cpu"), gen)
        assert torch.equal(act(0).abs(), torch.full((8, 3), 0.05)), kind
    alt = soak.make_actions("alternating", 2, 0.05, torch.device("cpu"), gen)
    assert torch.equal(alt(1), -alt(0))


def test_the_fuzzer_knows_the_range_of_every_key() -> None:
    """A new key must get out-of-range values in OUT_OF_RANGE or be listed as rangeless."""
    keys = {k for leaves in soak.LEAVES.values() for k in leaves}
    assert keys <= set(soak.OUT_OF_RANGE) | soak.NO_RANGE, keys - set(soak.OUT_OF_RANGE)
    assert not soak.NO_RANGE & set(soak.OUT_OF_RANGE)


def test_config_fuzz_refuses_every_case_in_one_line_naming_the_key(tmp_path: Path) -> None:
    res = soak.main(["--no-results", "config-fuzz", "--examples", "120", "--cli-cases", "1"])
    assert res["failures"] == [] and res["ok"] == res["cases"] == 120
    assert set(res["by_kind"]) == {"non_finite", "out_of_range", "wrong_type"}
    assert res["cli_ok"] == 1, res["cli"]


@pytest.mark.parametrize(("key", "message", "verdict"), [
    ("algo.gamma", None, "accepted"),
    ("algo.gamma", "algo.gamma: bad\nmore", "several lines"),
    ("env.num_envs", "seed: bad", "names 'seed'"),
    ("algo.batch_size", "algo.buffer_size: must be >= batch_size", "ok"),
])
def test_the_fuzzer_flags_what_is_not_a_proper_refusal(key: str, message: str | None,
                                                       verdict: str) -> None:
    assert soak.judge(key, message) == verdict


def test_kill_resume_soak_ends_bit_identical(tmp_path: Path) -> None:
    record = soak.main(["--no-results", "--seed", "1", "--json", str(tmp_path / "soak.json"),
                        "kill-resume", "--kills", "2", "--steps", "400"])
    assert record["kills"] == 2 and len(record["kill_log"]) == 2
    assert record["identical"], record["differences"]
    assert (tmp_path / "soak.json").exists()


def test_a_kill_after_the_final_checkpoint_leaves_a_complete_run_to_compare(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The race a CI run hit: the kill landed in the run's shutdown, after its last
    # checkpoint; resuming that would only say "nothing left to train".
    def finishes_then_killed(args, rng, run_dir, log_path, startup_s, train_s):  # type: ignore[no-untyped-def]
        if not (run_dir / "checkpoints").is_dir():
            assert soak._spawn(soak._train_cmd(args, run_dir, resume=False), log_path).wait() == 0
        return {"kind": "random", "at_s": 0.0, "landed": "training loop",
                "resumed_from_step": None}

    monkeypatch.setattr(soak, "_kill_once", finishes_then_killed)
    record = soak.main(["--no-results", "--seed", "1", "kill-resume", "--kills", "2",
                        "--steps", "200"])
    assert record["kills"] == 2 and not record["final_resume"]
    assert record["identical"], record["differences"]


def test_the_soak_comparison_sees_a_changed_run(tmp_path: Path) -> None:
    """The identity check is not vacuous: one flipped episode row or weight is found."""
    settings = [*soak.KILL_RESUME_SETTINGS, "train.total_steps=200", "+algo=ddpg"]
    runs = {}
    for seed in (0, 1):
        runs[seed] = tmp_path / f"s{seed}"
        subprocess.run([sys.executable, "-m", "egac.train", *settings, f"seed={seed}",
                        f"hydra.run.dir={runs[seed]}"], check=True, capture_output=True)
    same = tmp_path / "same"
    shutil.copytree(runs[0], same)
    assert soak.compare_runs(runs[0], same) == []
    diffs = soak.compare_runs(runs[0], runs[1])
    assert "episodes.csv" in diffs and any("learner.actor" in d for d in diffs)


def test_checkpoint_damage_refuses_every_damaged_copy() -> None:
    res = soak.main(["--no-results", "--seed", "2", "checkpoint-damage", "--flips", "60",
                     "--cuts", "20"])
    assert res["detected"] == 80 and res["missed"] == [] and res["named"] == 80
    assert res["intact_loads"] and not res["failed"]
