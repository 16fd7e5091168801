"""Same seeds, two versions of the code: does a change leave learning as it was?

The guide's rule: a change that should not change learning must show the same numbers as
before, and where it changes rounding (a compiled graph fused differently, products in
another order) the runs part after a few episodes, so the proof is statistical. This
script trains the same runs twice, once with the code of ``--before`` (a git commit,
checked out into a temporary ``git worktree``) and once with ``--after`` (the working
tree, uncommitted changes included, unless a commit is named), the two side by side, one
process per core (``--one-at-a-time`` for one after the other), and reports:

- through ``benchmarks/compare_sweeps.py``: per seed, whether the two runs' episodes are
  the same bit for bit and, if not, the step at which they part, and how their final
  learner states differ; the steps until a group of 4 episodes first averages a return
  ≥ ``--threshold`` (RESULTS.md's "learned") and the mean return of the final 10% of the
  budget, after / before as a ratio of IQMs over the seeds with a 95% stratified-bootstrap
  interval (``egac.analysis.ratio``), which should contain 1; and each side's IQMs;
- each side's wall time, and its time in training alone (imports and set-up excluded).

Every run trains with ``--overrides`` on top of ``+algo=<algo>``, ``seed=<s>`` and
``train.total_steps=<steps>``; ``--launcher population`` trains the seeds as one population
(``egac.population.trainer.train_population``, the population launcher's computation),
``--launcher solo`` one ``egac.train.run`` after another. Prints a table; ``--json`` writes
it (paths relative to the repository). ``--analyse-only`` analyses an ``--out`` again without
training (another ``--threshold``, say).

    python benchmarks/ab_commits.py --before 8034218 --algo td3 --seeds 10 --steps 5000 \
        --overrides "algo.precision=bf16 env.compile=true" --out runs/ab_td3_bf16 \
        [--after HEAD] [--launcher population|solo] [--json benchmarks/results_ab.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SIDES = ("before", "after")
TRAINED = "ab_commits.json"
"""What a training invocation records in ``--out`` (commits, command, wall times):
``--analyse-only`` reads it."""


def git(repo: Path, *args: str) -> str:
    out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"git {' '.join(args)}: {out.stderr.strip() or 'failed'}")
    return out.stdout.strip()


def checkout(repo: Path, ref: str, where: Path) -> str:
    """``ref``'s code (of the git repository ``repo``) in a detached ``git worktree`` at
    ``where``; returns its short hash.

    The package's configs live at the top level (``conf/``) and reach Python as
    ``egac.conf`` through the install's package-dir mapping; a checkout put first on
    ``sys.path`` finds them through an ``egac/conf -> ../conf`` link instead.
    """
    try:
        sha = git(repo, "rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}")
    except SystemExit:
        raise SystemExit(f"{ref!r}: not a commit of {repo}") from None
    if where.exists():
        raise SystemExit(f"{where}: exists; remove it (git worktree remove --force {where})")
    git(repo, "worktree", "add", "--detach", "--quiet", str(where), sha)
    link = where / "egac" / "conf"
    if not link.exists():
        link.symlink_to(Path("..") / "conf")
    return git(repo, "rev-parse", "--short", sha)


def use_code(code: Path) -> None:
    """Import ``egac`` from ``code`` in this interpreter instead of the installed package:
    the editable install's finder would otherwise win over ``sys.path``."""
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
    sys.path.insert(0, str(code))
    for name in [m for m in sys.modules if m == "egac" or m.startswith("egac.")]:
        del sys.modules[name]


def overrides_for(args: argparse.Namespace, seed: int) -> list[str]:
    return [f"+algo={args.algo}", f"seed={seed}", f"train.total_steps={args.steps}",
            "train.progress_bar=false", "threads=1", *args.overrides]


def child(args: argparse.Namespace) -> None:
    """One side's runs, in this interpreter, into ``--out/<side>/seed=<s>``."""
    if args.code:
        use_code(Path(args.code))
    import egac

    print(f"[{args.child}] egac from {Path(egac.__file__).parent}", flush=True)
    import torch

    torch.set_num_threads(1)
    out = Path(args.out) / args.child
    dirs = [out / f"seed={s}" for s in range(args.seeds)]
    t = time.perf_counter()
    if args.launcher == "population":
        from egac.compose import compose_config
        from egac.population.trainer import train_population

        cfgs = [compose_config(overrides_for(args, s)) for s in range(args.seeds)]
        failed = [r for r in train_population(cfgs, dirs) if isinstance(r, Exception)]
        if failed:
            raise SystemExit(f"[{args.child}] " + "; ".join(map(str, failed)))
    else:
        from egac.compose import compose
        from egac.train import run

        for s, d in enumerate(dirs):
            run(compose(overrides_for(args, s)), d)
    (out / "wall_s.txt").write_text(f"{time.perf_counter() - t:.1f}\n")


def analyse(out: Path, threshold: float) -> dict[str, Any]:
    """The two sides' runs compared by ``benchmarks/compare_sweeps.py`` (after / before),
    and each side's IQMs."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import pandas as pd
    from compare_sweeps import compare

    from egac import analysis

    cmp = compare(out / "after", out / "before", ("after", "before"), threshold)
    per_run = pd.DataFrame(cmp["per_run"])
    return {"comparison": cmp,
            "iqm": {side: {v: float(analysis.iqm(per_run[per_run.algo == side][v]
                                                 .to_numpy(float)))
                           for v in ("steps", "final_return")} for side in SIDES}}


def print_table(record: dict[str, Any]) -> None:
    cmp = record["comparison"]
    parted = {q["seed"]: q["parts_at_step"] for q in cmp["paired"]
              if q["parts_at_step"] is not None}
    print(f"\nbefore {record['before']} | after {record['after']} | {record['launcher']}, "
          f"{record['seeds']} seeds, N = {record['steps']}, {' '.join(record['overrides'])}")
    print(f"same episodes: {len(cmp['paired']) - len(parted)}/{record['seeds']} seeds"
          + (f"; the others part at step (by seed) {parted}" if parted else ""))
    ratios = cmp["ratio"].get(record["algo"])
    if ratios is None:
        print("no ratios: they need at least two seeds")
    else:
        print(f"{'measure':<14}{'before (IQM)':>14}{'after (IQM)':>14}{'after/before':>14}"
              f"{'95% interval':>20}")
        for v, r in ratios.items():
            interval = f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]"
            print(f"{v:<14}{record['iqm']['before'][v]:>14.4g}"
                  f"{record['iqm']['after'][v]:>14.4g}{r['ratio']:>14.3f}{interval:>20}")
        steps = ratios["steps"]
        print(f"censored (never reached the threshold): before "
              f"{steps['censored_denominator']}, after {steps['censored_numerator']} of "
              f"{record['seeds']}")
    print("wall time (training only): " + ", ".join(
        f"{s} {record['wall_s'][s]:.0f} s ({record['train_s'][s]:.0f} s)" for s in SIDES))


def main(argv: list[str] | None = None) -> dict[str, Any] | None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", help="the commit (any git ref) whose runs are the baseline")
    p.add_argument("--after", default=None,
                   help="a commit to compare; default: the working tree as it is")
    p.add_argument("--algo", default="egac")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--overrides", type=shlex.split, default=[],
                   help="overrides for every run of both sides, e.g. 'algo.precision=bf16'")
    p.add_argument("--launcher", choices=("population", "solo"), default="population")
    p.add_argument("--threshold", type=float, default=-8.49,
                   help="the return 'learned' means (RESULTS.md: -8.49 at the paper's "
                        "settings)")
    p.add_argument("--out", type=Path, default=Path("runs/ab_commits"))
    p.add_argument("--one-at-a-time", action="store_true",
                   help="train the sides one after the other instead of side by side")
    p.add_argument("--keep-checkouts", action="store_true")
    p.add_argument("--repo", type=Path, default=ROOT,
                   help="the git repository the commits are of (default: this script's)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--analyse-only", action="store_true",
                   help="train nothing: analyse the runs already in --out again (e.g. with "
                        "another --threshold), from the record their training wrote")
    p.add_argument("--child", choices=SIDES, help=argparse.SUPPRESS)
    p.add_argument("--code", default="", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args)
        return None
    if args.analyse_only:
        return report(args.out.resolve(), args.threshold, args.json)
    if not args.before:
        p.error("--before: which commit's runs are the baseline (e.g. --before HEAD~1)")
    if args.seeds < 1 or args.steps < 1:
        p.error("--seeds and --steps: at least 1")
    out = args.out.resolve()
    if any((out / side).exists() for side in SIDES):
        raise SystemExit(f"--out {args.out}: holds runs already ({', '.join(SIDES)}); "
                         "choose another --out or move it aside")
    out.mkdir(parents=True, exist_ok=True)
    checkouts = out / "checkouts"
    code = {"before": checkouts / "before", "after": checkouts / "after"}
    repo = args.repo.resolve()
    if not args.after:  # the working tree: the egac this Python imports must be it
        if repo != ROOT:
            p.error("--after: name a commit of --repo (the working tree is this script's)")
        import egac

        installed = Path(egac.__file__).resolve().parent.parent
        if installed != ROOT:
            p.error(f"--after: the egac this Python imports is {installed}'s, not this "
                    f"repository's ({ROOT}); name a commit, or install this one (pip "
                    "install -e .)")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs: dict[str, subprocess.Popen] = {}
    started: dict[str, float] = {}
    wall: dict[str, float] = {}
    label: dict[str, str] = {}
    created: list[Path] = []  # the checkouts this invocation made, removed at its end
    try:
        label["before"] = checkout(repo, args.before, code["before"])
        created.append(code["before"])
        if args.after:
            label["after"] = checkout(repo, args.after, code["after"])
            created.append(code["after"])
        else:
            dirty = git(repo, "status", "--porcelain", "--", "egac", "conf")
            label["after"] = git(repo, "rev-parse", "--short", "HEAD") + (
                "+changes" if dirty else "")
            code["after"] = None
        for side in SIDES:
            cmd = [sys.executable, __file__, "--child", side, "--code", str(code[side] or ""),
                   "--algo", args.algo, "--seeds", str(args.seeds), "--steps",
                   str(args.steps), "--launcher", args.launcher, "--out", str(out),
                   "--overrides", shlex.join(args.overrides)]
            started[side] = time.perf_counter()
            procs[side] = subprocess.Popen(cmd, env=env, cwd=ROOT)
            if args.one_at_a_time:
                procs[side].wait()
                wall[side] = time.perf_counter() - started[side]
        while len(wall) < len(procs):
            for side, proc in procs.items():
                if side not in wall and proc.poll() is not None:
                    wall[side] = time.perf_counter() - started[side]
            time.sleep(0.2)
        failed = [s for s, proc in procs.items() if proc.returncode]
        if failed:
            raise SystemExit(f"the {' and '.join(failed)} side failed (its message above); "
                             f"its runs are in {args.out}")
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        if not args.keep_checkouts:
            for c in created:
                git(repo, "worktree", "remove", "--force", str(c))
            if checkouts.exists() and not any(checkouts.iterdir()):
                checkouts.rmdir()
    from egac import provenance

    record = {
        "command": "python benchmarks/ab_commits.py " + shlex.join(
            argv if argv is not None else sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "before": label["before"], "after": label["after"], "algo": args.algo,
        "launcher": args.launcher, "seeds": args.seeds, "steps": args.steps,
        "overrides": args.overrides, "threshold": args.threshold,
        "out": provenance.relative_path(out),
        "side_by_side": not args.one_at_a_time, "wall_s": wall,
        "train_s": {side: float((out / side / "wall_s.txt").read_text()) for side in SIDES},
        "machine": provenance.machine_summary(),
    }
    (out / TRAINED).write_text(json.dumps(record, indent=1) + "\n")
    return report(out, args.threshold, args.json)


def report(out: Path, threshold: float, json_path: Path | None) -> dict[str, Any]:
    """Analyse the runs in ``out`` (:func:`analyse`) beside the record their training wrote
    (:data:`TRAINED`), print the table, write ``json_path``."""
    try:
        record = json.loads((out / TRAINED).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"--out {out}: no readable {TRAINED} ({e}); is it a directory "
                         "this script trained into?") from e
    record["threshold"] = threshold
    record.update(analyse(out, threshold))
    print_table(record)
    if json_path:
        json_path.write_text(json.dumps(record, indent=1, default=str) + "\n")
    return record


if __name__ == "__main__":
    main()
