"""Reliability soak tests (issue 14): long random runs that must never go wrong.

One subcommand per mode, each self-contained in its own functions; each prints a table,
``--json`` writes its figures, and its subsection of the ``## Reliability soak`` section of
``benchmarks/RESULTS.md`` is replaced between its own markers (:mod:`egac.report`).

- ``env-steps``: random env-steps of the default env under uniform, ±bound bang-bang,
  alternating and constant actions, with and without base sway; counts non-finite values
  in every output (observation, final observation, reward, error). Must be 0.
- ``config-fuzz``: hypothesis over the schema: for every key of every learner's config a
  non-finite, an out-of-range or a wrong-type value. Each case must be refused with one
  line starting with the key, and start no run: most cases are composed
  (:func:`egac.compose.compose`) and validated in process, a few go through the real CLI.

    python benchmarks/soak.py env-steps --steps 100000000 --num-envs 65536
    python benchmarks/soak.py config-fuzz --examples 500 --cli-cases 6
    python benchmarks/soak.py kill-resume --kills 20
    python benchmarks/soak.py checkpoint-damage --flips 2000 --cuts 500

- ``kill-resume``: one short training run (small networks, ``algo.compile=false``, a
  checkpoint every 100 steps, a buffer small enough to wrap) runs once uninterrupted, then
  again under ``kill -9`` at moments drawn from a seeded RNG, each kill followed by the same
  command with ``resume=<run dir>`` into the same run dir, until the last attempt runs to
  the end. Saving is left at its defaults: exact resume needs no opt-in. Kills are
  ``random`` (a uniform time into the process's life) or ``checkpoint`` (while a
  checkpoint's temporary file exists, i.e. during its write); where each landed is read
  off what the process left. At the end every learner, env, buffer and RNG tensor of each
  checkpoint both runs wrote must be ``torch.equal``, and ``episodes.csv`` identical except
  ``wall_time``.
- ``checkpoint-damage``: a real checkpoint with one byte flipped, or cut short, at seeded
  random offsets; every damaged copy must be refused, naming the file.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from hydra.errors import CompactHydraException
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st
from omegaconf import DictConfig, ListConfig, OmegaConf

from egac import provenance
from egac.checkpoint import (
    CHECKPOINT_DIR,
    checkpoint_step,
    latest_checkpoint,
    load_checkpoint,
)
from egac.compose import compose
from egac.config import ALGOS, ConfigError, composition_error, resolve_device, validate
from egac.report import json_safe, markdown_table, write_section
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.env import ARAEnv

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RESULTS = ROOT / "benchmarks" / "RESULTS.md"
SECTION_TITLE = "## Reliability soak (`soak.py`, issue 14)"


def write_subsection(path: Path, name: str, lines: list[str]) -> None:
    """Replace this mode's subsection (between its markers) under the soak section's title,
    adding the title once where the file has none."""
    if not path.exists() or SECTION_TITLE not in path.read_text():
        write_section(path, SECTION_TITLE + "\n", f"{SECTION_TITLE}\n", f"{SECTION_TITLE}\n")
    begin, end = f"<!-- soak-{name}:begin -->", f"<!-- soak-{name}:end -->"
    stamp = (f"_{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"{provenance.machine_summary()}, code {provenance.code_version()}._")
    write_section(path, "\n".join([begin, *lines, "", stamp, end]) + "\n", begin, end)


# ------------------------------------------------------------------------ env-steps
ACTION_KINDS = ("uniform", "bang_bang", "alternating", "constant")


def make_actions(kind: str, n: int, bound: float, device: torch.device,
                 gen: torch.Generator) -> Callable[[int], torch.Tensor]:
    """Action ``(n, 3)`` of step ``i`` for one action kind."""
    def draw() -> torch.Tensor:
        return torch.rand(n, 3, generator=gen, device=device)

    if kind == "uniform":
        return lambda i: (draw() * 2 - 1) * bound
    if kind == "bang_bang":
        return lambda i: torch.where(draw() < 0.5, -bound, bound)
    if kind == "alternating":
        # Full throw one way, then the other: the servo's hardest reversal every step.
        plus = torch.full((n, 3), bound, device=device)
        return lambda i: plus if i % 2 == 0 else -plus
    const = torch.where(draw() < 0.5, -bound, bound)  # pinned against the workspace's edge
    return lambda i: const


def soak_env_case(kind: str, sway: bool, steps: int, num_envs: int, device: torch.device,
                  seed: int) -> dict[str, Any]:
    """``steps`` env-steps (rounded up to whole batches) of one action kind; non-finite
    values are counted on the device and read once at the end."""
    env = ARAEnv(EnvConfig(num_envs=num_envs), TargetConfig(),
                 DisturbanceConfig(kind="base_sway" if sway else "none"), device=device,
                 seed=seed)
    env.check_finite = False  # the actions are finite by construction; no host sync
    gen = torch.Generator(device=device).manual_seed(seed)
    act = make_actions(kind, num_envs, env.action_bound, device, gen)
    batches = math.ceil(steps / num_envs)
    bad = torch.zeros((), dtype=torch.long, device=device)
    episodes = torch.zeros((), dtype=torch.long, device=device)
    t0 = time.perf_counter()
    for i in range(batches):
        out = env.step(act(i))
        for x in (out.obs, out.final_obs, out.reward, out.error):
            bad += (~torch.isfinite(x)).sum()
        episodes += out.done.sum()
    bad_n, episodes_n = int(bad), int(episodes)
    seconds = time.perf_counter() - t0
    return {"actions": kind, "base_sway": sway, "env_steps": batches * num_envs,
            "episodes": episodes_n, "non_finite": bad_n, "seconds": seconds}


def run_env_steps(args: argparse.Namespace) -> dict[str, Any]:
    device = resolve_device(args.device)
    torch.set_num_threads(args.threads)
    per_case = math.ceil(args.steps / (2 * len(ACTION_KINDS)))
    rows = [soak_env_case(kind, sway, per_case, args.num_envs, device, args.seed + k)
            for k, (sway, kind) in enumerate((s, a) for s in (False, True)
                                            for a in ACTION_KINDS)]
    total = sum(r["env_steps"] for r in rows)
    return {"mode": "env-steps", "device": str(device), "num_envs": args.num_envs,
            "env_steps": total, "non_finite": sum(r["non_finite"] for r in rows),
            "seconds": sum(r["seconds"] for r in rows), "cases": rows,
            "failed": sum(r["non_finite"] > 0 for r in rows)}


def env_steps_lines(res: dict[str, Any]) -> list[str]:
    rows = [(r["actions"], "yes" if r["base_sway"] else "no", f"{r['env_steps']:,}",
             f"{r['episodes']:,}", str(r["non_finite"]), f"{r['seconds']:.0f}")
            for r in res["cases"]]
    rows.append(("**all**", "", f"{res['env_steps']:,}", "", f"**{res['non_finite']}**",
                 f"{res['seconds']:.0f}"))
    return [f"### Random env-steps (`soak.py env-steps`): {res['env_steps']:,} steps, "
            f"{res['non_finite']} non-finite values",
            "",
            f"Default env (drift target), `num_envs={res['num_envs']}` on {res['device']}, "
            "eager; every observation, final observation, reward and error checked.",
            "",
            *markdown_table(("actions", "base sway", "env-steps", "episodes ended",
                             "non-finite values", "seconds"), rows)]


# ---------------------------------------------------------------------- config-fuzz
def _neg(strict: bool = True) -> st.SearchStrategy[float]:
    """Finite floats below 0 (``strict``) or at most 0."""
    return st.floats(max_value=0.0, exclude_max=strict, allow_nan=False, allow_infinity=False)


def _above(lo: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=lo, exclude_min=True, max_value=1e12, allow_nan=False)


def _ints_below(hi: int) -> st.SearchStrategy[int]:
    return st.integers(min_value=-10**9, max_value=hi - 1)


def _pair(bad: st.SearchStrategy[float]) -> st.SearchStrategy[list[float]]:
    return st.tuples(bad, bad).map(sorted).map(list)


_SHELL = st.one_of(_pair(st.floats(0.36, 10.0)), _pair(st.floats(-10.0, 0.05)))
_WORD = st.sampled_from(["wobble", "storm", "gpu", "x"])

OUT_OF_RANGE: dict[str, tuple[st.SearchStrategy[Any], tuple[str, ...]]] = {
    # key: (invalid values, overrides that make the key matter)
    "seed": (st.one_of(_ints_below(0), st.integers(2**32, 2**40)), ()),
    "threads": (_ints_below(0), ()),
    "device": (st.sampled_from(["gpu", "cuda:x", "tpu", "cpu0"]), ()),
    "train.total_steps": (_ints_below(1), ()),
    "train.updates_per_step": (st.one_of(_neg(False), _above(1000.0)), ()),
    "train.log_interval": (_ints_below(1), ()),
    "train.stats_window": (_ints_below(1), ()),
    "train.checkpoint_interval": (_ints_below(0), ()),
    "train.final_eval_episodes": (_ints_below(0), ()),
    "env.num_envs": (_ints_below(1), ()),
    "env.action_mode": (_WORD, ()),
    "env.action_bound": (_neg(False), ()),
    "env.control_dt": (_neg(False), ()),
    "env.substeps": (_ints_below(1), ()),
    "env.integrator": (_WORD, ()),
    "env.kind": (_WORD, ()),
    "env.success_threshold": (st.one_of(_neg(False), _above(0.7)), ()),
    "env.max_episode_steps": (_ints_below(1), ()),
    "env.dynamics.m2": (_neg(False), ()),
    "env.dynamics.r2": (st.one_of(_neg(False), _above(0.2)), ()),
    "env.dynamics.m3": (_neg(False), ()),
    "env.dynamics.r3": (st.one_of(_neg(False), _above(0.15)), ()),
    "env.dynamics.i1": (_neg(False), ()),
    "env.dynamics.gravity": (_neg(), ()),
    "env.dynamics.damping": (_neg(), ()),
    "env.servo.omega": (_neg(False), ()),
    "env.servo.zeta": (_neg(False), ()),
    "env.servo.torque_limit": (st.lists(_neg(False), min_size=3, max_size=3), ()),
    "target.kind": (_WORD, ()),
    "target.speed": (st.one_of(_neg(), _above(1.0)), ()),
    "target.radius_range": (_SHELL, ()),
    "target.azimuth_range": (_pair(st.floats(180.5, 1e6)), ()),
    "target.elevation_range": (_pair(st.floats(90.5, 1e6)), ()),
    "target.center": (st.lists(st.floats(0.5, 100.0), min_size=3, max_size=3),
                      ("target=spiral",)),
    "target.path_radius": (st.one_of(_neg(), st.floats(0.3, 100.0)), ("target=spiral",)),
    "target.pitch": (st.floats(0.4, 100.0), ("target=spiral",)),
    "target.arc_angle": (st.one_of(_neg(), _above(360.0)), ("target=planar_arc",)),
    "disturbance.kind": (_WORD, ()),
    "disturbance.amplitude": (st.lists(st.floats(0.36, 100.0), min_size=3, max_size=3), ()),
    "disturbance.frequency": (st.lists(st.one_of(_neg(False), st.floats(10.0, 1e6)),
                                       min_size=1, max_size=3), ("disturbance=base_sway",)),
    "algo.lr_actor": (st.one_of(_neg(False), _above(1.0)), ()),
    "algo.lr_critic": (st.one_of(_neg(False), _above(1.0)), ()),
    "algo.gamma": (st.one_of(_neg(), _above(1.0)), ()),
    "algo.tau": (st.one_of(_neg(False), _above(1.0)), ()),
    "algo.batch_size": (_ints_below(1), ()),
    "algo.buffer_size": (_ints_below(100), ()),
    "algo.learning_starts": (_ints_below(100), ()),
    "algo.actor_hidden": (st.lists(_ints_below(1), min_size=1, max_size=3), ()),
    "algo.critic_state_hidden": (st.lists(_ints_below(1), min_size=1, max_size=2), ()),
    "algo.critic_action_hidden": (st.lists(_ints_below(1), min_size=1, max_size=2), ()),
    "algo.critic_joint_hidden": (st.lists(_ints_below(1), min_size=1, max_size=2), ()),
    "algo.dropout": (st.one_of(_neg(), st.floats(1.0, 1e6)), ()),
    "algo.q_bound": (_neg(False), ()),
    "algo.obs_scale": (_neg(False), ()),
    "algo.noise": (_WORD, ()),
    "algo.precision": (_WORD, ()),
    "algo.noise_scale": (_neg(), ()),
    "algo.policy_delay": (_ints_below(1), ()),
    "algo.target_policy_noise": (_neg(), ()),
    "algo.target_noise_clip": (_neg(), ()),
    "algo.lr_ent_coef": (st.one_of(_neg(False), _above(1.0)), ()),
    "algo.ent_coef": (_neg(False), ()),
    "algo.ent_coef_init": (_neg(False), ()),
    "algo.encourager.theta_e": (st.lists(_neg(), min_size=2, max_size=2), ()),
    "algo.arc.eta_cap": (st.one_of(_neg(), _above(1.0)), ()),
    "algo.arc.cutoff_step": (_ints_below(0), ()),
    "algo.arc.schedule": (_WORD, ()),
    "algo.hrlp.mode": (_WORD, ()),
    "algo.hrlp.progress_gain": (_neg(), ()),
    "algo.hrlp.regress_gain": (_neg(), ()),
    "algo.hrlp.potential_scale": (_neg(), ()),
    # The guides' (egac/algos/guided.py): on a run without that guide the refusal is
    # "a key of guide=<name>", which names the key all the same.
    "algo.guide": (_WORD, ()),
    "algo.jsrl.h0": (_ints_below(0), ()),
    "algo.jsrl.stages": (_ints_below(1), ()),
    "algo.jsrl.window": (_ints_below(1), ()),
    "algo.jsrl.tolerance": (_neg(), ()),
    "algo.demos.steps": (_ints_below(0), ()),
}
"""Out-of-range values of every key that has a range; :data:`NO_RANGE` lists the others."""

NO_RANGE = {"resume", "train.save_buffer", "train.progress_bar", "env.terminate_on_success",
            "env.compile", "algo.compile", "algo.cuda_graphs", "algo.name",
            "algo.target_entropy", "env.id", "algo.residual.random_warmup", "flush_denormal",
            "retain_heap"}
"""Keys with no out-of-range value (flags, paths, any real number; ``env.id``, a gymnasium
id read only with ``env=gym``); still fuzzed for non-finite and wrong-type values."""


def schema_leaves(node: DictConfig, prefix: str = "") -> dict[str, Any]:
    """Every leaf key of a composed config (a list is one leaf) with its value."""
    out: dict[str, Any] = {}
    for key in node:
        dotted = f"{prefix}.{key}" if prefix else str(key)
        child = None if OmegaConf.is_missing(node, key) else node[key]
        if isinstance(child, DictConfig):
            out.update(schema_leaves(child, dotted))
        else:
            out[dotted] = (OmegaConf.to_container(child) if isinstance(child, ListConfig)
                           else child)
    return out


LEAVES = {name: schema_leaves(compose([f"+algo={name}"])) for name in sorted(ALGOS)}


def _fmt(v: Any) -> str:
    """A value as Hydra's override grammar writes it."""
    if isinstance(v, list):
        return "[" + ",".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    return str(v)


@st.composite
def bad_cases(draw: st.DrawFn) -> tuple[str, str, str, list[str]]:
    """``(algo, kind, key, overrides)``: one bad value for one key of one learner."""
    algo = draw(st.sampled_from(sorted(ALGOS)))
    leaves = LEAVES[algo]
    key = draw(st.sampled_from(sorted(leaves)))
    default = leaves[key]
    kinds = ["wrong_type"]
    if isinstance(default, float) or (isinstance(default, list) and default
                                      and isinstance(default[0], float)):
        kinds.append("non_finite")
    if key in OUT_OF_RANGE:
        kinds.append("out_of_range")
    kind = draw(st.sampled_from(kinds))
    extra: tuple[str, ...] = ()
    if kind == "non_finite":
        bad = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        if isinstance(default, list):
            i = draw(st.integers(0, len(default) - 1))
            value: Any = [bad if j == i else x for j, x in enumerate(default)]
        else:
            value = bad
    elif kind == "out_of_range":
        strategy, extra = OUT_OF_RANGE[key]
        value = draw(strategy)
    else:
        # A string where a number, flag or list is expected; a list where a string is.
        value = [1, 2] if isinstance(default, str) or default is None else "abc"
    return algo, kind, key, [f"+algo={algo}", *extra, f"{key}={_fmt(value)}"]


def refusal(overrides: Sequence[str]) -> str | None:
    """The one-line refusal of a config, or None where it is accepted."""
    try:
        validate(compose(list(overrides)))
    except CompactHydraException as e:
        return str(composition_error(e))
    except ConfigError as e:
        return str(e)
    return None


def judge(key: str, message: str | None) -> str:
    """``ok``, or what is wrong with the refusal of a bad value of ``key``."""
    if message is None:
        return "accepted"
    if "\n" in message:
        return "several lines"
    # A wrong value may be refused by a check across keys that names the other key
    # (algo.batch_size > algo.buffer_size); it must still name one of the algo's keys.
    head = message.split(":", 1)[0]
    if head == key or (key.startswith("algo.") and head.startswith("algo.")):
        return "ok"
    return f"names {head!r}"


def fuzz_in_process(examples: int, seed: int) -> list[dict[str, Any]]:
    cases: list[dict[str, Any]] = []

    # Seeded by --seed: the same cases for the same seed (CI runs a fixed sample; a soak
    # explores more with other seeds).
    @hypothesis_seed(seed)
    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(case=bad_cases())
    def one(case: tuple[str, str, str, list[str]]) -> None:
        algo, kind, key, overrides = case
        message = refusal(overrides)
        cases.append({"algo": algo, "kind": kind, "key": key, "overrides": overrides,
                      "message": message, "verdict": judge(key, message)})

    torch.manual_seed(seed)
    one()
    return cases


CLI_CASES = [
    ["+algo=ddpg", "train.updates_per_step=inf"],
    ["+algo=egac", "algo.encourager.theta_e=[0.5,inf]"],
    ["+algo=ddpg", "target=spiral", "target.center=[1,0,0]"],
    ["+algo=sac", "algo.lr_actor=abc"],
    ["+algo=td3", "algo.nonexistent=1"],
    ["+algo=ddpg", "env.num_envs=0"],
]


def fuzz_cli(n: int) -> list[dict[str, Any]]:
    """The first ``n`` of :data:`CLI_CASES` through ``python -m egac.train``: exit 2, one
    stderr line naming the key, and nothing of a run written."""
    out = []
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for overrides in CLI_CASES[:n]:
        key = overrides[-1].split("=")[0]
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = Path(tmp) / "run"
            proc = subprocess.run([sys.executable, "-m", "egac.train", *overrides,
                                   f"hydra.run.dir={run_dir}"], cwd=tmp, env=env,
                                  capture_output=True, text=True, timeout=300)
            lines = proc.stderr.strip().splitlines()
            wrote = sorted(p.name for p in run_dir.iterdir()
                           if p.name != ".hydra" and not p.name.endswith(".log")
                           ) if run_dir.exists() else []
        ok = proc.returncode == 2 and len(lines) == 1 and f"{key}:" in lines[0] and not wrote
        out.append({"overrides": overrides, "returncode": proc.returncode,
                    "stderr": proc.stderr.strip(), "run_files": wrote,
                    "verdict": "ok" if ok else "bad"})
    return out


def run_config_fuzz(args: argparse.Namespace) -> dict[str, Any]:
    t0 = time.perf_counter()
    cases = fuzz_in_process(args.examples, args.seed)
    cli = fuzz_cli(args.cli_cases)
    by_kind = Counter(c["kind"] for c in cases)
    ok_kind = Counter(c["kind"] for c in cases if c["verdict"] == "ok")
    keys = {k for leaves in LEAVES.values() for k in leaves}
    return {"mode": "config-fuzz", "cases": len(cases),
            "ok": sum(ok_kind.values()), "by_kind": dict(by_kind), "ok_by_kind": dict(ok_kind),
            "keys": len(keys), "keys_hit": len({c["key"] for c in cases}),
            "failures": [c for c in cases if c["verdict"] != "ok"],
            "cli": cli, "cli_ok": sum(c["verdict"] == "ok" for c in cli),
            "failed": len(cases) - sum(ok_kind.values()) + sum(c["verdict"] != "ok" for c in cli),
            "seconds": time.perf_counter() - t0}


def config_fuzz_lines(res: dict[str, Any]) -> list[str]:
    rows = [(k, str(n), str(res["ok_by_kind"].get(k, 0))) for k, n in sorted(
        res["by_kind"].items())]
    rows.append(("**all** (in process)", str(res["cases"]), f"**{res['ok']}**"))
    rows.append(("real CLI (`python -m egac.train`)", str(len(res["cli"])),
                 f"**{res['cli_ok']}**"))
    lines = [f"### Config fuzzer (`soak.py config-fuzz`): {res['ok']}/{res['cases']} "
             f"in process and {res['cli_ok']}/{len(res['cli'])} through the CLI refused "
             "in one line naming the key",
             "",
             f"Hypothesis cases over {res['keys_hit']} of the {res['keys']} keys of the four "
             "learners' schemas (composed with `egac.compose.compose`, then "
             "`egac.config.validate`); a CLI case passes with exit 2, one stderr line "
             "naming the key and no run files.",
             "",
             *markdown_table(("bad value", "cases", "refused in one line naming the key"),
                             rows)]
    for f in res["failures"][:10]:
        lines.append(f"- not refused as it should be: `{' '.join(f['overrides'])}` "
                     f"({f['verdict']}: {f['message']!r})")
    return lines


# ----------------------------------------------------------------------- kill-resume
KILL_RESUME_SETTINGS = (
    "device=cpu", "threads=1", "train.progress_bar=false", "train.log_interval=50",
    "train.checkpoint_interval=100", "env.num_envs=2", "env.max_episode_steps=40",
    "algo.actor_hidden=[32,32,32]", "algo.critic_state_hidden=[32]",
    "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]",
    "algo.batch_size=32", "algo.learning_starts=64", "algo.buffer_size=500",
    "algo.compile=false", "train.final_eval_episodes=0",
)
"""Fast and still exercising everything a resume restores: two envs, a buffer that wraps
(500 rows), updates from step 64, a checkpoint every 100 steps. No final evaluation: the
kill windows are slices of the run's time after start-up, which should be training."""
_STEP_FILE = re.compile(r"step_\d+\.pt")
STARTED = "| algo="
"""In the "run dir ... | algo=..." log line: the trainer is built, the loop about to run."""


def add_kill_resume(p: argparse.ArgumentParser) -> None:
    p.add_argument("--kills", type=int, default=20, help="kill -9 count (default: %(default)s)")
    p.add_argument("--steps", type=int, default=3000, help="train.total_steps of the run")
    p.add_argument("--algo", default="ddpg", help="the learner (default: %(default)s)")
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


def _resume_point(run_dir: Path) -> tuple[Path | None, int]:
    """The run's last checkpoint (None before its first) and its step (0 without one)."""
    last = latest_checkpoint(run_dir) if (run_dir / CHECKPOINT_DIR).is_dir() else None
    return last, checkpoint_step(last) if last is not None else 0


def _kill_once(args: argparse.Namespace, rng: random.Random, run_dir: Path, log_path: Path,
               startup_s: float, train_s: float) -> dict[str, Any] | None:
    """Start (or resume) the run and kill it; None when it ended before the kill."""
    last, resumed_from = _resume_point(run_dir)
    if last is None and run_dir.exists():
        shutil.rmtree(run_dir)  # killed before its first checkpoint: nothing to resume
    if resumed_from >= args.steps:
        return None  # killed after its last checkpoint: the run is complete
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
        last, last_step = _resume_point(run_dir)
        # A kill that landed after the final checkpoint (in the run's shutdown) left a
        # complete run: a resume would only say "nothing left to train".
        final_resume = last_step < args.steps
        if final_resume:
            proc = _spawn(_train_cmd(args, run_dir, resume=last is not None), last_log)
            proc.wait()
            if proc.returncode != 0:
                raise SystemExit(f"final resume failed ({proc.returncode}):\n"
                                 f"{last_log.read_text()}")
        diffs = compare_runs(reference, run_dir)
        if args.dir is not None:
            shutil.copytree(root, args.dir / "soak-kill-resume-kept", dirs_exist_ok=True)
    landed = {k: sum(x["landed"] == k for x in kills)
              for k in ("start-up", "training loop", "checkpoint write")}
    return {
        "mode": "kill-resume", "algo": args.algo, "steps": args.steps, "seed": args.seed,
        "kills": len(kills), "kills_asked": args.kills, "landed": landed,
        "identical": not diffs, "differences": diffs[:20], "final_resume": final_resume,
        "reference_startup_s": round(startup_s, 2), "reference_train_s": round(train_s, 2),
        "wall_s": round(time.perf_counter() - t_start, 1), "kill_log": kills,
        "failed": bool(diffs),
    }


def kill_resume_lines(record: dict[str, Any]) -> list[str]:
    """The kill log as a table and the verdict, for the console and RESULTS.md."""
    lines = ["| kill | kind | at s | landed | resumed from step |", "|---:|---|---:|---|---:|"]
    for k in record["kill_log"]:
        step = "fresh" if k["resumed_from_step"] is None else k["resumed_from_step"]
        lines.append(f"| {k['kill']} | {k['kind']} | {k['at_s']:.2f} | {k['landed']} | {step} |")
    landed = ", ".join(f"{n} {k}" for k, n in record["landed"].items())
    verdict = "yes" if record["identical"] else "NO: " + "; ".join(record["differences"])
    lines += ["", f"Kill/resume: {record['kills']} `kill -9` ({landed}) on a "
              f"{record['steps']}-step {record['algo']} run with default saving, each followed "
              f"by `resume=`; bit-identical to the uninterrupted run: **{verdict}**; "
              f"{record['wall_s']} s.", "",
              f"`python benchmarks/soak.py --seed {record['seed']} kill-resume --kills "
              f"{record['kills_asked']}`"]
    return lines


# ---------------------------------------------------------------- checkpoint-damage
def run_checkpoint_damage(args: argparse.Namespace) -> dict[str, Any]:
    """Damage a real checkpoint (a short run's, buffer inside) at seeded random offsets —
    one flipped byte, or the file cut short — and load each damaged copy: every one must
    be refused (:class:`egac.checkpoint.CheckpointError` naming the file)."""
    from egac.checkpoint import CheckpointError
    from egac.compose import compose_config
    from egac.trainer import Trainer

    rng = random.Random(args.seed)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cfg = compose_config(["+algo=egac", "train.total_steps=1200", "train.progress_bar=false",
                              "train.final_eval_episodes=0", "algo.compile=false",
                              "algo.actor_hidden=[32,32]", "algo.critic_state_hidden=[32]",
                              "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]"])
        Trainer(cfg, run).train()
        source = latest_checkpoint(run)
        assert source is not None
        data = source.read_bytes()
        damaged = Path(tmp) / "damaged.pt"
        cases: list[tuple[str, int]] = [("flip", rng.randrange(len(data)))
                                        for _ in range(args.flips)]
        cases += [("cut", rng.randrange(len(data))) for _ in range(args.cuts)]
        missed: list[dict[str, Any]] = []
        named = 0
        for kind, at in cases:
            if kind == "flip":
                b = bytearray(data)
                b[at] ^= rng.randrange(1, 256)
                damaged.write_bytes(bytes(b))
            else:
                damaged.write_bytes(data[:at])
            try:
                load_checkpoint(damaged)
            except CheckpointError as e:
                named += damaged.name in str(e)
                continue
            missed.append({"kind": kind, "offset": at})
        intact = load_checkpoint(source)["meta"]["global_step"] == 1200
    return {"file_bytes": len(data), "flips": args.flips, "cuts": args.cuts,
            "detected": len(cases) - len(missed), "named": named, "missed": missed,
            "intact_loads": intact, "seconds": time.perf_counter() - t0,
            "failed": bool(missed) or not intact}


def checkpoint_damage_lines(res: dict[str, Any]) -> list[str]:
    n = res["flips"] + res["cuts"]
    return [
        f"### Checkpoint damage (`soak.py checkpoint-damage`): {res['detected']}/{n} damaged "
        "copies refused",
        "",
        f"Checkpoint damage: a {res['file_bytes']:,}-byte checkpoint of a 1 200-step Eg-ac "
        f"run (replay buffer inside), {res['flips']} single-byte flips and {res['cuts']} "
        f"truncations at seeded random offsets: **{res['detected']}/{n} refused** "
        f"({100 * res['detected'] / n:.1f}%), {res['named']} naming the file; the intact "
        f"file loads: {'yes' if res['intact_loads'] else 'NO'}; {res['seconds']:.0f} s.",
        "",
        "`python benchmarks/soak.py checkpoint-damage --flips 2000 --cuts 500`",
    ]


# ------------------------------------------------------------------------------ cli
def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                   help="Markdown file whose soak subsection is written (default: %(default)s)")
    p.add_argument("--no-results", action="store_true", help="write no Markdown")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.add_argument("--seed", type=int, default=0)
    sub = p.add_subparsers(dest="mode", required=True)
    e = sub.add_parser("env-steps", help="random env-steps, counting non-finite values")
    e.add_argument("--steps", type=int, default=100_000_000)
    e.add_argument("--num-envs", type=int, default=65_536)
    e.add_argument("--device", default="auto")
    e.add_argument("--threads", type=int, default=1)
    c = sub.add_parser("config-fuzz", help="hypothesis over the schema's bad values")
    c.add_argument("--examples", type=int, default=500)
    c.add_argument("--cli-cases", type=int, default=len(CLI_CASES))
    add_kill_resume(sub.add_parser("kill-resume", help="kill -9 + resume=, bit-identical"))
    d = sub.add_parser("checkpoint-damage", help="flipped bytes and truncations, all refused")
    d.add_argument("--flips", type=int, default=2000)
    d.add_argument("--cuts", type=int, default=500)
    return p.parse_args(argv)


MODES = {"env-steps": (run_env_steps, env_steps_lines),
         "config-fuzz": (run_config_fuzz, config_fuzz_lines),
         "kill-resume": (run_kill_resume, kill_resume_lines),
         "checkpoint-damage": (run_checkpoint_damage, checkpoint_damage_lines)}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    run, lines = MODES[args.mode]
    res = run(args)
    text = lines(res)
    print("\n".join(text))
    if args.json:
        args.json.write_text(json.dumps(json_safe(res), indent=1) + "\n")
    if not args.no_results:
        write_subsection(args.results, args.mode, text)
    return res


if __name__ == "__main__":
    result = main()
    sys.exit(1 if result["failed"] else 0)
