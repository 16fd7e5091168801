"""The population benchmark runs end to end and writes complete records (behaviour only:
timings are never asserted). Tiny networks, two members, a short loop."""

from __future__ import annotations

import math

from conftest import load_benchmark

TINY = ["algo.actor_hidden=[16,16]", "algo.critic_state_hidden=[16]",
        "algo.critic_action_hidden=[16]", "algo.critic_joint_hidden=[16]",
        "algo.batch_size=16", "algo.learning_starts=32", "algo.buffer_size=500"]


def _spec(algo: str) -> dict:
    """Two members of ``algo``, uncompiled, a short loop."""
    return {"algo": algo, "K": 2, "impl": "bmm", "precision": "fp32", "compile": False,
            "threads": 1, "device": "cpu", "updates": 2, "loop_warmup": 5, "loop_steps": 10,
            "overrides": TINY}


def test_a_population_record_has_its_update_its_floor_and_its_loop() -> None:
    bench = load_benchmark("bench_population")
    rec = bench.measure(_spec("egac"))
    for key in ("update_ms_per_member", "floor_ms_per_member", "x_floor", "product_floor_ms",
                "optimiser_floor_ms", "bmm_gflops", "bandwidth_gbps", "member_steps_per_s",
                "loop_act_ms", "loop_update_ms", "bmm_cold_gflops", "cold_floor_ms_per_member",
                "x_cold_floor"):
        assert math.isfinite(rec[key]) and rec[key] > 0, key
    assert rec["floor_ms_per_member"] == rec["product_floor_ms"] + rec["optimiser_floor_ms"]
    # The cold floor: the same products at the cold rate, the same optimiser bytes.
    cold_products = rec["product_floor_ms"] * rec["bmm_gflops"] / rec["bmm_cold_gflops"]
    assert math.isclose(rec["cold_floor_ms_per_member"],
                        cold_products + rec["optimiser_floor_ms"], rel_tol=1e-9)
    # 16-16 actor, 16 | 16 -> 16 critic: the parameters the floor's optimiser bytes count.
    actor = 9 * 16 + 16 + 16 * 16 + 16 + 16 * 3 + 3
    critic = (9 * 16 + 16) + (3 * 16 + 16) + (32 * 16 + 16) + (16 * 1 + 1)
    assert rec["params_per_member"] == actor + critic
    assert bench.table([rec]).count("\n") == 2


def test_a_sac_population_record_counts_its_twin_critics_and_temperature() -> None:
    bench = load_benchmark("bench_population")
    rec = bench.measure(_spec("sac"))
    assert math.isfinite(rec["x_floor"]) and rec["member_steps_per_s"] > 0
    # Mean and log-std heads, two critics, log α.
    actor = 9 * 16 + 16 + 16 * 16 + 16 + 2 * (16 * 3 + 3)
    critic = (9 * 16 + 16) + (3 * 16 + 16) + (32 * 16 + 16) + (16 * 1 + 1)
    assert rec["params_per_member"] == actor + 2 * critic + 1


def test_populations_side_by_side_sum_their_member_steps_and_average_the_rest() -> None:
    bench = load_benchmark("bench_population")
    a = {"algo": "egac", "K": 8, "member_steps_per_s": 100.0, "update_ms_per_member": 6.0,
         "processes": 1}
    b = {**a, "member_steps_per_s": 80.0, "update_ms_per_member": 7.0}
    row = bench.side_by_side([a, b])
    assert row["processes"] == 2 and row["K"] == 8
    assert row["member_steps_per_s"] == 180.0 and row["member_steps_per_s_each"] == [100.0, 80.0]
    assert row["update_ms_per_member"] == 6.5
    assert "error" in bench.side_by_side([a, {**b, "error": "timed out after 9 s"}])
    assert bench.side_by_side([a]) == {**a, "member_steps_per_s_each": [100.0]}


def test_a_td3_floor_counts_the_actor_step_on_every_policy_delay_th_update() -> None:
    from egac.flops import critic_layers, gemm_flops, update_gemms

    bench = load_benchmark("bench_population")
    rec = bench.measure(_spec("td3"))
    assert rec["policy_delay"] == 2 and math.isfinite(rec["x_floor"])
    critic = critic_layers(9, 3, [16], [16], [16])
    with_actor, without = (gemm_flops(update_gemms("td3", 9, 3, [16, 16], critic, 16, s))
                           for s in (True, False))
    assert with_actor > without
    assert math.isclose(rec["update_gflop"] * 1e9, (with_actor + without) / 2, rel_tol=1e-12)
