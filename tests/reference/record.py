"""Record what the learners compute, as the reference later implementations must match.

``python tests/reference/record.py OUT.pt`` writes, for DDPG (with dropout), SAC (auto α)
and Eg-ac (guided, then past the cutoff), built with a fixed seed:

- ``updates``: the metrics of six updates on fixed batches and the whole learner state
  after them (networks, targets, optimiser moments) — the *update* reference;
- ``acts``: the actions of a sequence of ``act`` calls (warm-up, exploring, greedy) — the
  *acting* reference, which pins the order of the generators' draws;
- ``train``: a short run of the shared training loop (``egac.trainer``): every episode's
  return and the learner's final parameters — the *wiring* reference.

``reference_ec05839.pt`` beside this file was written by this script on commit 3131a4f
(the learners of ec05839, before the single-update rewrite), with the autograd +
``torch.optim.Adam`` update (``algo.compile=false``). tests/test_reference.py compares
the current learners with it. ``reference_ec05839.amd.pt`` is the same script on
3665594 (3131a4f and this script), run on an AMD EPYC Zen 1 (AVX2 only, 2026-12-17; run
again on a Zen 4 with AVX-512 on 2026-12-20, it wrote the same file bit for bit):
``PYTHONPATH=<that checkout> python tests/reference/record.py OUT.pt``, with the
checkout's ``conf`` linked as ``egac/conf`` so that its own configs load.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

import torch
from hydra import compose, initialize_config_module

from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.egac import EgAC, EgACConfig
from egac.algos.guide import ARCConfig
from egac.algos.sac import SAC, SACConfig
from egac.buffer import Batch
from egac.config import validate
from egac.trainer import Trainer

OBS, ACT, BOUND = 9, 3, 0.05
NETS: dict[str, Any] = dict(actor_hidden=[32, 32], critic_state_hidden=[32],
                            critic_action_hidden=[32], critic_joint_hidden=[32],
                            batch_size=32, learning_starts=32, buffer_size=1000, compile=False)
CASES: dict[str, tuple[type, type, dict[str, Any], list[int]]] = {
    "ddpg": (DDPG, DDPGConfig, {"dropout": 0.5}, [100] * 6),
    "sac": (SAC, SACConfig, {}, [100] * 6),
    "egac": (EgAC, EgACConfig, {"arc": ARCConfig(eta_cap=0.5, cutoff_step=103)},
             [100, 101, 102, 103, 104, 105]),
}
TRAIN = ["train.total_steps=1400", "train.log_interval=100", "train.checkpoint_interval=0",
         "train.progress_bar=false", "env.num_envs=2", "algo.learning_starts=1000",
         "algo.batch_size=32", "algo.compile=false", "algo.actor_hidden=[32,32]",
         "algo.critic_state_hidden=[32]", "algo.critic_action_hidden=[32]",
         "algo.critic_joint_hidden=[32]", "seed=3", "threads=1"]


def batch(seed: int, n: int = 32) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=0.1 * torch.randn(n, OBS, generator=g),
                 action=(torch.rand(n, ACT, generator=g) * 2 - 1) * BOUND,
                 reward=-torch.rand(n, generator=g),
                 next_obs=0.1 * torch.randn(n, OBS, generator=g),
                 terminated=(torch.rand(n, generator=g) < 0.3).float())


def flat(tree: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    """Every floating tensor of a nested state dict, by dotted name."""
    if isinstance(tree, torch.Tensor):
        return {prefix: tree.detach().clone()} if tree.is_floating_point() else {}
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in flat(sub, f"{prefix}.{key}").items()}
    return {}


def learner_state(learner: Any) -> dict[str, torch.Tensor]:
    inner = getattr(learner, "ddpg", learner)
    out: dict[str, torch.Tensor] = {}
    for name in ("actor", "critic", "actor_target", "critic_target"):
        net = getattr(inner, name, None)
        if net is not None:
            out |= {f"{name}.{k}": v.detach().clone() for k, v in net.state_dict().items()}
    for name in ("actor_opt", "critic_opt", "ent_coef_opt"):
        opt = getattr(inner, name, None)
        if opt is not None:
            # The state dict's format, torch.optim.Adam's, which both implementations write.
            for i, st in opt.state_dict()["state"].items():
                out |= {f"{name}.{i}.{k}": v.detach().clone() for k, v in st.items()
                        if k != "step"}
    if hasattr(inner, "log_ent_coef"):
        out["log_ent_coef"] = inner.log_ent_coef.detach().clone()
    return out


def make(algo: str) -> Any:
    cls, cfg_cls, kw, _ = CASES[algo]
    return cls(OBS, ACT, BOUND, cfg_cls(**NETS, **kw), seed=5)


def record_updates(algo: str) -> dict[str, Any]:
    learner = make(algo)
    torch.manual_seed(123)  # the global RNG that dropout draws from
    metrics = [{k: v.clone() for k, v in learner.update(batch(i), s).items()}
               for i, s in enumerate(CASES[algo][3])]
    return {"metrics": metrics, "state": learner_state(learner)}


def record_acts(algo: str) -> list[torch.Tensor]:
    learner = make(algo)
    obs = [0.1 * torch.randn(4, OBS, generator=torch.Generator().manual_seed(50 + i))
           for i in range(6)]
    calls = [(0, True), (10, True), (40, True), (41, True), (42, False), (200, True)]
    out = []
    for o, (step, explore) in zip(obs, calls, strict=True):
        out.append(learner.act(o, step, explore).clone())
        learner.on_episode_end(torch.tensor([False, True, False, False]))
    return out


def record_train(algo: str) -> dict[str, Any]:
    with initialize_config_module("egac.conf", version_base="1.3"):
        cfg = validate(compose("config", overrides=[f"+algo={algo}", *TRAIN]))
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run")
        trainer.train()
        import pandas as pd
        episodes = pd.read_csv(Path(tmp) / "run" / "episodes.csv")
    return {"episode_return": torch.tensor(episodes["return"].to_numpy()),
            "episode_length": torch.tensor(episodes["length"].to_numpy()),
            "state": flat(trainer.learner.state_dict(), "learner")}


def main(out: str) -> None:
    torch.set_num_threads(1)
    ref = {algo: {"updates": record_updates(algo), "acts": record_acts(algo),
                  "train": record_train(algo)} for algo in CASES}
    torch.save(ref, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1])
