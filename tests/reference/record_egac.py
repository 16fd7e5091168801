"""Record what ``+algo=egac`` computes, exactly, as the reference for the guide refactor.

``python tests/reference/record_egac.py OUT.pt`` writes, for Eg-ac built from the Hydra
config (tiny networks, uncompiled updates):

- ``train``: for each of :data:`RUNS`, a short solo run of the shared training loop: every
  episode's return and length, the scalars of every log write (losses, ``guide/*``) and
  the learner's final state;
- ``population``: a population of the :data:`MEMBERS` Eg-ac configs (egac/population/):
  each member's episode returns and final state;
- ``updates`` and ``acts``: the Eg-ac case of ``record.py`` (six updates on fixed
  batches, a sequence of ``act`` calls).

``egac_6d4fc21.pt`` beside this file was written by this script on commit 6d4fc21, before
Eg-ac became DDPG + the ``arc`` guide of :mod:`egac.algos.guided`;
tests/test_guided.py asserts that the current code gives the same numbers bit for bit.
``egac_6d4fc21.amd.pt``: the same, on 1235388 (6d4fc21 and this script), run on an AMD
EPYC Zen 1 (AVX2 only, 2026-12-17), whose kernels round differently (tests/conftest.py
``NUMERICS``); run again on a Zen 4 with AVX-512 (2026-12-20), it wrote the same numbers
bit for bit.
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from egac.checkpoint import load_checkpoint
from egac.compose import compose_config
from egac.population import train_population
from egac.trainer import Callback, Trainer, float_tensors

HERE = Path(__file__).resolve().parent
BASE = ["device=cpu", "threads=1", "train.progress_bar=false", "train.total_steps=600",
        "train.log_interval=50", "train.checkpoint_interval=0", "env.max_episode_steps=40",
        "env.num_envs=2", "algo.actor_hidden=[32,32,32]", "algo.critic_state_hidden=[32]",
        "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]",
        "algo.batch_size=32", "algo.learning_starts=64", "algo.buffer_size=1000",
        "algo.compile=false", "train.final_eval_episodes=4"]
RUNS: dict[str, list[str]] = {
    "hard": ["seed=3", "algo.arc.cutoff_step=400"],
    "linear_potential": ["seed=5", "algo.arc.schedule=linear", "algo.arc.cutoff_step=500",
                         "algo.arc.eta_cap=0.5", "algo.hrlp.mode=potential",
                         "algo.noise=gaussian", "algo.noise_scale=0.01"],
}
MEMBERS = [["seed=1", "algo.arc.cutoff_step=300"],
           ["seed=2", "algo.arc.eta_cap=0.5", "algo.encourager.theta_e=[0.3,0.1]",
            "algo.hrlp.mode=asymmetric"]]


class Scalars(Callback):
    def __init__(self) -> None:
        self.rows: list[dict[str, float]] = []

    def on_log(self, trainer: Trainer, scalars: dict[str, float]) -> None:
        self.rows.append({k: v for k, v in scalars.items() if not k.startswith("time/")})


def _run_dir_record(run_dir: Path, state: dict[str, Any]) -> dict[str, Any]:
    episodes = pd.read_csv(run_dir / "episodes.csv")
    return {"episode_return": torch.tensor(episodes["return"].to_numpy()),
            "episode_length": torch.tensor(episodes["length"].to_numpy()),
            "state": dict(float_tensors(state, "learner"))}


def record_train(overrides: list[str]) -> dict[str, Any]:
    cfg = compose_config(["+algo=egac", *BASE, *overrides])
    with tempfile.TemporaryDirectory() as tmp:
        scalars = Scalars()
        trainer = Trainer(cfg, Path(tmp) / "run", callbacks=[scalars])
        trainer.train()
        out = _run_dir_record(Path(tmp) / "run", trainer.learner.state_dict())
    keys = sorted({k for row in scalars.rows for k in row})
    out["scalars"] = {k: torch.tensor([row.get(k, float("nan")) for row in scalars.rows],
                                      dtype=torch.float64) for k in keys}
    return out


def record_population() -> list[dict[str, Any]]:
    cfgs = [compose_config(["+algo=egac", *BASE, *m]) for m in MEMBERS]
    with tempfile.TemporaryDirectory() as tmp:
        dirs = [Path(tmp) / f"m{k}" for k in range(len(cfgs))]
        train_population(cfgs, dirs)
        out = []
        for d in dirs:
            state = load_checkpoint(d)["state"]["learner"]
            out.append(_run_dir_record(d, state))
    return out


def _record_module() -> Any:
    spec = importlib.util.spec_from_file_location("reference_record", HERE / "record.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["reference_record"] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["reference_record"]
    return module


def main(out: str) -> None:
    torch.set_num_threads(1)
    rec = _record_module()
    ref = {"train": {name: record_train(o) for name, o in RUNS.items()},
           "population": record_population(),
           "updates": rec.record_updates("egac"), "acts": rec.record_acts("egac")}
    torch.save(ref, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1])
