"""Learning efficiency and tracking of Eg-ac, DDPG and SAC against the paper's claims.

Trains every algorithm over ``--seeds`` seeds at the paper's settings (N = ``--steps``
= 20 000 steps, setting 3) and the Eg-ac ablations over θᴱ, the η cap and the cutoff step
over ``--ablation-seeds`` seeds, all as real Hydra multiruns through the joblib launcher
(``python -m egac.train -m ... hydra/launcher=local``) or, with ``--launcher population``,
the population launcher (``hydra/launcher=population``), evaluates every final checkpoint on
Exp. 1 and Exp. 2 (``python -m egac.evaluate``), and writes the comparison with the paper
(DESIGN.md §6) into a section of ``--results`` (default ``benchmarks/RESULTS.md``) between
``<!-- learning-efficiency:begin -->`` and ``<!-- learning-efficiency:end -->``, and the
ablations into their own section (``<!-- learning-efficiency-ablations:begin -->`` ...
``:end -->``), with every number also in a JSON file beside it (``--json``,
``--ablations-json``). A section is written only by an invocation that makes it: the
comparison when ``--algos`` names two or more algorithms, the ablations unless
``--ablations none``; so the ablations can be run (``--algos egac``) without touching a
comparison written earlier::

    python benchmarks/learning_efficiency.py                      # the full study (hours)
    python benchmarks/learning_efficiency.py --algos egac --seeds 3 --ablation-seeds 3
    python benchmarks/learning_efficiency.py --ablations none --seeds 3 --steps 5000
    python benchmarks/learning_efficiency.py --dry-run            # print the plan only

What it measures (:mod:`egac.analysis`; IQM over runs with a 95% stratified-bootstrap
interval, Agarwal et al. 2021):

- **learning speed**: environment steps (and training seconds) until a group of four
  episodes first averages a return ≥ the threshold (Fig. 7). A run that never gets there
  is censored: it counts with its budget, so an IQM that a censored run carries weight in
  is a lower bound ("≥"). The default threshold is ``--threshold-fraction`` (0.9) of the
  way from the random policy's mean episode return to the encourager's (the paper's PD
  law alone, Eq. 12, near the best possible here), both measured by this script on the
  training env of the runs (same config and overrides, another env seed). The share of
  the random policy's 4-episode groups at or above it is recorded: it should be 0.
- **episodes within N** (Fig. 8), **final episode return** (episodes ending in the last 10%
  of the budget; ablation tables), **final critic loss level**: the mean of the
  ``train/critic_loss`` points logged in the last 10% of the budget (Fig. 11),
  **training time per run** and steps per second (Fig. 9-10);
- **tracking error** (mean and steady-state, metres) of the deterministic policy on Exp. 1
  (spiral, wind sway) and Exp. 2 (planar arc), Fig. 12-19;
- Eg-ac / DDPG and Eg-ac / SAC ratios of each, with intervals; for each ablation the same
  per value, and its steps-to-threshold ratio to the paper's setting.

The "reproduces?" column is computed from the intervals, never written by hand:

- "X ≤ x" (e.g. ≥ 20% faster: ratio ≤ 0.8) — *yes* when the whole interval is below x,
  *no* when it is at or above x, else *inconclusive*; "more than" is the mirror image;
- "≈ p" — *yes* when the interval lies inside [p / 1.25, 1.25 p], *no* when it misses that
  band, else *inconclusive* (the paper's values are read off its figures);
- a censored lower bound cannot support a verdict it might overturn: a ratio whose
  numerator IQM is a lower bound cannot say *yes* to "faster", one whose denominator IQM
  is cannot say *no*; such cases read *inconclusive (censored)*.

Layout of ``--out`` (default ``runs/learning_efficiency``, git-ignored)::

    sweeps/<sweep>/<overrides>/      one training run per (algo or ablation value, seed):
                                     sweeps compare, ablation_theta_e, ablation_eta_cap,
                                     ablation_cutoff; run names are the swept overrides
    eval/<exp1|exp2>/<batch>/        one python -m egac.evaluate call: summary.csv, ...
    incomplete/<time>/<sweep>/...    runs that had not finished, moved aside before reruns

Resuming: a run counts as finished when it holds its final checkpoint
``checkpoints/step_<steps>.pt``; finished runs are never trained again, unfinished ones are
moved aside and trained from scratch, checkpoints already evaluated (with the same
``--eval-overrides``, and not trained again since) are not evaluated again. So an
interrupted study continues where it stopped when the same command is run again. An
``--out`` holds one configuration: runs trained with other ``--steps`` or
``--extra-overrides`` stop the script with a message. The ablation runs at the paper's
setting (η cap 0.3, θᴱ = [0.5, 0.05], cutoff 3000 hard) are the comparison's Eg-ac runs
with the same seeds where it has them (the same config and seed give the same run, bit for
bit on CPU), so they are not trained twice. Do not run two invocations on one ``--out`` at
the same time.

Jobs run with ``threads=1`` (the config default) and ``--n-jobs`` at a time (default:
the usable cores); run with ``OMP_NUM_THREADS=1`` (the script sets it for its jobs).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import itertools
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from egac import analysis, provenance
from egac.report import json_safe, markdown_table
from egac.report import write_section as report_section

BEGIN = "<!-- learning-efficiency:begin -->"
END = "<!-- learning-efficiency:end -->"
ABL_BEGIN = "<!-- learning-efficiency-ablations:begin -->"
ABL_END = "<!-- learning-efficiency-ablations:end -->"
ROOT = provenance.ROOT
DEFAULT_RESULTS = ROOT / "benchmarks" / "RESULTS.md"
DEFAULT_OUT = ROOT / "runs" / "learning_efficiency"
ALGOS = ("ddpg", "sac", "egac")
EXPERIMENTS = ("exp1", "exp2")
REFERENCE_SEED = 10_007
"""Env seed of the random / encourager reference episodes: unlike any training seed."""
REFERENCE_ENVS = 128
APPROX_BAND = analysis.APPROX_BAND
TAIL = 0.1
"""The final critic loss level and the final episode return: means over the last 10% of the
budget (the return of episodes that end there: every Eg-ac variant acts alone by then)."""
SCALAR_TAGS = ("time/time_elapsed", "train/critic_loss")


# ------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class Ablation:
    """An Eg-ac ablation preset: ``conf/experiment/<preset>.yaml``'s swept keys."""

    name: str
    preset: str
    title: str


ABLATIONS = {
    "theta_e": Ablation("theta_e", "ablation_theta_e",
                        "encourager gains θᴱ = [Kp, Kd] (`algo.encourager.theta_e`, setting 5)"),
    "eta_cap": Ablation("eta_cap", "ablation_eta_cap",
                        "adoption-rate cap (`algo.arc.eta_cap`, setting 10; 0 is DDPG)"),
    "cutoff": Ablation("cutoff", "ablation_cutoff",
                       "ARC cutoff step and schedule (`algo.arc.cutoff_step`, "
                       "`algo.arc.schedule`, setting 10)"),
}


@dataclass(frozen=True)
class Variant:
    """One arm of a sweep: its swept overrides (``key -> value string``)."""

    values: tuple[tuple[str, str], ...]
    paper_setting: bool = False
    """An ablation value equal to the paper's setting (the comparison's Eg-ac config)."""

    @property
    def label(self) -> str:
        return ", ".join(v for _, v in self.values)

    def overrides(self) -> list[str]:
        return [f"{k}={v}" for k, v in self.values]


@dataclass
class Sweep:
    """One multirun family under ``<out>/sweeps/<name>``."""

    name: str
    base: list[str]
    """Overrides every job of the sweep shares besides the fixed ones (``+algo=egac``)."""
    keys: list[str]
    """The swept keys besides ``seed``, as written on the command line (``+algo``)."""
    variants: list[Variant]
    seeds: list[int]
    title: str = ""
    runs: dict[tuple[Variant, int], Path] = field(default_factory=dict)
    """Finished runs found or trained: (variant, seed) -> run dir."""


def _parser():  # Hydra's own override grammar, so values parse exactly as Hydra reads them
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create()


def _canonical(value: Any) -> Any:
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), _canonical(v)) for k, v in value.items()))
    if isinstance(value, list | tuple):
        return tuple(_canonical(v) for v in value)
    return value


def job_key(overrides: Iterable[str]) -> frozenset[tuple[str, Any]]:
    """A job's identity from its overrides, as Hydra parses them (``false`` == ``False``,
    ``0.10`` == ``0.1``)."""
    parsed = _parser().parse_overrides([str(o) for o in overrides])
    return frozenset((o.get_key_element(), _canonical(o.value())) for o in parsed)


def _key_name(override: str) -> str:
    return _parser().parse_override(override).key_or_group


def preset_values(preset: str) -> list[tuple[str, list[str]]]:
    """The swept keys of ``conf/experiment/<preset>.yaml`` (``seed`` left out) and their
    values as element strings."""
    text = resources.files("egac.conf").joinpath("experiment", f"{preset}.yaml").read_text()
    params = ((yaml.safe_load(text) or {}).get("hydra") or {}).get("sweeper", {}).get("params")
    out = []
    for key, spec in (params or {}).items():
        if key == "seed":
            continue
        o = _parser().parse_override(f"{key}={spec}")
        out.append((key, list(o.sweep_string_iterator()) if o.is_sweep_override()
                    else [str(spec)]))
    return out


def _same_value(a: Any, b: Any) -> bool:
    a, b = _canonical(a), _canonical(b)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _config_value(tree: Mapping[str, Any], dotted: str) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        node = node[part]
    return node


def make_sweeps(args: argparse.Namespace, egac_defaults: Mapping[str, Any]) -> list[Sweep]:
    """The comparison and the chosen ablations; ``egac_defaults`` is the composed Eg-ac
    config (with the extra overrides), which says which ablation value is the paper's."""
    sweeps = [Sweep("compare", [], ["+algo"], [Variant((("+algo", a),)) for a in args.algos],
                    list(range(args.seeds)), "Eg-ac vs DDPG vs SAC")]
    for name in args.ablations:
        ab = ABLATIONS[name]
        keys = preset_values(ab.preset)
        variants = []
        for combo in itertools.product(*(vals for _, vals in keys)):
            values = tuple((k, v) for (k, _), v in zip(keys, combo, strict=True))
            paper = all(_same_value(_parser().parse_override(f"{k}={v}").value(),
                                    _config_value(egac_defaults, k)) for k, v in values)
            variants.append(Variant(values, paper))
        sweeps.append(Sweep(ab.preset, ["+algo=egac"], [k for k, _ in keys], variants,
                            list(range(args.ablation_seeds)), ab.title))
    return sweeps


def fixed_overrides(args: argparse.Namespace) -> list[str]:
    """Overrides of every job: the budget, no progress bars (parallel jobs share the
    terminal), then ``--extra-overrides``."""
    return [f"train.total_steps={args.steps}", "train.progress_bar=false",
            *args.extra_overrides]


def job_overrides(sweep: Sweep, variant: Variant, seed: int, fixed: Sequence[str]) -> list[str]:
    return [*sweep.base, *variant.overrides(), f"seed={seed}", *fixed]


def final_checkpoint(run_dir: Path, steps: int) -> Path:
    from egac.checkpoint import checkpoint_path

    return checkpoint_path(run_dir, steps)


# ----------------------------------------------------------------------------- training
class ForeignRunsError(RuntimeError):
    """``--out`` holds runs trained with another configuration."""


def scan_sweep(sweep: Sweep, sweep_dir: Path, fixed: Sequence[str], steps: int,
               incomplete_dir: Path, dry_run: bool = False) -> list[Path]:
    """Record ``sweep``'s finished runs in ``sweep.runs``; move unfinished ones aside
    (returned). Raises :class:`ForeignRunsError` for runs of another configuration."""
    expected = {job_key(job_overrides(sweep, v, s, fixed)): (v, s)
                for v in sweep.variants for s in sweep.seeds}
    swept = {*sweep.keys, "seed"}
    fixed_part = job_key([*sweep.base, *fixed])
    moved, foreign = [], []
    if not sweep_dir.exists():
        return moved
    for over_file in sorted(sweep_dir.glob("*/.hydra/overrides.yaml")):
        run_dir = over_file.parent.parent
        overrides = yaml.safe_load(over_file.read_text()) or []
        key = job_key(overrides)
        if frozenset(kv for kv in key if kv[0] not in swept) != fixed_part:
            foreign.append(f"{run_dir} ({' '.join(map(str, overrides))})")
            continue
        if final_checkpoint(run_dir, steps).exists():
            if key in expected:
                sweep.runs[expected[key]] = run_dir
            continue  # a finished run outside this plan (e.g. a seed beyond --seeds)
        moved.append(run_dir)
    if foreign:
        raise ForeignRunsError(
            f"{sweep_dir} holds runs trained with other settings than "
            f"{' '.join(map(shlex.quote, [*sweep.base, *fixed]))}:\n  " + "\n  ".join(foreign)
            + "\nuse another --out for another configuration, or move those runs away")
    if not dry_run:
        for run_dir in moved:
            dest = incomplete_dir / sweep.name / run_dir.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(run_dir), dest)
    return moved


def _is_product(variants: Sequence[Variant]) -> bool:
    n_keys = len(variants[0].values)
    sizes = [len({v.values[i][1] for v in variants}) for i in range(n_keys)]
    return math.prod(sizes) == len(variants)


def product_blocks(variants: list[Variant], start: int = 0) -> list[list[Variant]]:
    """Split variants into blocks that are each a full product of their values, so each
    block is one multirun (``key=a,b other=c,d``): values of the key at ``start`` that
    share the same set of remaining values go together."""
    if not variants:
        return []
    if _is_product(variants):
        return [variants]
    if start >= len(variants[0].values):
        return [[v] for v in variants]
    heads: dict[str, list[Variant]] = {}
    for v in variants:
        heads.setdefault(v.values[start][1], []).append(v)
    by_rest: dict[frozenset, list[Variant]] = {}
    for vs in heads.values():
        by_rest.setdefault(frozenset(v.values[start + 1:] for v in vs), []).extend(vs)
    return [b for vs in by_rest.values() for b in product_blocks(vs, start + 1)]


def multirun_commands(sweep: Sweep, pending: Mapping[Variant, list[int]], fixed: Sequence[str],
                      sweep_dir: Path, n_jobs: int, exclude_defaults: Sequence[str],
                      launcher: str = "local", max_members: int | None = None
                      ) -> list[list[str]]:
    """``python -m egac.train -m`` command lines covering the pending (variant, seed) jobs:
    variants with the same pending seeds share a multirun where their values form a
    product (on a fresh start: one multirun per sweep). ``launcher``: ``local`` (joblib,
    ``n_jobs`` processes) or ``population`` (the jobs of a multirun that can share one
    computation train as populations, ``n_jobs`` of them side by side on one thread each,
    at most ``max_members`` members each: the launcher's default where None)."""
    # Run directories are named from the swept overrides alone (+algo=sac,seed=3).
    exclude = list(dict.fromkeys([*exclude_defaults, *(_key_name(o) for o in
                                                       [*sweep.base, *fixed])]))
    by_seeds: dict[tuple[int, ...], list[Variant]] = {}
    for v in sweep.variants:
        if pending.get(v):
            by_seeds.setdefault(tuple(pending[v]), []).append(v)
    cmds = []
    for seeds, variants in by_seeds.items():
        for block in product_blocks(variants):
            swept = [f"{k}=" + ",".join(dict.fromkeys(v.values[i][1] for v in block))
                     for i, k in enumerate(sweep.keys)]
            cmds.append([
                sys.executable, "-m", "egac.train", "-m", *sweep.base, *swept,
                "seed=" + ",".join(map(str, seeds)), *fixed,
                # populations side by side, one per core: faster on this CPU than one
                # population on all cores (RESULTS.md, "Population training")
                *(["hydra/launcher=population", f"hydra.launcher.processes={n_jobs}",
                   "hydra.launcher.threads=1",
                   *([f"hydra.launcher.max_members={max_members}"] if max_members else [])]
                  if launcher == "population" else
                  # No more loky workers than jobs: each one imports torch first.
                  ["hydra/launcher=local",
                   f"hydra.launcher.n_jobs={min(n_jobs, len(block) * len(seeds))}"]),
                f"hydra.sweep.dir={_quote(str(sweep_dir))}",
                f"hydra.job.config.override_dirname.exclude_keys=[{','.join(exclude)}]",
            ])
    return cmds


def _quote(text: str) -> str:
    """A Hydra quoted string (paths may hold ``=``, ``,``, brackets)."""
    return "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def child_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
            "HYDRA_FULL_ERROR": os.environ.get("HYDRA_FULL_ERROR", "0")}


def run_command(cmd: Sequence[str], what: str) -> bool:
    print(f"[{what}] $ {shlex.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    rc = subprocess.run(list(cmd), env=child_env(), cwd=ROOT).returncode
    print(f"[{what}] exit {rc} after {time.perf_counter() - t0:.0f} s", flush=True)
    return rc == 0


def train(sweeps: list[Sweep], args: argparse.Namespace, exclude_defaults: Sequence[str]
          ) -> bool:
    """Scan, then train what is missing, sweep by sweep; False when a multirun failed."""
    fixed = fixed_overrides(args)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    ok = True
    compare = sweeps[0]
    for sweep in sweeps:
        sweep_dir = args.out / "sweeps" / sweep.name
        moved = scan_sweep(sweep, sweep_dir, fixed, args.steps,
                           args.out / "incomplete" / stamp, args.dry_run)
        for m in moved:
            print(f"[{sweep.name}] {'would move' if args.dry_run else 'moved'} unfinished run "
                  f"{m.name} to {args.out / 'incomplete' / stamp / sweep.name}", flush=True)
        pending = {v: [s for s in sweep.seeds if (v, s) not in sweep.runs
                       and not (v.paper_setting and _in_compare(compare, s))]
                   for v in sweep.variants}
        n_pending = sum(map(len, pending.values()))
        total = len(sweep.variants) * len(sweep.seeds)
        print(f"[{sweep.name}] {total - n_pending} of {total} runs finished or shared with "
              f"the comparison; {n_pending} to train", flush=True)
        for cmd in multirun_commands(sweep, pending, fixed, sweep_dir, args.n_jobs,
                                     exclude_defaults, args.launcher, args.max_members):
            if args.dry_run:
                print(f"[{sweep.name}] would run: {shlex.join(cmd)}", flush=True)
            elif not run_command(cmd, sweep.name):
                ok = False  # the other jobs' results are kept; the next call retries
        if n_pending and not args.dry_run:
            sweep.runs.clear()
            scan_sweep(sweep, sweep_dir, fixed, args.steps, args.out / "incomplete" / stamp,
                       dry_run=True)  # record what finished; move nothing mid-call
    return ok


def _in_compare(compare: Sweep, seed: int) -> bool:
    """The comparison trains Eg-ac with this seed (so an ablation's paper setting has it)."""
    return any(v.values == (("+algo", "egac"),) for v in compare.variants) and (
        seed in compare.seeds)


def ablation_runs(sweep: Sweep, compare: Sweep) -> dict[tuple[Variant, int], Path]:
    """An ablation's runs, its paper setting filled from the comparison's Eg-ac runs."""
    runs = dict(sweep.runs)
    egac = next((v for v in compare.variants if v.values == (("+algo", "egac"),)), None)
    for v in sweep.variants:
        if not v.paper_setting or egac is None:
            continue
        for s in sweep.seeds:
            if (v, s) not in runs and (egac, s) in compare.runs:
                runs[(v, s)] = compare.runs[(egac, s)]
    return runs


# --------------------------------------------------------------------------- evaluation
def _batches(exp_dir: Path, eval_overrides: Sequence[str]) -> list[Path]:
    if not exp_dir.exists():
        return []
    out = []
    for b in sorted(p for p in exp_dir.iterdir() if (p / "summary.csv").is_file()):
        meta = b / "batch.json"
        if meta.is_file() and json.loads(meta.read_text()).get("overrides") == list(
                eval_overrides):
            out.append(b)
    return out


def evaluated(out: Path, exp: str, eval_overrides: Sequence[str]) -> dict[Path, dict]:
    """Resolved checkpoint path -> its summary.csv row, over every matching batch (the
    latest batch wins). A row counts only while its checkpoint is older than the summary:
    a run trained again after its evaluation is evaluated again."""
    rows: dict[Path, dict] = {}
    for b in _batches(out / "eval" / exp, eval_overrides):
        written = (b / "summary.csv").stat().st_mtime
        for row in pd.read_csv(b / "summary.csv", dtype={"label": str}).to_dict("records"):
            ckpt = Path(row["checkpoint"]).resolve()
            if ckpt.is_file() and ckpt.stat().st_mtime <= written:
                rows[ckpt] = row
    return rows


def _n(k: int) -> str:
    return f"{k} checkpoint" + ("" if k == 1 else "s")


def evaluate(checkpoints: Sequence[Path], args: argparse.Namespace) -> bool:
    """Evaluate the not yet evaluated checkpoints on Exp. 1 and Exp. 2 (one process per
    experiment, both at once when ``--n-jobs`` allows)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    procs = []
    for exp in EXPERIMENTS:
        done = evaluated(args.out, exp, args.eval_overrides)
        todo = [c for c in checkpoints if c.resolve() not in done]
        print(f"[eval {exp}] {len(checkpoints) - len(todo)} of {len(checkpoints)} checkpoints "
              f"evaluated; {len(todo)} to go", flush=True)
        if not todo:
            continue
        batch = args.out / "eval" / exp / stamp
        cmd = [sys.executable, "-m", "egac.evaluate",
               "checkpoints=[" + ",".join(_quote(str(c.resolve())) for c in todo) + "]",
               f"experiment_kind={exp}", f"out_dir={_quote(str(batch))}",
               f"hydra.run.dir={_quote(str(batch))}", *args.eval_overrides]
        if args.dry_run:
            print(f"[eval {exp}] would run: python -m egac.evaluate ({_n(len(todo))}) "
                  f"experiment_kind={exp} {' '.join(args.eval_overrides)}", flush=True)
            continue
        batch.mkdir(parents=True, exist_ok=True)
        (batch / "batch.json").write_text(json.dumps({"overrides": list(args.eval_overrides),
                                                      "checkpoints": len(todo)}))
        print(f"[eval {exp}] $ python -m egac.evaluate ({_n(len(todo))}) "
              f"experiment_kind={exp} out_dir={batch} {' '.join(args.eval_overrides)}",
              flush=True)
        procs.append((exp, subprocess.Popen(cmd, env=child_env(), cwd=ROOT)))
        if args.n_jobs < 2:
            procs[-1][1].wait()
    ok = True
    for exp, p in procs:
        rc = p.wait()
        print(f"[eval {exp}] exit {rc}", flush=True)
        ok &= rc == 0
    return ok


# ---------------------------------------------------------------------------- threshold
def compose_egac(args: argparse.Namespace) -> tuple[Any, dict[str, Any], list[str]]:
    """The Eg-ac run config with the extra overrides: (typed config, its plain tree, the
    default ``override_dirname`` exclude keys)."""
    from omegaconf import OmegaConf, open_dict

    from egac.compose import compose
    from egac.config import validate

    cfg = compose(["+algo=egac", *fixed_overrides(args)], return_hydra_config=True)
    exclude = [str(k) for k in cfg.hydra.job.config.override_dirname.exclude_keys]
    with open_dict(cfg):
        del cfg["hydra"]
    return validate(cfg), OmegaConf.to_container(cfg, resolve=True), exclude


def reference_returns(cfg: Any, episodes: int = analysis.GROUP_SIZE,
                      n_envs: int = REFERENCE_ENVS, seed: int = REFERENCE_SEED
                      ) -> dict[str, np.ndarray]:
    """The first ``episodes`` Eq. 35 returns of each of ``n_envs`` envs of the training env
    (its config, another seed) under a uniform random policy and under the encourager:
    ``{name: (n_envs, episodes)}``. Consecutive episodes of one env, as a run's groups."""
    import torch

    from egac.algos.guide import Encourager
    from egac.rollout import evaluation_env, random_policy, rollout

    torch.set_num_threads(1)
    bound = float(cfg.env.action_bound)
    policies = {"random": random_policy(bound, seed),
                "encourager": Encourager(cfg.algo.encourager, bound)}
    return {name: rollout(policy, evaluation_env(cfg, n_envs, seed, compile=False),
                          episodes).returns.numpy().astype(float)
            for name, policy in policies.items()}


def choose_threshold(args: argparse.Namespace, cfg: Any) -> dict[str, Any]:
    ref = reference_returns(cfg)
    rnd, enc = float(np.mean(ref["random"])), float(np.mean(ref["encourager"]))
    measured = rnd + args.threshold_fraction * (enc - rnd)
    threshold = measured if args.threshold is None else float(args.threshold)
    groups = ref["random"].mean(axis=1)
    return {
        "threshold": threshold, "source": "measured" if args.threshold is None else "given",
        "fraction": args.threshold_fraction, "measured_threshold": measured,
        "random_return": rnd, "encourager_return": enc,
        "random_best_group": float(groups.max()),
        "random_groups_at_threshold": float(np.mean(groups >= threshold)),
        "reference_envs": REFERENCE_ENVS, "episodes_per_env": analysis.GROUP_SIZE,
        "reference_seed": REFERENCE_SEED,
    }


# ----------------------------------------------------------------------------- analysis
METRICS = {  # column -> (heading, number kind)
    "steps": ("steps to threshold", "count"),
    "wall_time": ("seconds to threshold", "seconds"),
    "episodes": ("episodes within N", "count"),
    "critic_loss": ("final critic loss", "loss"),
    "final_return": ("final-10% episode return", "return"),
    "training_time_s": ("time per run [s]", "seconds"),
    "steps_per_second": ("steps/s", "count"),
    "exp1_mean_error": ("Exp. 1 mean error [m]", "error"),
    "exp1_steady_state_error": ("Exp. 1 steady-state error [m]", "error"),
    "exp2_mean_error": ("Exp. 2 mean error [m]", "error"),
    "exp2_steady_state_error": ("Exp. 2 steady-state error [m]", "error"),
}
CENSORED = ("steps", "wall_time")
"""Metrics of :func:`analysis.steps_to_threshold`, where a run can be censored."""


def per_run_metrics(sweep_dir: Path, run_dirs: Sequence[Path], threshold: float,
                    evals: Mapping[str, Mapping[Path, dict]], steps: int) -> pd.DataFrame:
    """One row per run dir: run keys, ``path``, and every column of :data:`METRICS` (plus
    ``censored``)."""
    cols = ["run", "algo", "seed", "path", "censored", *METRICS]
    if not run_dirs:
        return pd.DataFrame(columns=cols)
    data = analysis.load(sweep_dir, tags=SCALAR_TAGS)
    by_path = {Path(p).resolve(): r for p, r in zip(data.runs["path"], data.runs["run"],
                                                     strict=True)}
    data = analysis.subset(data, {by_path[d.resolve()] for d in run_dirs})
    table = analysis.steps_to_threshold(data, threshold).set_index("run")
    summary = analysis.run_summary(data).set_index("run")
    critic = analysis.scalar_curve(data.scalars, "train/critic_loss")
    tail = analysis.final_window(critic, data.runs, TAIL).groupby("run")["value"].mean()
    final_return = analysis.final_returns(data, TAIL).set_index("run")["final_return"]
    last = critic.groupby("run")["value"].last()
    rows = []
    for r in data.runs.itertuples(index=False):
        path = Path(r.path).resolve()
        row = {"run": r.run, "algo": r.algo, "seed": r.seed,
               "path": provenance.relative_path(path),
               "censored": bool(table.at[r.run, "censored"]),
               "steps": table.at[r.run, "steps"], "wall_time": table.at[r.run, "wall_time"],
               "episodes": float(summary.at[r.run, "episodes"]),
               "critic_loss": float(tail.get(r.run, last.get(r.run, math.nan))),
               "final_return": float(final_return.get(r.run, math.nan)),
               "training_time_s": float(summary.at[r.run, "training_time_s"]),
               "steps_per_second": float(summary.at[r.run, "steps_per_second"])}
        ckpt = final_checkpoint(path, steps).resolve()
        for exp in EXPERIMENTS:
            ev = evals.get(exp, {}).get(ckpt, {})
            row[f"{exp}_mean_error"] = float(ev.get("mean_error", math.nan))
            row[f"{exp}_steady_state_error"] = float(ev.get("steady_state_error", math.nan))
        rows.append(row)
    return pd.DataFrame(rows, columns=cols)


def summarize(per_run: pd.DataFrame, by: str, reps: int) -> dict[str, dict[str, dict]]:
    """``{group: {metric: aggregate row}}`` (IQM, interval, runs, censored, ...)."""
    out: dict[str, dict[str, dict]] = {}
    for col in METRICS:
        use = [by, col, *(["censored"] if col in CENSORED else [])]
        sub = per_run[use].dropna(subset=[col])
        if sub.empty:
            continue
        agg = analysis.aggregate(sub, value=col, by=by, reps=reps)
        for row in agg.to_dict("records"):
            out.setdefault(str(row.pop(by)), {})[col] = row
    return out


def ratio_of(per_run: pd.DataFrame, num: str, den: str, col: str, by: str, reps: int,
             stats: Mapping[str, Mapping[str, dict]]) -> dict | None:
    """IQM(num) / IQM(den) of ``col`` with its interval and the censoring flags, or None."""
    use = [by, col, *(["censored"] if col in CENSORED else [])]
    sub = per_run[use].dropna(subset=[col])
    if not ({num, den} <= set(sub[by])):
        return None
    r = analysis.ratio(sub, num, den, value=col, by=by, reps=reps)
    r["censored_in_iqm_numerator"] = bool(stats[num][col]["censored_in_iqm"])
    r["censored_in_iqm_denominator"] = bool(stats[den][col]["censored_in_iqm"])
    return r


RATIO_METRICS = ("steps", "wall_time", "episodes", "critic_loss", "training_time_s",
                 "exp1_mean_error", "exp1_steady_state_error", "exp2_mean_error",
                 "exp2_steady_state_error")


# ------------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Claim:
    text: str
    paper: str
    source: tuple[str, ...]
    """("ratio", metric, denominator) for Eg-ac / denominator, or ("algo", metric, algo)."""
    rule: str
    """below | above | approx."""
    value: float


CLAIMS = (
    Claim("Eg-ac learns ≥ 20% faster than DDPG (Fig. 7): steps to the threshold, "
          "Eg-ac / DDPG", "≤ 0.80", ("ratio", "steps", "ddpg"), "below", 0.8),
    Claim("Eg-ac learns ≥ 20% faster than SAC (Fig. 7): steps to the threshold, "
          "Eg-ac / SAC", "≤ 0.80", ("ratio", "steps", "sac"), "below", 0.8),
    Claim("Episodes within N, SAC (Fig. 8)", "≈ 4100", ("algo", "episodes", "sac"),
          "approx", 4100),
    Claim("Episodes within N, DDPG (Fig. 8)", "≈ 4800", ("algo", "episodes", "ddpg"),
          "approx", 4800),
    Claim("Episodes within N, Eg-ac (Fig. 8)", "≈ 5800", ("algo", "episodes", "egac"),
          "approx", 5800),
    Claim("Eg-ac finishes more episodes within N than DDPG: Eg-ac / DDPG", "> 1 (1.21)",
          ("ratio", "episodes", "ddpg"), "above", 1.0),
    Claim("Eg-ac finishes more episodes within N than SAC: Eg-ac / SAC", "> 1 (1.41)",
          ("ratio", "episodes", "sac"), "above", 1.0),
    Claim("Training time per run about equal (Fig. 9-10): Eg-ac / DDPG", "≈ 1",
          ("ratio", "training_time_s", "ddpg"), "approx", 1.0),
    Claim("Training time per run about equal (Fig. 9-10): Eg-ac / SAC", "≈ 1",
          ("ratio", "training_time_s", "sac"), "approx", 1.0),
    Claim("Final critic loss level, Eg-ac (Fig. 11)", "≈ 0.1",
          ("algo", "critic_loss", "egac"), "approx", 0.1),
    Claim("Final critic loss level, DDPG (Fig. 11)", "≈ 0.2",
          ("algo", "critic_loss", "ddpg"), "approx", 0.2),
    Claim("Eg-ac's critic loss settles lower than DDPG's: Eg-ac / DDPG", "< 1 (0.5)",
          ("ratio", "critic_loss", "ddpg"), "below", 1.0),
    Claim("Exp. 1 (spiral, wind sway) steady-state tracking error, Eg-ac (Fig. 13)",
          "≈ 0.01 m", ("algo", "exp1_steady_state_error", "egac"), "approx", 0.01),
    Claim("Exp. 1 steady-state tracking error, DDPG (Fig. 13)", "≈ 0.03 m",
          ("algo", "exp1_steady_state_error", "ddpg"), "approx", 0.03),
    Claim("Exp. 1: Eg-ac tracks closer than DDPG: error Eg-ac / DDPG", "< 1 (0.33)",
          ("ratio", "exp1_steady_state_error", "ddpg"), "below", 1.0),
    Claim("Exp. 2 (planar arc) steady-state tracking error, Eg-ac (Fig. 17)", "≈ 0.01 m",
          ("algo", "exp2_steady_state_error", "egac"), "approx", 0.01),
    Claim("Exp. 2 steady-state tracking error, DDPG (Fig. 17)", "≈ 0.02 m",
          ("algo", "exp2_steady_state_error", "ddpg"), "approx", 0.02),
    Claim("Exp. 2: Eg-ac tracks closer than DDPG: error Eg-ac / DDPG", "< 1 (0.5)",
          ("ratio", "exp2_steady_state_error", "ddpg"), "below", 1.0),
)


def verdict(rule: str, value: float, est: Mapping[str, Any] | None) -> str:
    """The "reproduces?" entry (:func:`egac.analysis.verdict`, module docstring)."""
    return analysis.verdict(rule, value, est, APPROX_BAND)


def write_section(path: Path, section: str, begin: str = BEGIN, end_marker: str = END
                  ) -> None:
    """:func:`egac.report.write_section`, the comparison's markers by default."""
    report_section(path, section, begin, end_marker)


def assess(stats: Mapping[str, Mapping[str, dict]],
           ratios: Mapping[tuple[str, str], dict]) -> list[dict[str, Any]]:
    rows = []
    for c in CLAIMS:
        kind, metric, other = c.source
        if kind == "ratio":
            est = ratios.get((metric, other))
            shown = None if est is None else {**est, "iqm": est["ratio"]}
            fmt_kind = "ratio"
        else:
            est = stats.get(other, {}).get(metric)
            shown, fmt_kind = est, METRICS[metric][1]
        rows.append({"claim": c.text, "paper": c.paper, "rule": c.rule, "value": c.value,
                     "metric": metric, "source": kind, "versus": other,
                     "estimate": shown, "egac": _fmt_est(shown, fmt_kind),
                     "reproduces": verdict(c.rule, c.value, est)})
    return rows


# ---------------------------------------------------------------------------- rendering
def _num(x: float, kind: str) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    if kind == "count":
        return f"{x:,.0f}"
    if kind == "error":
        return f"{x:.4f}"
    if kind == "ratio":
        return f"{x:.2f}" if abs(x) >= 0.1 else f"{x:.2g}"
    if kind == "seconds":
        return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.3g}"
    return f"{x:.3g}"


def _fmt_est(est: Mapping[str, Any] | None, kind: str) -> str:
    """``IQM [low, high]`` and the censored runs; "≥" when a censored run carries weight in
    the IQM (a lower bound), for a ratio "≥" / "≤" when its numerator / denominator is one."""
    if not est:
        return "—"
    if "numerator" in est:
        num_lb, den_lb = est["censored_in_iqm_numerator"], est["censored_in_iqm_denominator"]
        bound = ("≥ " if num_lb and not den_lb else "≤ " if den_lb and not num_lb
                 else "? " if num_lb and den_lb else "")
        notes = [f"{est[side]} {est[f'censored_{side}']}/{est[f'runs_{side}']} censored"
                 for side in ("numerator", "denominator") if est[f"censored_{side}"]]
    else:
        bound = "≥ " if est.get("censored_in_iqm") else ""
        notes = [f"{est['censored']}/{est['runs']} censored"] if est.get("censored") else []
    text = (f"{bound}{_num(est['iqm'], kind)} "
            f"[{_num(est['ci_low'], kind)}, {_num(est['ci_high'], kind)}]")
    return "; ".join([text, *notes])


def _header(meta: Mapping[str, Any], thr: Mapping[str, Any], budget: str) -> list[str]:
    """The table every section opens with: how its runs were made and what "learned" is."""
    L: list[str] = []
    L += markdown_table(["", ""], [
        ["command", f"`{meta['command']}`"],
        ["machine", meta["machine"]],
        ["code", f"egac {meta['code']}"],
        ["date", meta["date"]],
        ["budget", f"N = {meta['steps']:,} steps per run; {budget}; " + (
            f"{meta['n_jobs']} populations at a time, one thread each "
            "(hydra/launcher=population)"
            if meta.get("launcher") == "population" else
            f"{meta['n_jobs']} jobs at a time (Hydra joblib launcher)")],
        ["overrides", "`" + " ".join(meta["extra_overrides"]) + "`"
         if meta["extra_overrides"] else "none (the paper's settings)"],
        ["evaluation", "`python -m egac.evaluate` on every final checkpoint, Exp. 1 and "
                       "Exp. 2, deterministic policy" + (
                           f" (`{' '.join(meta['eval_overrides'])}`)"
                           if meta["eval_overrides"] else ", whole trajectory")],
        ["\"learned\"", (
            f"a group of 4 episodes averages a return ≥ **{thr['threshold']:.3g}**"
            + (f" = random {thr['random_return']:.3g} + {thr['fraction']:g} × (encourager "
               f"{thr['encourager_return']:.3g} − random)" if thr["source"] == "measured"
               else f" (given; the rule would give {thr['measured_threshold']:.3g})")
            + f", measured on {thr['reference_envs']} × {thr['episodes_per_env']} episodes "
              f"of the training env (seed {thr['reference_seed']}); random policy's best "
              f"group {thr['random_best_group']:.3g}, "
              f"{100 * thr['random_groups_at_threshold']:.0f}% of its groups reach it")],
        ["statistics", f"IQM over runs [95% stratified-bootstrap interval, "
                       f"{meta['bootstrap_reps']:,} resamples]; runs that never reach the "
                       "threshold are censored at the budget (\"≥\": the IQM is then a lower "
                       "bound)"],
    ])
    return L


def _missing(missing: Sequence[str]) -> list[str]:
    if not missing:
        return []
    return ["", f"**Missing: {len(missing)} planned runs or evaluations did not finish** "
                "(rerun the command to continue): " + ", ".join(f"`{m}`" for m in missing[:20])
            + (" ..." if len(missing) > 20 else "")]


def render(report: Mapping[str, Any]) -> str:
    """The comparison section (between :data:`BEGIN` and :data:`END`)."""
    meta, thr = report["meta"], report["threshold"]
    algos = report["algos"]
    L = [BEGIN, "## Learning efficiency and tracking: Eg-ac vs DDPG vs SAC", "",
         "Written by `benchmarks/learning_efficiency.py` from the runs themselves; rerun it "
         "rather than edit this section (it is replaced between its markers). All numbers, "
         f"with every run's, are in `{meta['json']}`.", ""]
    L += _header(meta, thr, f"{_seeds(meta['seeds'])} per algorithm")
    L += _missing(report["missing"])
    L += ["", "### The paper's claims", ""]
    L += markdown_table(["claim", "paper", "egac", "reproduces?"],
                [[c["claim"], c["paper"], c["egac"], c["reproduces"]]
                 for c in report["claims"]])
    L += ["", "\"reproduces?\" is computed from the 95% intervals: \"≤ x\" / \"< x\" is *yes* "
              "when the whole interval lies below x and *no* when it lies at or above it "
              "(\"> x\" the mirror image); \"≈ p\" is *yes* when the interval lies inside "
              f"[p/{APPROX_BAND}, {APPROX_BAND}·p] and *no* when it misses that band; "
              "otherwise *inconclusive*. A censored lower bound never decides a verdict it "
              "could overturn (*inconclusive (censored)*). Tracking errors are the "
              "steady-state errors (`egac.evaluate`'s `steady_state_fraction`, by default "
              "the last half of the rollout); the mean errors are below. Not assessed here: "
              "when the critic loss peaks (Fig. 11, \"21.4% faster\") and the single-step "
              "computation time (Fig. 20, measured on another CPU)."]

    L += ["", "### Per algorithm", ""]
    order = [a for a in ALGOS if a in algos]
    learn_cols = ["steps", "wall_time", "episodes", "critic_loss", "training_time_s",
                  "steps_per_second"]
    track_cols = ["exp1_mean_error", "exp1_steady_state_error", "exp2_mean_error",
                  "exp2_steady_state_error"]
    for cols in (learn_cols, track_cols):
        L += markdown_table(["algo", "runs", *(METRICS[c][0] for c in cols)],
                    [[a, str(max((s.get("runs", 0) for s in algos[a].values()), default=0)),
                      *(_fmt_est(algos[a].get(c), METRICS[c][1]) for c in cols)]
                     for a in order])
        L += [""]

    ratios = report["ratios"]
    dens = [d for d in ("ddpg", "sac") if any(r["denominator"] == d for r in ratios)]
    if dens:
        L += ["### Ratios", ""]
        L += markdown_table(["quantity", *(f"Eg-ac / {d.upper()}" for d in dens)],
                    [[METRICS[m][0], *(_fmt_est(_ratio_row(ratios, m, d), "ratio")
                                       for d in dens)]
                     for m in RATIO_METRICS])
        L += [""]

    L += [END]
    return "\n".join(L) + "\n"


def render_ablations(report: Mapping[str, Any]) -> str:
    """The ablation section (between :data:`ABL_BEGIN` and :data:`ABL_END`)."""
    meta, thr = report["meta"], report["threshold"]
    L = [ABL_BEGIN, "## Eg-ac ablations: encourager gains, adoption-rate cap, cutoff", "",
         "Written by `benchmarks/learning_efficiency.py` from the runs themselves; rerun it "
         "rather than edit this section (it is replaced between its markers). All numbers, "
         f"with every run's, are in `{meta['json']}`. Each value is Eg-ac at the paper's "
         "settings with that one change; the paper-setting row is Eg-ac unchanged (the "
         "comparison's Eg-ac runs where it has the seed). \"steps vs paper setting\" is "
         "IQM(value) / IQM(paper setting) of the steps to the threshold.", ""]
    L += _header(meta, thr, f"{_seeds(meta['ablation_seeds'])} per ablation value")
    L += _missing(report["missing"])
    L += [""]
    for ab in report["ablations"]:
        L += [f"### Ablation: {ab['title']}", ""]
        cols = ["steps", "episodes", "final_return", "critic_loss", "exp1_steady_state_error",
                "exp2_steady_state_error"]
        rows = []
        for v in ab["values"]:
            st = v["stats"]
            runs = max((s.get("runs", 0) for s in st.values()), default=0)
            rows.append([v["label"] + (" (paper)" if v["paper_setting"] else ""), str(runs),
                         *(_fmt_est(st.get(c), METRICS[c][1]) for c in cols),
                         "—" if v["paper_setting"] else _fmt_est(
                             None if v["ratio_to_paper"] is None else
                             {**v["ratio_to_paper"], "iqm": v["ratio_to_paper"]["ratio"]},
                             "ratio")])
        L += markdown_table([ab["key"], "runs", *(METRICS[c][0] for c in cols),
                     "steps vs paper setting"], rows)
        L += [""]
    L += [ABL_END]
    return "\n".join(L) + "\n"


def _seeds(n: int) -> str:
    return f"{n} seeds (0-{n - 1})" if n > 1 else "1 seed (0)"


def _ratio_row(ratios: Sequence[dict], metric: str, den: str) -> dict | None:
    r = next((r for r in ratios if r["value"] == metric and r["denominator"] == den), None)
    return None if r is None else {**r, "iqm": r["ratio"]}


# ---------------------------------------------------------------------------------- CLI
def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=20_000, help="N, steps per run (setting 3)")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..S-1 per algorithm")
    p.add_argument("--algos", type=_names, default=",".join(ALGOS),
                   help="comma-separated (default: %(default)s)")
    p.add_argument("--ablations", default="theta_e,eta_cap,cutoff",
                   help=f"comma-separated of {', '.join(ABLATIONS)}, or none")
    p.add_argument("--ablation-seeds", type=int, default=5, help="seeds per ablation value")
    p.add_argument("--n-jobs", type=int, default=None,
                   help="parallel jobs (default: the usable cores)")
    p.add_argument("--launcher", choices=("local", "population"), default="local",
                   help="hydra/launcher for the training sweeps: local (joblib, one job per "
                        "core) or population (one process, members stacked)")
    p.add_argument("--max-members", type=int, default=None,
                   help="--launcher population: at most this many members per population "
                        "(default: the launcher's hydra.launcher.max_members)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="where the sweeps and evaluations live (default: %(default)s)")
    p.add_argument("--threshold", type=float, default=None,
                   help="return that counts as learned (default: measured, see the docstring)")
    p.add_argument("--threshold-fraction", type=float, default=0.9,
                   help="measured threshold: this fraction of the way from the random "
                        "policy's return to the encourager's (default: %(default)s)")
    p.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                   help="the Markdown file whose section is written (default: %(default)s)")
    p.add_argument("--json", type=Path, default=None,
                   help="the comparison's numbers (default: learning_efficiency.json beside "
                        "--results)")
    p.add_argument("--ablations-json", type=Path, default=None,
                   help="the ablations' numbers (default: learning_efficiency_ablations.json "
                        "beside --results)")
    p.add_argument("--extra-overrides", type=shlex.split, default=[],
                   help="Hydra overrides for every training job, e.g. 'env.compile=true'")
    p.add_argument("--eval-overrides", type=shlex.split, default=[],
                   help="overrides for python -m egac.evaluate, e.g. 'steps=400'")
    p.add_argument("--bootstrap-reps", type=int, default=10_000)
    p.add_argument("--dry-run", action="store_true",
                   help="print what would be trained and evaluated, change nothing")
    args = p.parse_args(argv)
    args.ablations = [] if args.ablations.strip() == "none" else _names(args.ablations)
    bad = [a for a in args.ablations if a not in ABLATIONS]
    if bad:
        p.error(f"--ablations: unknown {', '.join(bad)}; choose from "
                f"{', '.join(ABLATIONS)} or none")
    bad = [a for a in args.algos if a not in ALGOS]
    if bad or not args.algos:
        p.error(f"--algos: unknown {', '.join(bad) or '(none given)'}; choose from "
                f"{', '.join(ALGOS)}")
    for name in ("steps", "seeds", "ablation_seeds", "bootstrap_reps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    if args.n_jobs is None:
        args.n_jobs = provenance.usable_cores()
    if args.n_jobs < 1:
        p.error(f"--n-jobs: must be >= 1, got {args.n_jobs}")
    if args.max_members is not None and args.max_members < 1:
        p.error(f"--max-members: must be >= 1, got {args.max_members}")
    if args.max_members is not None and args.launcher != "population":
        p.error("--max-members: only with --launcher population")
    # The script owns these keys; the same key twice would make a run's budget ambiguous.
    owned = {"seed", "train.total_steps", "algo", "hydra"}
    for o in args.extra_overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key in owned or key.startswith("hydra") or any(
                key == ABL_KEY for ABL_KEY in _ablation_keys(args.ablations)):
            p.error(f"--extra-overrides: {o!r} sets a key the script chooses itself "
                    "(use --steps, --seeds, --algos or --ablations)")
    args.out = args.out.resolve()
    args.results = args.results.resolve()
    args.json = (args.json or args.results.parent / "learning_efficiency.json").resolve()
    args.ablations_json = (args.ablations_json or args.results.parent
                           / "learning_efficiency_ablations.json").resolve()
    return args


def _ablation_keys(names: Sequence[str]) -> list[str]:
    return [k for n in names for k, _ in preset_values(ABLATIONS[n].preset)]


def analyse(sweeps: list[Sweep], args: argparse.Namespace, thr: Mapping[str, Any],
            argv: Sequence[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every number of the two reports, (comparison, ablations); :func:`render` and
    :func:`render_ablations` show them."""
    compare = sweeps[0]
    evals = {exp: evaluated(args.out, exp, args.eval_overrides) for exp in EXPERIMENTS}
    frames: dict[str, pd.DataFrame] = {}
    for sweep in sweeps:
        frames[sweep.name] = per_run_metrics(args.out / "sweeps" / sweep.name,
                                             sorted(set(sweep.runs.values())),
                                             thr["threshold"], evals, args.steps)
    cmp_runs = frames["compare"]
    algo_stats = summarize(cmp_runs, "algo", args.bootstrap_reps)
    ratios, ratio_map = [], {}
    for metric in RATIO_METRICS:
        for den in ("ddpg", "sac"):
            r = ratio_of(cmp_runs, "egac", den, metric, "algo", args.bootstrap_reps,
                         algo_stats)
            if r is not None:
                ratios.append(r)
                ratio_map[(metric, den)] = r

    ablations = []
    all_rows = [cmp_runs.assign(sweep="compare", variant=cmp_runs["algo"])]
    for sweep in sweeps[1:]:
        runs = ablation_runs(sweep, compare)
        label_of = {provenance.relative_path(p): v.label for (v, _), p in runs.items()}
        per_run = pd.concat([frames[sweep.name].assign(sweep=sweep.name),
                             cmp_runs.assign(sweep="compare")], ignore_index=True)
        per_run["variant"] = per_run["path"].map(label_of.get)
        per_run = per_run[per_run["variant"].notna()].copy()
        # Its own runs and the paper-setting rows it takes from the comparison.
        all_rows.append(per_run.assign(ablation=sweep.name))
        stats = summarize(per_run, "variant", args.bootstrap_reps) if len(per_run) else {}
        paper = next((v.label for v in sweep.variants if v.paper_setting), None)
        values = []
        for v in sweep.variants:
            r = (ratio_of(per_run, v.label, paper, "steps", "variant", args.bootstrap_reps,
                          stats) if paper and v.label != paper else None)
            values.append({"label": v.label, "overrides": v.overrides(),
                           "paper_setting": v.paper_setting, "stats": stats.get(v.label, {}),
                           "ratio_to_paper": r})
        ablations.append({"name": sweep.name, "title": sweep.title,
                          "key": " / ".join(f"`{k}`" for k in sweep.keys), "values": values})

    def missing_of(group: Sequence[Sweep]) -> list[str]:
        missing = []
        for sweep in group:
            runs = ablation_runs(sweep, compare) if sweep is not compare else sweep.runs
            for v in sweep.variants:
                for s in sweep.seeds:
                    if (v, s) not in runs:
                        missing.append(f"{sweep.name}: {v.label}, seed={s}")
                        continue
                    ckpt = final_checkpoint(runs[(v, s)], args.steps).resolve()
                    missing += [f"{sweep.name}: {v.label}, seed={s} ({exp})"
                                for exp in EXPERIMENTS if ckpt not in evals[exp]]
        return list(dict.fromkeys(missing))

    meta = {
        "command": shlex.join(["python", "benchmarks/learning_efficiency.py", *argv]),
        "machine": provenance.machine_summary(),
        "code": provenance.code_version() or "unknown (not a git checkout)",
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "steps": args.steps, "seeds": args.seeds, "algos": args.algos,
        "ablations": args.ablations, "ablation_seeds": args.ablation_seeds,
        "n_jobs": args.n_jobs, "launcher": args.launcher,
        "extra_overrides": args.extra_overrides,
        "eval_overrides": args.eval_overrides, "bootstrap_reps": args.bootstrap_reps,
        "out": provenance.relative_path(args.out),
    }
    comparison = {"meta": {**meta, "json": provenance.relative_path(args.json)},
                  "threshold": dict(thr),
                  "algos": algo_stats, "ratios": ratios,
                  "claims": assess(algo_stats, ratio_map), "missing": missing_of(sweeps[:1]),
                  "runs": all_rows[0].to_dict("records")}
    ablation_rows = all_rows[1:] or [pd.DataFrame(columns=[*all_rows[0].columns, "ablation"])]
    ablation = {"meta": {**meta, "json": provenance.relative_path(args.ablations_json)},
                "threshold": dict(thr), "ablations": ablations,
                "missing": missing_of(sweeps[1:]),
                "runs": pd.concat(ablation_rows, ignore_index=True).to_dict("records")}
    return comparison, ablation


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg, tree, exclude_defaults = compose_egac(args)
    sweeps = make_sweeps(args, tree)
    thr = choose_threshold(args, cfg)
    print(f"threshold: return >= {thr['threshold']:.4g} ({thr['source']}; random "
          f"{thr['random_return']:.4g}, encourager {thr['encourager_return']:.4g}, fraction "
          f"{thr['fraction']:g}; {100 * thr['random_groups_at_threshold']:.0f}% of random "
          "groups reach it)", flush=True)
    try:
        trained = train(sweeps, args, exclude_defaults)
    except ForeignRunsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finished = sorted({final_checkpoint(p, args.steps) for s in sweeps for p in s.runs.values()})
    evaluated_ok = evaluate(finished, args)
    if args.dry_run:
        return 0

    comparison, ablation = analyse(sweeps, args, thr, argv)
    reports = []
    # A section is written by the invocations that produce it, so that a run of the
    # ablations alone (--algos egac) leaves the comparison of every algorithm in place.
    if len(args.algos) > 1:
        reports.append((comparison, render(comparison), args.json, BEGIN, END))
    else:
        print(f"comparison section not written: --algos {','.join(args.algos)} compares "
              "nothing (name two or more algorithms)", flush=True)
    if args.ablations:
        reports.append((ablation, render_ablations(ablation), args.ablations_json,
                        ABL_BEGIN, ABL_END))
    for report, section, json_path, begin, end in reports:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(json_safe(report), indent=1, ensure_ascii=False) + "\n")
        write_section(args.results, section, begin, end)
        print(section)
        print(f"wrote {args.results} (section {begin}) and {json_path}", flush=True)
    return 0 if trained and evaluated_ok and not any(r["missing"] for r, *_ in reports) else 1

if __name__ == "__main__":
    sys.exit(main())
