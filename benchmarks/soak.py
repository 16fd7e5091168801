"""Reliability soak tests, one subcommand per mode.

    python benchmarks/soak.py kill-resume                 # 20 kill -9 + resume= cycles
    python benchmarks/soak.py kill-resume --kills 40 --seed 3 --json soak.json

``kill-resume``: one short training run (small networks, ``algo.compile=false``, a
checkpoint every 100 steps, a buffer small enough to wrap) runs once uninterrupted, then
again under ``kill -9`` at moments drawn from a seeded RNG, each kill followed by the same
command with ``resume=<run dir>`` into the same run dir, until the last attempt runs to
the end. Saving is left at its defaults: the point is that exact resume needs no opt-in.
Two kinds of kill alternate at random: ``random`` (a uniform time into the process's
life: start-up, resume, updates or a checkpoint) and ``checkpoint`` (while a checkpoint's
temporary file exists, i.e. during its write). Where a kill landed is read off what the
process left: its temporary checkpoint file (during a checkpoint write), no "run dir" log
line yet (start-up: imports, config, loading the checkpoint), else the training loop. A
kill before the first checkpoint leaves nothing to resume: the run starts afresh in an
emptied directory. At the end every learner, env, buffer and RNG tensor of each
checkpoint both runs wrote must be ``torch.equal``, and ``episodes.csv`` identical except
``wall_time``.

Prints a table per mode; ``--json`` writes the records. Each mode is a ``run_<mode>``
function with an ``add_<mode>`` that declares its options; :data:`MODES` maps the
subcommand to them.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from egac import provenance
from egac.checkpoint import CHECKPOINT_DIR, latest_checkpoint, load_checkpoint

# ----------------------------------------------------------------------- kill-resume
KILL_RESUME_SETTINGS = (
    "device=cpu", "threads=1", "train.progress_bar=false", "train.log_interval=50",
    "train.checkpoint_interval=100", "env.num_envs=2", "env.max_episode_steps=40",
    "algo.actor_hidden=[32,32,32]", "algo.critic_state_hidden=[32]",
    "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]",
    "algo.batch_size=32", "algo.learning_starts=64", "algo.buffer_size=500",
    "algo.compile=false",
)
"""Fast and still exercising everything a resume restores: two envs, a buffer that wraps
(500 rows), updates from step 64, a checkpoint every 100 steps."""
_STEP_FILE = re.compile(r"step_\d+\.pt")
STARTED = "| algo="
"""In the "run dir ... | algo=..." log line: the trainer is built, the loop about to run."""


def add_kill_resume(p: argparse.ArgumentParser) -> None:
    p.add_argument("--kills", type=int, default=20, help="kill -9 count (default: %(default)s)")
    p.add_argument("--steps", type=int, default=3000, help="train.total_steps of the run")
    p.add_argument("--algo", default="ddpg", help="the learner (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seeds the kill times and the run")
    p.add_argument("--dir", type=Path, default=None,
                   help="keep the run dirs here (default: a temporary directory)")


def _train_cmd(args: argparse.Namespace, run_dir: Path, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "egac.train", f"+algo={args.algo}", f"seed={args.seed}",
           f"train.total_steps={args.steps}", *KILL_RESUME_SETTINGS, f"hydra.run.dir={run_dir}"]
    return [*cmd, f"resume={run_dir}"] if resume else cmd


def _spawn(cmd: list[str], log_path: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    with log_path.open("wb") as log:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, env=env)


def _checkpoint_files(run_dir: Path) -> set[str]:
    d = run_dir / CHECKPOINT_DIR
    return {e.name for e in os.scandir(d)} if d.is_dir() else set()


def _temp_checkpoints(run_dir: Path, before: set[str]) -> list[str]:
    """Files in ``checkpoints/`` that are not checkpoints and were not there ``before``: a
    checkpoint being written (whatever the writer names its temporary file)."""
    return sorted(n for n in _checkpoint_files(run_dir) - before
                  if not _STEP_FILE.fullmatch(n))


def _reference(args: argparse.Namespace, root: Path) -> tuple[Path, float, float]:
    """The uninterrupted run: its dir, its start-up seconds and its training seconds."""
    run_dir, log_path = root / "reference", root / "reference.log"
    t0 = time.perf_counter()
    proc = _spawn(_train_cmd(args, run_dir, resume=False), log_path)
    started = None
    while proc.poll() is None:
        if started is None and STARTED in log_path.read_text(errors="replace"):
            started = time.perf_counter() - t0
        time.sleep(0.01)
    total = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"reference run failed ({proc.returncode}):\n{log_path.read_text()}")
    started = started if started is not None else total
    return run_dir, started, total - started


def _kill_once(args: argparse.Namespace, rng: random.Random, run_dir: Path, log_path: Path,
               startup_s: float, train_s: float) -> dict[str, Any] | None:
    """Start (or resume) the run and kill it; None when it ended before the kill."""
    last = latest_checkpoint(run_dir) if (run_dir / CHECKPOINT_DIR).is_dir() else None
    if last is None and run_dir.exists():
        shutil.rmtree(run_dir)  # killed before its first checkpoint: nothing to resume
    resumed_from = int(last.stem.split("_")[1]) if last is not None else 0
    remaining = train_s * (1 - resumed_from / args.steps)
    kind = rng.choice(("random", "random", "checkpoint"))
    # Each window is a slice of the run, so the kills spread over it and all of them land
    # before the run could end on its own.
    window = startup_s + min(0.8 * remaining, 2.5 * train_s / args.kills)
    delay = rng.uniform(0.0, window)
    skip = rng.randint(0, 2)  # checkpoint kind: let this many checkpoints complete first
    before = _checkpoint_files(run_dir)
    t0 = time.perf_counter()
    proc = _spawn(_train_cmd(args, run_dir, resume=last is not None), log_path)
    if kind == "random":
        while proc.poll() is None and time.perf_counter() - t0 < delay:
            time.sleep(0.002)
    else:
        seen: set[str] = set()
        while proc.poll() is None and time.perf_counter() - t0 < startup_s + remaining:
            names = _temp_checkpoints(run_dir, before)
            if names and names[0] not in seen:
                seen.add(names[0])
                if len(seen) > skip:
                    time.sleep(rng.uniform(0.0, 0.002))
                    break
            time.sleep(0.0002)
    if proc.poll() is not None:
        return None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    at = time.perf_counter() - t0
    if _temp_checkpoints(run_dir, before):
        landed = "checkpoint write"
    elif STARTED not in log_path.read_text(errors="replace"):
        landed = "start-up"
    else:
        landed = "training loop"
    return {"kind": kind, "at_s": round(at, 3), "landed": landed,
            "resumed_from_step": resumed_from if last is not None else None}


def _tensors(tree: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    if isinstance(tree, torch.Tensor):
        return {prefix: tree}
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items()
                for k, v in _tensors(sub, f"{prefix}.{key}").items()}
    if isinstance(tree, list | tuple):
        return {k: v for i, sub in enumerate(tree)
                for k, v in _tensors(sub, f"{prefix}.{i}").items()}
    return {}


def compare_runs(a: Path, b: Path) -> list[str]:
    """What differs between two run dirs: tensors of each checkpoint both wrote (all but
    the logger's wall clock) and the episode rows without ``wall_time``; [] if none."""
    diffs = []
    names = sorted({p.name for p in (a / CHECKPOINT_DIR).glob("step_*.pt")}
                   & {p.name for p in (b / CHECKPOINT_DIR).glob("step_*.pt")})
    final = latest_checkpoint(a)
    if final is None or final.name not in names:
        diffs.append(f"final checkpoint {final and final.name} missing from {b}")
    for name in names:
        sa, sb = (load_checkpoint(d / CHECKPOINT_DIR / name)["state"] for d in (a, b))
        ta = _tensors({k: v for k, v in sa.items() if k != "logger"})
        tb = _tensors({k: v for k, v in sb.items() if k != "logger"})
        if ta.keys() != tb.keys():
            diffs.append(f"{name}: tensors {sorted(ta.keys() ^ tb.keys())}")
        diffs += [f"{name}: {k}" for k in ta if k in tb and not torch.equal(ta[k], tb[k])]
        if sa["logger"]["window"] != sb["logger"]["window"]:
            diffs.append(f"{name}: logger window")

    def rows(d: Path) -> list[list[str]]:
        with (d / "episodes.csv").open(newline="") as f:
            return [r[:-1] for r in csv.reader(f)]  # wall_time is the last column

    if rows(a) != rows(b):
        diffs.append("episodes.csv")
    return diffs


def run_kill_resume(args: argparse.Namespace) -> dict[str, Any]:
    rng = random.Random(args.seed)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="soak-kill-resume-") as tmp:
        root = Path(tmp)
        reference, startup_s, train_s = _reference(args, root)
        run_dir = root / "killed"
        kills: list[dict[str, Any]] = []
        attempts = 0
        while len(kills) < args.kills:
            attempts += 1
            kill = _kill_once(args, rng, run_dir, root / f"attempt_{attempts}.log", startup_s,
                              train_s)
            if kill is None:
                break  # the run ended first (the machine was faster than the reference)
            kills.append({"kill": len(kills) + 1, **kill})
        last_log = root / "final.log"
        proc = _spawn(_train_cmd(args, run_dir, resume=latest_checkpoint(run_dir) is not None),
                      last_log)
        proc.wait()
        if proc.returncode != 0:
            raise SystemExit(f"final resume failed ({proc.returncode}):\n{last_log.read_text()}")
        diffs = compare_runs(reference, run_dir)
        if args.dir is not None:
            shutil.copytree(root, args.dir / "soak-kill-resume-kept", dirs_exist_ok=True)
    landed = {k: sum(x["landed"] == k for x in kills)
              for k in ("start-up", "training loop", "checkpoint write")}
    return {
        "mode": "kill-resume", "algo": args.algo, "steps": args.steps, "seed": args.seed,
        "kills": len(kills), "kills_asked": args.kills, "landed": landed,
        "identical": not diffs, "differences": diffs[:20],
        "reference_startup_s": round(startup_s, 2), "reference_train_s": round(train_s, 2),
        "wall_s": round(time.perf_counter() - t_start, 1), "kill_log": kills,
    }


def print_kill_resume(record: dict[str, Any]) -> None:
    print("| kill | kind | at s | landed | resumed from step |")
    print("|---:|---|---:|---|---:|")
    for k in record["kill_log"]:
        step = "fresh" if k["resumed_from_step"] is None else k["resumed_from_step"]
        print(f"| {k['kill']} | {k['kind']} | {k['at_s']:.2f} | {k['landed']} | {step} |")
    landed = ", ".join(f"{n} {k}" for k, n in record["landed"].items())
    print(f"\n{record['kills']} kills ({landed}); bit-identical to the uninterrupted run: "
          f"{'yes' if record['identical'] else 'NO: ' + '; '.join(record['differences'])}; "
          f"{record['wall_s']} s")


# ------------------------------------------------------------------------------ modes
MODES: dict[str, tuple[Callable[[argparse.ArgumentParser], None],
                       Callable[[argparse.Namespace], dict[str, Any]],
                       Callable[[dict[str, Any]], None]]] = {
    "kill-resume": (add_kill_resume, run_kill_resume, print_kill_resume),
}
"""Subcommand → (declare its options, run it and return its record, print its table)."""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    for name, (add, _, _) in MODES.items():
        mode = sub.add_parser(name)
        add(mode)
        mode.add_argument("--json", type=Path, default=None, help="write the record here")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    _, run, show = MODES[args.mode]
    record = {**run(args), **provenance.machine_info(), "code": provenance.code_version()}
    print(f"# {args.mode}: {provenance.machine_summary()}; code {record['code']}")
    show(record)
    if args.json:
        args.json.write_text(json.dumps(record, indent=1) + "\n")
    return record


if __name__ == "__main__":
    sys.exit(0 if main(sys.argv[1:]).get("identical", True) else 1)
