"""The training benchmark runs end to end and writes complete records (behaviour only:
timings are never asserted). The runs here are egac's with tiny networks and an eager env;
the SB3 rows are checked for the case where Stable-Baselines3 is not installed."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import load_benchmark

TINY = ["--steps", "12", "--warmup", "2", "--repeats", "2", "--batch-size", "16",
        "--learning-starts", "16", "--no-env-compile",
        "--set", "algo.actor_hidden=[16,16]", "--set", "algo.critic_state_hidden=[16]",
        "--set", "algo.critic_action_hidden=[16]", "--set", "algo.critic_joint_hidden=[16]",
        "--set", "algo.buffer_size=500", "--set", "env.max_episode_steps=10",
        "--set", "env.substeps=2", "--updates", "eager"]
FIELDS = {"library", "algo", "variant", "num_envs", "utd", "steps_per_s", "steps_per_s_best",
          "steps_per_s_worst", "env_ms", "act_ms", "buffer_ms", "update_ms", "other_ms",
          "update_call_ms", "update_mflop", "gemm_gflops", "floor_ms", "x_floor", "gemm_ms",
          "act1_us", "compile_s", "actor", "critic", "dropout", "batch_size", "env_compile",
          "cpu_model", "cores", "threads", "loadavg", "torch", "date", "git", "kind", "update",
          "act1_explore_us"}


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("bench_train")


def test_egac_run_writes_json_and_csv_records_with_every_field(bench, tmp_path, capsys):
    out_json, out_csv = tmp_path / "bench.json", tmp_path / "bench.csv"
    # In this process (the fresh-interpreter default is exercised below).
    returned = bench.main(["--libraries", "egac", "--algos", "ddpg,sac,egac",
                           "--variants", "paper,sb3net", "--num-envs", "1,2", "--utd", "0.5",
                           "--no-isolate", *TINY, "--json", str(out_json),
                           "--csv", str(out_csv)])
    records = json.loads(out_json.read_text())
    assert records == returned
    assert [r.get("error") for r in records] == [None] * len(records)
    assert {(r["algo"], r["variant"], r["num_envs"]) for r in records} == {
        (a, v, n) for a in ("ddpg", "sac", "egac") for v in ("paper", "sb3net") for n in (1, 2)}
    for r in records:
        assert set(r) >= FIELDS
        assert (r["library"], r["kind"], r["utd"], r["isolated"]) == (
            "egac", "throughput", 0.5, False)
        assert r["steps_per_s"] > 0 and r["update_call_ms"] > 0 and r["floor_ms"] > 0
        assert r["timed_steps"] >= 12 and r["act1_us"] > 0 and r["env_compile"] is False
    by = {(r["algo"], r["variant"], r["num_envs"]): r for r in records}
    # SB3's shapes: a flat critic with the actor's widths (twin for SAC), no dropout.
    assert by[("ddpg", "sb3net", 1)]["critic"] == "12-16-16-1"
    assert by[("sac", "sb3net", 1)]["critic"] == "2x[12-16-16-1]"
    assert by[("ddpg", "paper", 1)]["critic"] == "s:9-16|a:3-16|j:32-16-1"
    assert by[("ddpg", "paper", 1)]["dropout"] == 0.5 and by[("ddpg", "sb3net", 1)]["dropout"] == 0
    assert by[("ddpg", "sb3net", 1)]["update_mflop"] < by[("ddpg", "paper", 1)]["update_mflop"]
    with out_csv.open() as f:
        rows = list(csv.DictReader(f))
    assert [(row["algo"], int(row["num_envs"])) for row in rows] == [
        (r["algo"], r["num_envs"]) for r in records]
    assert "steps/s" in capsys.readouterr().out


def test_compiled_and_eager_updates_are_measured_side_by_side(bench, tmp_path):
    records = bench.main(["--libraries", "egac", "--algos", "ddpg", "--variants", "sb3net",
                          "--no-isolate", *TINY, "--updates", "compiled,eager",
                          "--json", str(tmp_path / "u.json")])
    by = {r["update"]: r for r in records}
    assert set(by) == {"compiled", "eager"} and all("error" not in r for r in records)
    assert by["compiled"]["update_compile_s"] > 0  # the compiled graph ran, no fallback
    assert by["eager"]["update_compile_s"] is None
    assert "compiled" in bench.format_table(records)


def test_without_stable_baselines3_sb3_rows_are_absent_and_egac_still_runs(
        bench, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "sb3_available", lambda: False)
    records = bench.main(["--libraries", "egac,sb3", "--algos", "ddpg",
                          "--variants", "paper", "--rounds", "2", *TINY,
                          "--json", str(tmp_path / "b.json")])
    egac = [r for r in records if r["library"] == "egac"]
    sb3 = [r for r in records if r["library"] == "sb3"]
    (r,) = egac  # two fresh interpreters; the record is the median of its two rounds
    assert r["isolated"] is True and r["threads"] == 1 and "error" not in r
    assert r["rounds"] == 2 and r["steps_per_s"] in r["steps_per_s_rounds"]
    assert [(r["algo"], r["steps_per_s"]) for r in sb3] == [("ddpg", None)]
    assert "stable-baselines3" in sb3[0]["absent"] and "error" not in sb3[0]
    assert "absent" in capsys.readouterr().out


def test_time_to_threshold_records_wall_time_and_steps(bench, tmp_path):
    # A zero threshold is reached at the first log with enough episodes.
    records = bench.main(["--libraries", "egac", "--algos", "ddpg", "--variants", "paper",
                          "--threshold-pairs", "2:0.5", "--success-rate", "0",
                          "--min-episodes", "1", "--max-steps", "200", "--no-isolate", *TINY,
                          "--threshold-learning-starts", "16", "--set", "train.log_interval=20",
                          "--json", str(tmp_path / "t.json")])
    (thr,) = [r for r in records if r["kind"] == "threshold"]
    assert (thr["num_envs"], thr["utd"], thr["reached"]) == (2, 0.5, True)
    assert 0 < thr["threshold_steps"] <= 200 and thr["threshold_wall_s"] > 0
    assert thr["steps_per_s"] > 0 and thr["episodes"] >= 1
    assert thr["learning_starts"] == 16  # its own warm-up, not the throughput rows'


def test_threshold_runs_default_to_egacs_own_warm_up(bench):
    args = bench.parse_args(["--threshold-pairs", "1:1", "--threshold-algos", "egac"])
    (spec,) = [s for s in bench.make_specs(args) if s["kind"] == "threshold"]
    assert spec["learning_starts"] is None and spec["variant"] == "nodrop"
    cfg = bench.compose_config(spec, 5000)
    assert cfg.algo.learning_starts == 1000 and cfg.algo.dropout == 0 and cfg.algo.compile


def test_update_gemms_count_the_ddpg_update_of_sb3_shapes(bench):
    # Flat critic 12-256-256-256-1 and actor 9-256-256-256-3, batch 100: the forward and
    # backward products worked out by hand (see the module docstring).
    critic = bench.critic_layers(9, 3, [], [], [256, 256, 256])
    flops = bench.gemm_flops(bench.update_gemms("ddpg", 9, 3, [256, 256, 256], critic, 100))
    actor_mac = 9 * 256 + 2 * 256 * 256 + 256 * 3
    critic_mac = 12 * 256 + 2 * 256 * 256 + 256
    target = actor_mac + critic_mac
    q_loss = critic_mac + critic_mac + (critic_mac - 12 * 256)
    pi_loss = actor_mac + critic_mac + critic_mac + actor_mac + (actor_mac - 9 * 256)
    assert flops == 2 * 100 * (target + q_loss + pi_loss)


def test_td3_updates_count_twin_critics_and_the_actor_step_once(bench):
    critic = bench.critic_layers(9, 3, [], [], [256, 256, 256])
    args = (9, 3, [256, 256, 256], critic, 100)
    actor_mac = 9 * 256 + 2 * 256 * 256 + 256 * 3
    critic_mac = 12 * 256 + 2 * 256 * 256 + 256
    q_loss = critic_mac + critic_mac + (critic_mac - 12 * 256)
    td3_part = bench.gemm_flops(bench.update_gemms("td3", *args, actor_step=False))
    assert td3_part == 2 * 100 * (actor_mac + 2 * critic_mac + 2 * q_loss)  # twin critics
    ddpg = bench.gemm_flops(bench.update_gemms("ddpg", *args))
    ddpg_part = bench.gemm_flops(bench.update_gemms("ddpg", *args, actor_step=False))
    td3 = bench.gemm_flops(bench.update_gemms("td3", *args))
    assert td3 - td3_part == ddpg - ddpg_part  # the actor loss scores with one critic
    # Per update over a cycle of policy_delay = 2: the mean of the two kinds of update.
    ms, flops, _ = bench.per_update("td3", 2, [0.001, 0.003], *args)
    assert ms == 2.0 and flops == (td3 + td3_part) / 2


def test_unknown_library_and_bad_pairs_are_refused(bench):
    with pytest.raises(SystemExit):
        bench.main(["--libraries", "egac,rllib"])
    with pytest.raises(SystemExit):
        bench.main(["--threshold-pairs", "4"])
