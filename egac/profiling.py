"""Timing helpers for benchmarks: per-call timers, steady-state windows, GEMM rates.

:class:`Timer` wraps a bound method (an env's ``step``, a learner's ``update``) and records
the start and duration of every call, so one training loop yields its own breakdown;
:func:`steady_state` turns the timers into steps per second and milliseconds per component
over the iterations after warm-up, split into chunks whose median resists bursts of load
from other processes on a shared machine. :func:`gemm_rate` measures the GEMM rate the
FLOP floor of :mod:`egac.flops` is divided by. :func:`run_isolated` runs one benchmark
configuration in a fresh interpreter and reads back its record.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from egac.flops import Gemm


def median_chunks(f: Callable[[], Any], calls: int, repeats: int) -> float:
    """Median seconds per call of ``f`` over ``repeats`` chunks of ``calls`` calls."""
    f()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        out.append((time.perf_counter() - t) / calls)
    return statistics.median(out)


def gemm_rate(batch: int, width: int = 256, repeats: int = 5) -> float:
    """GFLOP/s of a (batch, width) × (width, width) product on this thread."""
    import torch

    x, w = torch.randn(batch, width), torch.randn(width, width)
    s = median_chunks(lambda: torch.mm(x, w), 200, repeats)
    return 2 * batch * width * width / s / 1e9


def gemm_list_ms(gemms: Sequence[Gemm], repeats: int = 9) -> float:
    """Milliseconds to run ``gemms`` one after the other (fresh operands, made once)."""
    import torch

    ops = [(torch.randn(m, k), torch.randn(k, n)) for m, k, n in gemms]

    def run() -> None:
        for a, b in ops:
            torch.mm(a, b)

    return 1e3 * median_chunks(run, 10, repeats)


class Timer:
    """Wraps a bound method as an instance attribute; records (start, seconds) per call."""

    def __init__(self, obj: Any, name: str) -> None:
        self.calls: list[tuple[float, float]] = []
        self._f = getattr(obj, name)
        setattr(obj, name, self)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        out = self._f(*args, **kwargs)
        self.calls.append((t, time.perf_counter() - t))
        return out

    def within(self, t0: float, t1: float) -> list[float]:
        return [d for t, d in self.calls if t0 <= t < t1]

    def before(self, t0: float) -> list[float]:
        return [d for t, d in self.calls if t < t0]


def steady_state(timers: dict[str, Timer], step_timer: Timer, n: int, first_timed: int,
                 repeats: int) -> dict[str, Any]:
    """Steps/s and the breakdown over the iterations from ``first_timed`` on.

    ``step_timer``'s call starts delimit iterations; its last call only closes the window.
    """
    starts = [t for t, _ in step_timer.calls]
    timed = len(starts) - 1 - first_timed
    chunk = timed // repeats
    if chunk < 1:
        raise RuntimeError(f"only {timed} timed iterations for {repeats} chunks")
    bounds = [starts[first_timed + r * chunk] for r in range(repeats + 1)]
    chunk_s = [(b - a) / chunk for a, b in itertools.pairwise(bounds)]
    t0, t1 = bounds[0], bounds[-1]
    iters = chunk * repeats
    iter_s = statistics.median(chunk_s)
    out: dict[str, Any] = {
        "steps_per_s": n / iter_s,
        "steps_per_s_best": n / min(chunk_s),
        "steps_per_s_worst": n / max(chunk_s),
        "step_ms": 1e3 * iter_s / n,
        "timed_steps": iters * n,
    }
    # Component times per env step, scaled from the window's mean to its median chunk.
    scale = iter_s / ((t1 - t0) / iters)
    parts = 0.0
    one_off = 0.0
    for name, timer in timers.items():
        inside = timer.within(t0, t1)
        per_step = 1e3 * sum(inside) / iters / n * scale
        out[f"{name}_ms"] = per_step
        parts += per_step
        if inside:
            med = statistics.median(inside)
            one_off += sum(max(d - med, 0.0) for d in timer.before(t0))
    out["other_ms"] = max(out["step_ms"] - parts, 0.0)
    out["compile_s"] = one_off
    return out




# ------------------------------------------------------------------ isolated measurements
RECORD_TAG = "BENCH_RECORD "
"""Prefix of the line a worker process prints its record on (anything else is its log)."""


def run_isolated(script: str | Path, spec: dict[str, Any], timeout: float,
                 failed: dict[str, Any], env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run ``python <script> --worker <spec as JSON>`` in a fresh interpreter (so that
    peak memory, compiles and thread pools of one configuration do not leak into the next)
    and return the record it printed (:func:`print_record`); ``{**failed, "error": ...}``
    when it timed out or printed none."""
    cmd = [sys.executable, str(Path(script).resolve()), "--worker", json.dumps(spec)]
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {**failed, "error": f"timed out after {timeout:.0f} s"}
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RECORD_TAG):
            return json.loads(line[len(RECORD_TAG):])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
    return {**failed, "error": f"exit {proc.returncode}: " + " | ".join(tail)}


def print_record(record: dict[str, Any]) -> None:
    """A worker's answer to :func:`run_isolated`."""
    print(RECORD_TAG + json.dumps(record), flush=True)


def run_here(measure: Callable[[dict[str, Any]], dict[str, Any]], spec: dict[str, Any],
             failed: dict[str, Any]) -> dict[str, Any]:
    """``measure(spec)`` in this process; ``{**failed, "error": ...}`` if it raised, so
    that one failing configuration does not lose the others' records."""
    try:
        return measure(spec)
    except Exception as e:
        return {**failed, "error": f"{type(e).__name__}: {e}"}


def write_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    """Records as CSV: the union of their keys as columns, lists as JSON text."""
    fields: list[str] = []
    for r in records:
        fields += [k for k in r if k not in fields]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()}
                    for r in records)
