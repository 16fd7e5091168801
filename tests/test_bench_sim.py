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
