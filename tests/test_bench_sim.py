"""The simulator benchmark runs end to end and writes complete records (behaviour only:
timings are never asserted)."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import load_benchmark

FIELDS = {"backend", "num_envs", "mode", "device", "steps_per_s", "step_ms", "compile_s",
          "peak_mem_mb", "peak_mem_kind", "state_mb", "substeps", "torch", "cpu_model",
          "threads", "date", "check_finite", "steps_per_s_best", "repeats"}


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("bench_sim")


def test_tiny_run_writes_json_and_csv_records_with_every_field(bench, tmp_path, capsys):
    out_json, out_csv = tmp_path / "bench.json", tmp_path / "bench.csv"
    returned = bench.main(["--num-envs", "1,8", "--steps", "3", "--modes", "eager",
                           "--devices", "cpu", "--json", str(out_json), "--csv", str(out_csv)])
    records = json.loads(out_json.read_text())
    assert records == returned
    assert [r.get("error") for r in records] == [None] * len(records)
    # Native batched env at both sizes, the SyncVectorEnv of single envs beside it, and the
    # gymnasium single env a user makes with gymnasium.make.
    assert {(r["backend"], r["num_envs"]) for r in records} == {
        ("native", 1), ("native", 8), ("gym_sync", 1), ("gym_sync", 8), ("gym_env", 1)}
    # The single env both ways: the scalar step a user gets, the batched env it replaces.
    assert sorted(r["gym_backend"] for r in records if r["backend"] == "gym_env") == [
        "batched", "scalar"]
    for r in records:
        assert set(r) >= FIELDS
        assert (r["mode"], r["device"], r["substeps"]) == ("eager", "cpu", 10)
        assert r["steps_per_s"] > 0 and r["compile_s"] is None
        assert r["peak_mem_kind"] == "cpu_max_rss_rise" and r["state_mb"] > 0
        assert r["check_finite"] is False and r["isolated"] is True
    with out_csv.open() as f:
        rows = list(csv.DictReader(f))
    assert [int(row["num_envs"]) for row in rows] == [r["num_envs"] for r in records]
    table = capsys.readouterr().out
    assert "steps/s" in table and "native eager / gym_sync" in table
    assert "gymnasium.make('egac/ARA-v0', backend='scalar') on cpu:" in table


def test_unknown_mode_is_refused(bench):
    with pytest.raises(SystemExit):
        bench.main(["--modes", "eager,jit"])


def test_the_eager_a_b_times_both_sides_of_each_part_and_restores_the_defaults(tmp_path,
                                                                             monkeypatch):
    from egac.algos import base, functional, sac, td3
    from egac.sim import dynamics

    ab = load_benchmark("ab_eager")
    limits: list[int] = []
    real_on_numpy, real_grads = dynamics._on_numpy, base.grads_and_value

    def spy(*xs):
        limits.append(dynamics.NUMPY_MAX_ENVS)
        return real_on_numpy(*xs)

    monkeypatch.setattr(dynamics, "_on_numpy", spy)
    def current() -> tuple:
        return (dynamics.NUMPY_MAX_ENVS, base.grads_and_value, sac.grads_and_value, sac.vjp_of,
                base.functional_call, sac.functional_call, td3.functional_call,
                functional._foreach_applies)

    defaults = current()
    calls: list[str] = []
    monkeypatch.setattr(ab, "_torch_func_grads",
                        lambda *a, **k: calls.append("torch.func") or real_grads(*a, **k))
    real_call = ab._torch_func_call
    monkeypatch.setattr(ab, "_torch_func_call",
                        lambda *a, **k: calls.append("functional_call") or real_call(*a, **k))
    steps: list[str] = []
    for cls in (ab.SingleARAEnv, ab.ARAEnv):
        real_step = cls.step
        monkeypatch.setattr(cls, "step", lambda self, a, real_step=real_step:
                            steps.append(type(self).__name__) or real_step(self, a))
    out = tmp_path / "eager.json"
    records = ab.main(["--num-envs", "1,3", "--algos", "ddpg,sac", "--widths", "8",
                       "--rounds", "2", "--updates", "1", "--step-budget", "10",
                       "--substeps", "2", "--json", str(out)])
    assert defaults == current()
    assert {10**9, 0} <= set(limits)  # both physics paths ran
    # The old gradients and the old network calls ran on their torch.func sides.
    assert {"torch.func", "functional_call"} <= set(calls)
    assert {"SingleARAEnv", "ARAEnv"} <= set(steps)  # both one-env simulators stepped
    assert [(r["part"], r.get("num_envs"), r.get("algo")) for r in records] == [
        ("physics", 1, None), ("physics", 3, None), ("update", None, "ddpg"),
        ("update", None, "sac"), ("single", 1, None), ("call", None, "ddpg"),
        ("call", None, "sac")]
    for r in records:
        assert len(r["new_ms_all"]) == len(r["old_ms_all"]) == 2
        assert r["new_ms"] > 0 and r["old_ms"] > 0
        assert r["speedup"] == pytest.approx(r["old_ms"] / r["new_ms"])
    assert all(r["on_numpy_by_default"] for r in records[:2])
    with pytest.raises(SystemExit):
        ab.main(["--parts", "physics,nonsense"])
    saved = json.loads(out.read_text())
    assert saved["records"] == records and saved["numpy_max_envs"] == dynamics.NUMPY_MAX_ENVS
    assert saved["command"].startswith("python benchmarks/ab_eager.py --num-envs 1,3")
