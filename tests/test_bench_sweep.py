"""bench_sweep's launcher specs and the sweep commands they make (behaviour only: the
sweeps themselves run in benchmarks/, their times are never asserted)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import load_benchmark


def test_a_launcher_spec_names_its_launcher_precision_and_directory() -> None:
    bench = load_benchmark("bench_sweep")
    assert bench.parse_launcher("local") == ("local", "fp32", "local")
    assert bench.parse_launcher("population") == ("population", "fp32", "population")
    assert bench.parse_launcher("population:bf16") == ("population", "bf16", "population_bf16")
    for bad in ("slurm", "population:fp16", "ray_local:bf16"):
        with pytest.raises(SystemExit, match="--launchers"):
            bench.parse_launcher(bad)


def test_the_population_command_shares_the_cores_among_its_processes() -> None:
    bench = load_benchmark("bench_sweep")
    cmd = bench.sweep_command("population", 16, 20_000, Path("out"), ["algo.precision=bf16"],
                              processes=2)
    assert "hydra/launcher=population" in cmd and "hydra.launcher.processes=2" in cmd
    assert "algo.precision=bf16" in cmd and "seed=range(16)" in cmd
    threads = next(c for c in cmd if c.startswith("hydra.launcher.threads="))
    assert int(threads.split("=")[1]) == max(1, bench.cores() // 2)
    local = bench.sweep_command("local", 16, 20_000, Path("out"), [])
    assert "hydra/launcher=local" in local
    assert f"hydra.launcher.n_jobs={min(bench.cores(), 16)}" in local


def test_compare_sweeps_finds_where_two_runs_part() -> None:
    import pandas as pd

    cmp = load_benchmark("compare_sweeps")
    a = pd.DataFrame({"env": [0, 1, 0, 1], "step": [40, 40, 80, 80],
                      "return": [-5.0, -6.0, -2.0, -1.5]})
    assert cmp.first_difference(a, a.sample(frac=1, random_state=0)) is None  # order-free
    b = a.copy()
    b.loc[3, "return"] = -1.25  # the last episode's return differs in its last bits
    assert cmp.first_difference(a, b) == 80
    assert cmp.first_difference(a, a.iloc[:2]) == 80  # one run stops early: parts there


def test_an_interrupted_measurement_keeps_the_finished_sweeps_wall_times(tmp_path) -> None:
    import json

    bench = load_benchmark("bench_sweep")
    record = tmp_path / "sweep.json"
    record.write_text(json.dumps({"wall_s": {"local": 3600.5, "population_bf16": 1200},
                                  "partial": True, "command": "python bench_sweep.py",
                                  "date": "2026-12-20 19:17 UTC", "commit": "9461c44",
                                  "machine": "x86_64"}))
    timing = bench.earlier_timing(record)
    assert timing["wall_s"] == {"local": 3600.5, "population_bf16": 1200.0}
    assert timing["timed"] == {"command": "python bench_sweep.py",
                               "date": "2026-12-20 19:17 UTC", "commit": "9461c44",
                               "machine": "x86_64"}
    # an --analyse-only record written back keeps crediting the run that timed the sweeps
    record.write_text(json.dumps({"wall_s": {"local": 1.0}, "command": "analyse",
                                  "timed": timing["timed"]}))
    assert bench.earlier_timing(record)["timed"]["commit"] == "9461c44"
    record.write_text("{not json")
    with pytest.raises(SystemExit, match="cannot read the earlier wall times"):
        bench.earlier_timing(record)
