"""Size and save time of a checkpoint, with and without the replay buffer.

A checkpoint holds the filled rows of the buffer by default (``train.save_buffer=true``),
so that ``resume=`` is exact; this measures what that costs. For each stored count ``N``
(``--rows``) a :class:`egac.trainer.Trainer` with the default config (``+algo=ddpg``
unless ``--algo``; capacity ``algo.buffer_size`` = 100 000 unless ``--capacity``) gets
``N`` random transitions, then :meth:`Trainer.save` — the very call the training loop
makes: the NaN check, ``torch.save``, fsync and the atomic rename — runs ``--repeats``
times with the buffer and as many times without it (``save_buffer=false``). Reported:
the file's size, the median and the slowest save, and the time to load it back
(:func:`egac.checkpoint.load_checkpoint`).

    python benchmarks/bench_checkpoint.py                     # N = 20 000 and 100 000
    python benchmarks/bench_checkpoint.py --rows 1000,20000 --json out.json

Save times include the fsync, so they depend on the disk and on what else writes to it:
compare rows of one run. Results are never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from egac import provenance
from egac.checkpoint import load_checkpoint
from egac.compose import compose_config
from egac.trainer import Trainer

DEFAULT_ROWS = (20_000, 100_000)


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", type=_ints, default=list(DEFAULT_ROWS),
                   help="stored transitions N, comma-separated (default: %(default)s)")
    p.add_argument("--capacity", type=int, default=None,
                   help="algo.buffer_size (default: the config's, 100 000)")
    p.add_argument("--algo", default="ddpg", help="the learner (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=5, help="saves timed per configuration")
    p.add_argument("--dir", type=Path, default=None,
                   help="where the checkpoints are written (default: a temporary directory)")
    p.add_argument("--json", type=Path, default=None, help="write the records here")
    return p.parse_args(argv)


def fill(trainer: Trainer, rows: int, chunk: int = 4096) -> None:
    """``rows`` random transitions into the trainer's buffer, as the loop would add them."""
    buf, g = trainer.buffer, torch.Generator().manual_seed(0)
    while buf.size < rows:
        n = min(chunk, rows - buf.size)
        obs = torch.randn(n, buf.obs_dim, generator=g)
        buf.add(obs, torch.rand(n, buf.act_dim, generator=g), torch.randn(n, generator=g),
                obs + 0.01, torch.rand(n, generator=g) < 0.01)


def measure(rows: int, save_buffer: bool, args: argparse.Namespace, root: Path
            ) -> dict[str, Any]:
    overrides = [f"+algo={args.algo}", "device=cpu", "threads=1",
                 f"train.save_buffer={str(save_buffer).lower()}"]
    if args.capacity is not None:
        overrides.append(f"algo.buffer_size={args.capacity}")
    cfg = compose_config(overrides)
    if rows > cfg.algo.buffer_size:
        raise SystemExit(f"--rows: {rows} exceeds algo.buffer_size {cfg.algo.buffer_size}")
    run = root / f"n{rows}-{'buffer' if save_buffer else 'nobuffer'}"
    trainer = Trainer(cfg, run)
    fill(trainer, rows)
    trainer.global_step = rows
    seconds = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        path = trainer.save()
        seconds.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    load_checkpoint(path)
    load_s = time.perf_counter() - t0
    trainer.logger.close()
    return {
        "algo": args.algo, "rows": rows, "capacity": cfg.algo.buffer_size,
        "save_buffer": save_buffer, "bytes": path.stat().st_size,
        "buffer_bytes_per_row": trainer.buffer.bytes_per_transition,
        "save_ms_median": 1e3 * statistics.median(seconds), "save_ms_max": 1e3 * max(seconds),
        "load_ms": 1e3 * load_s, "repeats": args.repeats,
    }


def table(records: list[dict[str, Any]]) -> str:
    lines = ["| N stored | capacity | buffer saved | size MB | save ms (median) | save ms (max) "
             "| load ms |", "|---:|---:|---|---:|---:|---:|---:|"]
    for r in records:
        lines.append(f"| {r['rows']:,} | {r['capacity']:,} | {'yes' if r['save_buffer'] else 'no'}"
                     f" | {r['bytes'] / 1e6:.2f} | {r['save_ms_median']:.1f} "
                     f"| {r['save_ms_max']:.1f} | {r['load_ms']:.1f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        records = [measure(rows, save_buffer, args, Path(tmp))
                   for rows in args.rows for save_buffer in (True, False)]
    info = {**provenance.machine_info(), "code": provenance.code_version()}
    for r in records:
        r.update(info)
    print(f"# {provenance.machine_summary()}; code {info['code']}")
    print(table(records))
    if args.json:
        args.json.write_text(json.dumps(records, indent=1) + "\n")
    return records


if __name__ == "__main__":
    main(sys.argv[1:])
