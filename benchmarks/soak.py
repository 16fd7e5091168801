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
"""

from __future__ import annotations

import argparse
import json
import math
import os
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
from hypothesis import strategies as st
from omegaconf import DictConfig, ListConfig, OmegaConf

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
    write_section(path, "\n".join([begin, *lines, end]) + "\n", begin, end)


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
}
"""Out-of-range values of every key that has a range; :data:`NO_RANGE` lists the others."""

NO_RANGE = {"resume", "train.save_buffer", "train.progress_bar", "env.terminate_on_success",
            "env.compile", "algo.compile", "algo.cuda_graphs", "algo.name",
            "algo.target_entropy"}
"""Keys with no out-of-range value (flags, paths, any real number); still fuzzed for
non-finite and wrong-type values."""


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

    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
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
    return p.parse_args(argv)


MODES = {"env-steps": (run_env_steps, env_steps_lines),
         "config-fuzz": (run_config_fuzz, config_fuzz_lines)}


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
