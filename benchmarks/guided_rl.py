"""The guided-RL study (issue 13): learners and guides over seeds (README "Guides").

Trains ``--pairs`` (learner+guide; default the issue's set: DDPG, TD3, SAC, Eg-ac =
``ddpg+arc``, Eg-SAC = ``sac+arc``, Eg-TD3 = ``td3+arc``, and the residual, JSRL and demos
guides on DDPG) for seeds ``--first-seed`` .. ``--first-seed + --seeds - 1`` at ``--steps``
steps as real Hydra multiruns (guides with their own settings, as under ``--smoke``, in
multiruns of their own: a guide's keys are refused on the others' runs), through the
joblib launcher (``--launcher local``) or the population launcher; evaluates every final
policy on Exp. 1 and Exp. 2 (``python -m egac.evaluate``, as ``learning_efficiency.py``
does; ``--no-tracking`` skips it), and prints per learner+guide, as IQMs over seeds with
95% stratified-bootstrap intervals (:mod:`egac.analysis`):

- **steps to threshold** (the paper's measure, Fig. 7): env steps until a group of four
  training episodes first averages a return >= ``--threshold``; a run that never gets
  there is censored at its budget, and an IQM it carries weight in is a lower bound "≥".
  Training returns credit the guide while it acts;
- **steps acting alone**: from the step where the guide last influences an executed
  action (*guide stop*) until a group of four episodes that all *start* at or after it
  reaches the threshold (:func:`egac.analysis.steps_to_threshold_from`; censored at
  budget − stop). Guide stop: none 0; arc ``algo.arc.cutoff_step``; demos
  ``algo.demos.steps``; jsrl the first logged step with ``guide/jsrl_horizon`` = 0
  (resolution ``train.log_interval``; a run whose h never reaches 0 has no value and is
  counted in "guide on at end"); residual: n/a, its guide acts at every step;
- **guide steps** (the guide budget): env steps whose executed action the guide
  influenced: none 0; arc the steps before the cutoff (every executed action there is a
  blend; the mean adoption rate η, ``guide/eta_mean``, is its own column); demos the
  logged ``guide/demo_transitions``; jsrl Σ ``guide/encourager_share`` × steps per log
  interval; residual every step;
- **final return**: mean return of the episodes ending in the last 10% of the budget;
- **tracking error**, mean and steady-state, of the final deterministic policy on Exp. 1
  (spiral, wind sway) and Exp. 2 (planar arc);

and the ratios of every IQM to DDPG's (``ddpg+none``) and to Eg-ac's (``ddpg+arc``) with
95% intervals. ``--json`` holds every number and every run's; ``--markdown FILE`` writes a
section for RESULTS.md (between ``<!-- guided-rl:begin -->`` and ``<!-- guided-rl:end -->``).

The study runs in parts that add to one ``--out`` (default ``runs/guided_rl``)::

    <out>/<learner>+<guide>/seed_<s>/   one run (ddpg+arc, seed_3); a part adds seeds
    <out>/eval/<exp1|exp2>/<batch>/     python -m egac.evaluate batches
    <out>/incomplete/<time>/...         unfinished runs, moved aside before retraining

    python benchmarks/guided_rl.py --first-seed 0 --seeds 3        # part 1 (seeds 0-2)
    python benchmarks/guided_rl.py --first-seed 3 --seeds 3        # part 2 (seeds 3-5)
    python benchmarks/guided_rl.py --analyse-only runs/guided_rl   # all finished runs
    python benchmarks/guided_rl.py --smoke                         # tiny budgets, minutes
    python benchmarks/guided_rl.py --dry-run                       # print the plan only

A run counts as finished when it holds its final checkpoint; finished runs are never
trained again, so rerunning a part continues it. ``--analyse-only ROOT [ROOT ...]`` trains
nothing and analyses every finished run under the roots (the same learner+guide from
several roots pooled; an unfinished run is skipped, saying so); it evaluates the tracking of
checkpoints not yet evaluated unless ``--no-tracking``; ``--max-seeds N`` keeps each
learner+guide's N lowest seeds (roots pooled from other studies may hold more). Do not
run two parts on one ``--out`` at the same time.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import shlex
import shutil
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from egac import analysis, provenance
from egac.algos.guided import GUIDES
from egac.checkpoint import checkpoint_path
from egac.report import json_safe, markdown_table, write_section

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # the sibling script's evaluation helpers (as bench_sweep's)
    sys.path.insert(0, str(HERE))
import learning_efficiency as le  # noqa: E402

BEGIN, END = "<!-- guided-rl:begin -->", "<!-- guided-rl:end -->"
LEARNERS = ("ddpg", "td3", "sac")
PAIRS = ("ddpg+none", "td3+none", "sac+none", "ddpg+arc", "sac+arc", "td3+arc",
         "ddpg+residual", "ddpg+jsrl", "ddpg+demos")
"""The issue's set (``+algo=ddpg guide=arc`` is ``+algo=egac`` bit for bit)."""
NAMES = {"ddpg+none": "DDPG", "td3+none": "TD3", "sac+none": "SAC", "ddpg+arc": "Eg-ac",
         "sac+arc": "Eg-SAC", "td3+arc": "Eg-TD3"}
REFERENCES = ("ddpg+none", "ddpg+arc")
"""The ratios' denominators: DDPG and Eg-ac."""
SMOKE = ["+experiment=smoke", "train.final_eval_episodes=0"]
"""The ``--smoke`` overrides: tiny networks and budgets (conf/experiment/smoke.yaml)."""
SMOKE_GUIDE = {"arc": ["algo.arc.cutoff_step=150"], "demos": ["algo.demos.steps=120"],
               "jsrl": ["algo.jsrl.h0=40", "algo.jsrl.window=4"]}
"""Per guide, with ``--smoke``: settings under which the guide acts within 200 steps."""
SMOKE_EVAL = ["steps=20"]
"""``--smoke``'s tracking episodes: 20 control steps."""
TAIL = 0.1
EXPERIMENTS = le.EXPERIMENTS
MEASURES = {  # column -> (heading, number kind, can be censored)
    "steps": ("steps to threshold", "count", True),
    "steps_alone": ("steps acting alone", "count", True),
    "guide_steps": ("guide steps", "count", False),
    "final_return": ("final-10% return", "return", False),
    "exp1_mean_error": ("Exp. 1 mean error [m]", "error", False),
    "exp1_steady_state_error": ("Exp. 1 steady-state error [m]", "error", False),
    "exp2_mean_error": ("Exp. 2 mean error [m]", "error", False),
    "exp2_steady_state_error": ("Exp. 2 steady-state error [m]", "error", False),
}
RUN_COLUMNS = ["label", "name", "algo", "guide", "seed", "path", "total_steps", "steps",
               "censored", "guide_stop", "steps_alone", "censored_alone", "alone_note",
               "guide_steps", "eta_mean", "final_return", "episodes",
               *(f"{e}_{k}" for e in EXPERIMENTS for k in ("mean_error", "steady_state_error"))]


def default_threshold() -> float:
    """The threshold learning_efficiency.py measured for the same task, else Eg-ac's
    paper-setting value of RESULTS.md."""
    path = HERE / "learning_efficiency.json"
    if path.exists():
        return float(json.loads(path.read_text())["threshold"]["threshold"])
    return -8.492


def parse_pairs(text: str) -> list[tuple[str, str]]:
    """``ddpg+none,sac+arc`` -> ``[("ddpg", "none"), ("sac", "arc")]`` (ValueError naming
    a bad one)."""
    out = []
    for item in (x.strip() for x in text.split(",") if x.strip()):
        algo, _, guide = item.partition("+")
        if algo not in LEARNERS or guide not in GUIDES:
            raise ValueError(f"{item!r}: a pair is <{'|'.join(LEARNERS)}>+<{'|'.join(GUIDES)}>")
        out.append((algo, guide))
    return list(dict.fromkeys(out))


# ------------------------------------------------------------------------------ runs
def run_dir(out: Path, algo: str, guide: str, seed: int) -> Path:
    return out / f"{algo}+{guide}" / f"seed_{seed}"


def label_of(algo: str, guide: Any) -> tuple[str, str]:
    """(label, guide) of a run from its recorded ``algo.name`` and ``algo.guide``:
    ``+algo=egac`` runs pool with ``ddpg+arc`` (the same run bit for bit), whatever its
    record says of the guide."""
    if algo == "egac":
        return "ddpg+arc", "arc"
    guide = str(guide) if str(guide) in GUIDES else "none"
    return f"{algo}+{guide}", guide


def finished(path: Path) -> bool:
    """The run holds the checkpoint of its own budget (``train.total_steps``)."""
    steps = (analysis.run_config(path).get("train") or {}).get("total_steps")
    return steps is not None and checkpoint_path(path, int(steps)).is_file()


def pending_seeds(args: argparse.Namespace, stamp: str) -> dict[tuple[str, str], list[int]]:
    """Per pair, the seeds of this part not finished under ``--out``; an unfinished run
    dir is moved to ``<out>/incomplete/<stamp>/`` (with ``--dry-run``: only said). A run
    of another budget stops the script: one ``--out`` holds one N."""
    todo = {}
    for algo, guide in args.pairs:
        todo[(algo, guide)] = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            path = run_dir(args.out, algo, guide, seed)
            if not path.exists():
                todo[(algo, guide)].append(seed)
                continue
            steps = (analysis.run_config(path).get("train") or {}).get("total_steps")
            if steps is not None and int(steps) != args.steps:
                raise SystemExit(f"{path}: trained with train.total_steps={steps}, not "
                                 f"{args.steps}: use another --out for another budget")
            if finished(path):
                continue
            dest = args.out / "incomplete" / stamp / path.relative_to(args.out)
            print(f"{'would move' if args.dry_run else 'moving'} unfinished run {path} to "
                  f"{dest}", flush=True)
            if not args.dry_run:
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(path), dest)
            todo[(algo, guide)].append(seed)
    return todo


def multiruns(args: argparse.Namespace, todo: Mapping[tuple[str, str], list[int]]
              ) -> list[list[str]]:
    """The ``python -m egac.train -m`` command lines of the pending runs, each run in
    ``<out>/<learner>+<guide>/seed_<s>``: one per guide and set of pending seeds, except
    that guides with the same learners and seeds share one where no guide-specific
    override is given (not ``--smoke``), so the launcher keeps every core busy across
    guides (``+algo=ddpg guide=residual,jsrl,demos``)."""
    by_guide: dict[tuple[str, tuple[int, ...]], list[str]] = {}
    for (algo, guide), seeds in todo.items():
        if seeds:
            by_guide.setdefault((guide, tuple(seeds)), []).append(algo)
    groups: dict[tuple[tuple[str, ...], tuple[int, ...], str], list[str]] = {}
    for (guide, seeds), algos in by_guide.items():
        algos = sorted(algos, key=LEARNERS.index)
        groups.setdefault((tuple(algos), seeds, guide if args.smoke else ""), []).append(guide)
    cmds = []
    for (algos, seeds, _), guides in groups.items():
        cmd = [sys.executable, "-m", "egac.train", "-m", f"+algo={','.join(algos)}",
               f"guide={','.join(guides)}", f"seed={','.join(map(str, seeds))}",
               f"train.total_steps={args.steps}", "train.progress_bar=false",
               f"hydra.sweep.dir={le._quote(str(args.out))}",
               "hydra.sweep.subdir=${algo.name}+${algo.guide}/seed_${seed}"]
        jobs = len(algos) * len(guides) * len(seeds)
        if args.launcher == "local":
            cmd += ["hydra/launcher=local", f"hydra.launcher.n_jobs={min(args.n_jobs, jobs)}"]
        else:
            cmd += ["hydra/launcher=population", f"hydra.launcher.threads={args.n_jobs}"]
        if args.smoke:
            cmd += [*SMOKE, *SMOKE_GUIDE.get(guides[0], [])]
        cmds.append(cmd + list(args.extra))
    return cmds


def finished_runs(roots: Sequence[Path]) -> tuple[list[Path], list[str]]:
    """Every finished run dir under ``roots`` (below ``<learner>+<guide>/``), and a line
    for each one skipped."""
    runs, skipped = [], []
    for root in roots:
        for path in analysis.find_runs(root) if root.exists() else []:
            if "incomplete" in path.relative_to(root).parts:
                continue
            if finished(path):
                runs.append(path)
            else:
                skipped.append(f"{provenance.relative_path(path)}: no final checkpoint "
                               "(unfinished), skipped")
    return runs, skipped


def lowest_seeds(runs: Sequence[Path], n: int) -> tuple[list[Path], list[str]]:
    """Of each learner+guide's finished ``runs``, those of its ``n`` lowest seeds (so that
    pooled roots compare every pair on the same seeds), and a line for each left out."""
    by_label: dict[str, list[tuple[int, str, Path]]] = {}
    for path in runs:
        cfg = analysis.run_config(path)
        label, _ = label_of(cfg["algo"]["name"], cfg["algo"].get("guide"))
        by_label.setdefault(label, []).append((int(cfg["seed"]), str(path), path))
    keep, dropped = [], []
    for label, got in by_label.items():
        got.sort()
        keep += [p for *_, p in got[:n]]
        dropped += [f"{provenance.relative_path(p)}: {label} seed {s} beyond --max-seeds {n}"
                    for s, _, p in got[n:]]
    return sorted(keep), dropped


# ------------------------------------------------------------------------- measures
def guide_stop(guide: str, cfg: Mapping[str, Any], scalars: pd.DataFrame
               ) -> tuple[float, str]:
    """The step from which the guide no longer influences an executed action, and a note
    where it has none (module docstring). ``scalars``: the run's (step, tag, value)."""
    algo, budget = cfg.get("algo") or {}, float(cfg["train"]["total_steps"])
    if guide == "none":
        return 0.0, ""
    if guide == "residual":
        return math.nan, "n/a: the residual guide acts at every step"
    if guide == "arc":
        arc = algo.get("arc") or {}
        return (0.0 if float(arc.get("eta_cap", 0.3)) == 0.0
                else min(float(arc.get("cutoff_step", 3000)), budget)), ""
    if guide == "demos":
        return min(float((algo.get("demos") or {}).get("steps", 3000)), budget), ""
    if guide == "jsrl":
        if int((algo.get("jsrl") or {}).get("h0", 256)) == 0:
            return 0.0, ""
        h = scalars[scalars["tag"] == "guide/jsrl_horizon"].sort_values("step")
        off = h[h["value"] == 0]
        if off.empty:
            return math.nan, "guide on at end: h never reached 0"
        return float(off["step"].iloc[0]), ""
    raise ValueError(f"unknown guide {guide!r}")


def guide_budget(guide: str, stop: float, total: float, scalars: pd.DataFrame
                 ) -> tuple[float, float]:
    """(env steps whose executed action the guide influenced, arc's mean η before the
    cutoff or NaN): see the module docstring."""
    def tag(name: str) -> pd.DataFrame:
        return scalars[scalars["tag"] == name].sort_values("step")

    if guide == "none":
        return 0.0, math.nan
    if guide == "residual":
        return total, math.nan
    if guide == "arc":
        eta = tag("guide/eta_mean")
        eta = eta[eta["step"] <= stop]["value"]
        return stop, float(eta.mean()) if len(eta) else math.nan
    if guide == "demos":
        d = tag("guide/demo_transitions")
        return (float(d["value"].iloc[-1]) if len(d) else stop), math.nan
    if guide == "jsrl":
        s = tag("guide/encourager_share")
        dt = s["step"].diff().fillna(s["step"])
        return float((s["value"] * dt).sum()), math.nan
    raise ValueError(f"unknown guide {guide!r}")


def tracking(roots: Sequence[Path], eval_overrides: Sequence[str]) -> dict[str, dict]:
    """Per experiment, resolved checkpoint -> its ``egac.evaluate`` summary row, over the
    ``eval/`` batches of every root (learning_efficiency.py's bookkeeping)."""
    return {exp: {k: v for root in roots for k, v in le.evaluated(root, exp,
                                                                  eval_overrides).items()}
            for exp in EXPERIMENTS}


def evaluate_missing(runs: Sequence[Path], roots: Sequence[Path],
                     args: argparse.Namespace) -> bool:
    """Evaluate the final checkpoints not yet evaluated, each into its own root's
    ``eval/``; False when an evaluation failed."""
    ok = True
    for root in roots:
        mine = [p for p in runs if p.is_relative_to(root)]
        ckpts = [checkpoint_path(p, int(analysis.run_config(p)["train"]["total_steps"]))
                 for p in mine]
        ns = argparse.Namespace(out=root, eval_overrides=args.eval_overrides,
                                n_jobs=args.n_jobs, dry_run=args.dry_run)
        if ckpts:
            ok &= le.evaluate(ckpts, ns)
    return ok


def per_run(run_dirs: Sequence[Path], threshold: float,
            evals: Mapping[str, Mapping[Path, dict]]) -> pd.DataFrame:
    """One row per run: :data:`RUN_COLUMNS`."""
    if not run_dirs:
        return pd.DataFrame(columns=RUN_COLUMNS)
    parts = []
    for d in run_dirs:  # one SweepData over runs from any roots
        one = analysis.load(d)
        key = provenance.relative_path(d)
        parts.append(analysis.SweepData(d, *(t.assign(run=key) for t in
                                             (one.runs, one.scalars, one.episodes))))
    data = analysis.SweepData(provenance.ROOT, *(pd.concat([getattr(p, a) for p in parts],
                                                           ignore_index=True)
                                                 for a in ("runs", "scalars", "episodes")))
    reached = analysis.steps_to_threshold(data, threshold).set_index("run")
    final = analysis.final_returns(data, TAIL).set_index("run")["final_return"]
    summary = analysis.run_summary(data).set_index("run")
    info: dict[str, dict[str, Any]] = {}
    for r in data.runs.itertuples(index=False):
        cfg = analysis.run_config(Path(r.path))
        label, guide = label_of(r.algo, (cfg.get("algo") or {}).get("guide"))
        sc = data.scalars[data.scalars["run"] == r.run]
        stop, note = guide_stop(guide, cfg, sc)
        if math.isfinite(stop) and stop >= r.total_steps:
            stop, note = math.nan, "guide on at end: it acts for the whole budget"
        steps, eta = guide_budget(guide, stop if math.isfinite(stop) else float(r.total_steps),
                                  float(r.total_steps), sc)
        info[r.run] = {"label": label, "guide": guide, "stop": stop, "note": note,
                       "guide_steps": steps, "eta": eta}
    alone = analysis.steps_to_threshold_from(
        data, threshold, {k: v["stop"] for k, v in info.items()}).set_index("run")
    rows = []
    for r in data.runs.itertuples(index=False):
        i = info[r.run]
        label = i["label"]
        has_alone = r.run in alone.index
        row = {"label": label, "name": NAMES.get(label, label), "algo": r.algo,
               "guide": i["guide"], "seed": r.seed, "path": r.run,
               "total_steps": float(r.total_steps),
               "steps": float(reached.at[r.run, "steps"]),
               "censored": bool(reached.at[r.run, "censored"]), "guide_stop": i["stop"],
               "steps_alone": float(alone.at[r.run, "steps"]) if has_alone else math.nan,
               "censored_alone": bool(alone.at[r.run, "censored"]) if has_alone else False,
               "alone_note": i["note"], "guide_steps": i["guide_steps"], "eta_mean": i["eta"],
               "final_return": float(final.get(r.run, math.nan)),
               "episodes": float(summary.at[r.run, "episodes"])}
        ckpt = checkpoint_path(r.path, int(r.total_steps)).resolve()
        for exp in EXPERIMENTS:
            ev = evals.get(exp, {}).get(ckpt, {})
            for k in ("mean_error", "steady_state_error"):
                row[f"{exp}_{k}"] = float(ev.get(k, math.nan))
        rows.append(row)
    return pd.DataFrame(rows, columns=RUN_COLUMNS).sort_values(["label", "seed"],
                                                               ignore_index=True)


def _values(runs: pd.DataFrame, col: str) -> pd.DataFrame:
    """``label``, the value and ``censored`` of every run with a finite value of ``col``."""
    cens = {"steps": "censored", "steps_alone": "censored_alone"}.get(col)
    sub = runs.assign(censored=runs[cens] if cens else False)[["label", col, "censored"]]
    return sub[pd.to_numeric(sub[col], errors="coerce").notna()].astype({col: float})


def summarize(runs: pd.DataFrame, reps: int) -> dict[str, dict[str, dict]]:
    """``{label: {measure: aggregate row}}`` plus per label ``guide_stop`` (median),
    ``eta_mean`` (mean) and ``guide_on_at_end`` (runs whose guide never stopped)."""
    out: dict[str, dict[str, Any]] = {}
    for col in MEASURES:
        sub = _values(runs, col)
        if sub.empty:
            continue
        for row in analysis.aggregate(sub, col, by="label", reps=reps).to_dict("records"):
            out.setdefault(str(row.pop("label")), {})[col] = row
    for label, g in runs.groupby("label"):
        s = out.setdefault(str(label), {})
        s["runs"] = len(g)
        s["seeds"] = sorted(int(x) for x in g["seed"])
        s["guide_stop"] = float(g["guide_stop"].median())
        s["eta_mean"] = float(g["eta_mean"].mean())
        s["guide_on_at_end"] = int(g["alone_note"].str.startswith("guide on").sum())
        s["alone_note"] = next((n for n in g["alone_note"] if n), "")
    return out


def ratios(runs: pd.DataFrame, stats: Mapping[str, Mapping[str, Any]], reps: int
           ) -> list[dict[str, Any]]:
    """IQM(label) / IQM(reference) of every measure, for both references present."""
    out = []
    for den in REFERENCES:
        for col in MEASURES:
            sub = _values(runs, col)
            present = set(sub["label"])
            if den not in present:
                continue
            for num in sorted(present - {den}):
                if not stats[den][col]["iqm"]:
                    continue  # e.g. DDPG's guide steps: 0
                r = analysis.ratio(sub, num, den, col, by="label", reps=reps)
                r["censored_in_iqm_numerator"] = bool(stats[num][col]["censored_in_iqm"])
                r["censored_in_iqm_denominator"] = bool(stats[den][col]["censored_in_iqm"])
                if MEASURES[col][2]:  # fewer steps is faster
                    r["faster"] = analysis.verdict("below", 1.0, r)
                out.append(r)
    return out


# ------------------------------------------------------------------------- rendering
def _fmt(x: float, kind: str) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return {"count": f"{x:.0f}", "return": f"{x:.2f}", "error": f"{x:.4f}",
            "ratio": f"{x:.2f}"}[kind]


def _est(s: Mapping[str, Any] | None, kind: str, key: str = "iqm") -> str:
    if not s:
        return "—"
    # A censored IQM is a lower bound: so is a ratio over it, and a ratio under it an upper
    # bound; with both censored the ratio is bounded neither way.
    num = bool(s.get("censored_in_iqm") or s.get("censored_in_iqm_numerator"))
    den = bool(s.get("censored_in_iqm_denominator"))
    lb = {(True, False): "≥ ", (False, True): "≤ ", (True, True): "(both censored) "}.get(
        (num, den), "")
    return (f"{lb}{_fmt(s[key], kind)} [{_fmt(s['ci_low'], kind)}, "
            f"{_fmt(s['ci_high'], kind)}]")


def order(labels: Sequence[str]) -> list[str]:
    rank = {p: i for i, p in enumerate(PAIRS)}
    return sorted(labels, key=lambda x: (rank.get(x, len(rank)), x))


def render(report: Mapping[str, Any]) -> str:
    """The Markdown section (between :data:`BEGIN` and :data:`END`)."""
    meta, stats = report["meta"], report["summary"]
    labels = order(list(stats))
    L = [BEGIN, "## Guided RL: every guide on DDPG, TD3 and SAC (issue 13)", "",
         "Written by `benchmarks/guided_rl.py` from the runs themselves; rerun it (e.g. "
         "`--analyse-only`) rather than edit this section. Every number, with every run's, "
         f"is in `{meta['json']}`. IQM over seeds [95% stratified-bootstrap interval]; "
         "\"≥\": censored runs carry weight in the IQM (a lower bound); in a ratio \"≤\" "
         "when they do in the denominator's.", "",
         f"- threshold: 4-episode mean return ≥ {report['threshold']:.4g}; budget N = "
         f"{', '.join(str(int(n)) for n in report['budgets'])} steps",
         f"- runs from {', '.join(f'`{r}`' for r in meta['roots'])}; code {meta['code']}; "
         f"{meta['machine']}; {meta['date']}",
         f"- command: `{meta['command']}`",
         "- steps acting alone: from the guide's stop step until a group of episodes all "
         "started at or after it reaches the threshold (arc: the cutoff; demos: the "
         "prefill; jsrl: the first logged h = 0; residual: n/a, it acts at every step)",
         "- guide steps: env steps whose executed action the guide influenced (arc: all "
         "steps before the cutoff, each a blend with mean adoption rate η; jsrl: the "
         "encourager's share of steps integrated; demos: the prefill)", ""]
    for s in report["skipped"]:
        L.append(f"- skipped: {s}")
    if report["skipped"]:
        L.append("")
    L += markdown_table(
        ["learner+guide", "seeds", "steps to threshold", "censored", "steps acting alone",
         "censored", "guide stop", "guide steps", "η mean", "final-10% return"],
        [[NAMES.get(lb, lb), str(stats[lb]["runs"]),
          _est(stats[lb].get("steps"), "count"),
          str(stats[lb].get("steps", {}).get("censored", "—")),
          (_est(stats[lb].get("steps_alone"), "count") if "steps_alone" in stats[lb]
           else stats[lb]["alone_note"] or "—")
          + (f" ({stats[lb]['guide_on_at_end']} on at end)"
             if stats[lb]["guide_on_at_end"] and "steps_alone" in stats[lb] else ""),
          str(stats[lb].get("steps_alone", {}).get("censored", "—")),
          _fmt(stats[lb]["guide_stop"], "count"),
          _fmt(stats[lb].get("guide_steps", {}).get("iqm", math.nan), "count"),
          "—" if not math.isfinite(stats[lb]["eta_mean"]) else f"{stats[lb]['eta_mean']:.3f}",
          _est(stats[lb].get("final_return"), "return")] for lb in labels])
    L += [""]
    track = [c for c in MEASURES if c.startswith("exp")]
    if any(c in stats[lb] for lb in labels for c in track):
        L += markdown_table(["learner+guide", *(MEASURES[c][0] for c in track)],
                            [[NAMES.get(lb, lb), *(_est(stats[lb].get(c), "error")
                                                   for c in track)] for lb in labels])
        L += [""]
    for den in REFERENCES:
        rows = [r for r in report["ratios"] if r["denominator"] == den]
        if not rows:
            continue
        cols = [c for c in MEASURES if any(r["value"] == c for r in rows)]
        L += [f"Ratios to {NAMES[den]} (IQM / IQM of `{den}`; steps: below 1 is faster)", ""]
        L += markdown_table(
            ["learner+guide", *(MEASURES[c][0] for c in cols)],
            [[NAMES.get(num, num), *(_est(next((r for r in rows if r["numerator"] == num
                                                and r["value"] == c), None), "ratio", "ratio")
                                     for c in cols)]
             for num in order(list({r["numerator"] for r in rows}))])
        L += [""]
    return "\n".join([*L, END]) + "\n"


# ------------------------------------------------------------------------------- CLI
def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", default=",".join(PAIRS),
                   help="learner+guide pairs to train (default: the issue's set, %(default)s)")
    p.add_argument("--first-seed", type=int, default=0, help="seeds K..K+S-1 (this part)")
    p.add_argument("--seeds", type=int, default=10, help="S, seeds in this part")
    p.add_argument("--steps", type=int, default=20_000, help="N (setting 3)")
    p.add_argument("--threshold", type=float, default=None,
                   help="default: learning_efficiency.json's measured threshold")
    p.add_argument("--launcher", choices=("local", "population"), default="local")
    p.add_argument("--n-jobs", type=int, default=provenance.usable_cores())
    p.add_argument("--out", type=Path, default=None,
                   help="the study's root (default <repo>/runs/guided_rl; "
                        "<repo>/runs/guided_rl_smoke with --smoke)")
    p.add_argument("--analyse-only", type=Path, nargs="+", default=None, metavar="ROOT",
                   help="train nothing: analyse every finished run under these roots")
    p.add_argument("--max-seeds", type=int, default=None, metavar="N",
                   help="analyse each learner+guide's N lowest seeds only (default: all)")
    p.add_argument("--no-tracking", action="store_true",
                   help="skip the Exp. 1 / Exp. 2 tracking evaluation")
    p.add_argument("--eval-overrides", type=shlex.split, default=None,
                   help="for python -m egac.evaluate (default none; steps=20 with --smoke)")
    p.add_argument("--json", type=Path, default=None, help="default <out>/guided_rl.json")
    p.add_argument("--markdown", type=Path, default=None,
                   help="write the section into this file (e.g. benchmarks/RESULTS.md)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replicates")
    p.add_argument("--smoke", action="store_true",
                   help="tiny networks and budgets (200 steps), at most two seeds, 20-step "
                        "tracking: checks the pipeline, its numbers mean nothing")
    p.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    p.add_argument("extra", nargs="*", help="more Hydra overrides for every training run")
    args = p.parse_args(argv)
    try:
        args.pairs = parse_pairs(args.pairs)
    except ValueError as e:
        p.error(f"--pairs: {e}")
    if args.smoke:
        args.seeds, args.steps = min(args.seeds, 2), 200
    if args.eval_overrides is None:
        args.eval_overrides = list(SMOKE_EVAL) if args.smoke else []
    if args.seeds < 1 or args.first_seed < 0:
        p.error("--seeds must be >= 1 and --first-seed >= 0")
    if args.max_seeds is not None and args.max_seeds < 1:
        p.error(f"--max-seeds must be >= 1, got {args.max_seeds}")
    args.out = (args.out or provenance.ROOT / "runs" / ("guided_rl_smoke" if args.smoke
                                                        else "guided_rl")).resolve()
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # for the jobs: one thread per core
    threshold = args.threshold if args.threshold is not None else default_threshold()
    cmds: list[list[str]] = []
    if args.analyse_only is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        cmds = multiruns(args, pending_seeds(args, stamp))
        for cmd in cmds:
            print(shlex.join(cmd), flush=True)
        if args.dry_run:
            return {"commands": cmds}
        for cmd in cmds:
            if not le.run_command(cmd, "train"):
                raise SystemExit(f"a multirun failed: {shlex.join(cmd)}")
        roots = [args.out]
    else:
        roots = [r.resolve() for r in args.analyse_only]
    run_dirs, skipped = finished_runs(roots)
    if args.max_seeds is not None:
        run_dirs, beyond = lowest_seeds(run_dirs, args.max_seeds)
        skipped += beyond
    for s in skipped:
        print(s, flush=True)
    if not args.no_tracking and run_dirs and not evaluate_missing(run_dirs, roots, args):
        print("warning: a tracking evaluation failed; its errors are missing", flush=True)
    evals = {} if args.no_tracking else tracking(roots, args.eval_overrides)
    runs = per_run(run_dirs, threshold, evals)
    stats = summarize(runs, args.reps)
    json_path = (args.json or roots[0] / "guided_rl.json").resolve()
    report = {
        "meta": {"command": shlex.join(["python", "benchmarks/guided_rl.py", *argv]),
                 "code": provenance.code_version() or "unknown (not a git checkout)",
                 "machine": provenance.machine_summary(),
                 "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                 "roots": [provenance.relative_path(r) for r in roots],
                 "json": provenance.relative_path(json_path), "smoke": args.smoke,
                 "eval_overrides": args.eval_overrides, "tracking": not args.no_tracking,
                 "bootstrap_reps": args.reps},
        "threshold": threshold, "budgets": sorted(set(runs["total_steps"].astype(float))),
        "commands": [shlex.join(["python", *c[1:]]).replace(
            str(args.out), provenance.relative_path(args.out)) for c in cmds],
        "skipped": skipped, "summary": stats, "ratios": ratios(runs, stats, args.reps),
        "runs": runs.to_dict(orient="records"),
    }
    section = render(report)
    print("\n" + section)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(json_safe(report), indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {provenance.relative_path(json_path)}", flush=True)
    if args.markdown:
        write_section(args.markdown, section, BEGIN, END)
        print(f"wrote {args.markdown} (section {BEGIN})", flush=True)
    return report


if __name__ == "__main__":
    main()
