"""DDPG, SAC and Eg-ac each learn the ARA tracking task in a short budget, and beat a
uniform-random policy measured on the same evaluation episodes.

Each test trains with the real :class:`egac.trainer.Trainer` on a config composed by Hydra
from ``conf/`` (as ``python -m egac.train`` does), the learner's own defaults included
(dropout, warm-up, noise, Q bound, observation scale, entropy coefficient), then rolls
out the deterministic policy (``act(..., explore=False)``: no noise, no guide) for one
episode in each of ``EVAL_EPISODES`` envs of a fresh env with its own seed. The random
policy runs on the very same episodes (same env seed, same starts and targets).

What the tests change from a paper-scale run, and why it is fair:

- smaller networks (64 wide instead of 256, same layout: three actor layers, a critic with
  separate state and action branches joined by one layer): an update is ~10x cheaper on
  one CPU thread. ``benchmarks/learning_probe.py`` shows the 256-wide defaults learning in
  3000 steps too; that takes minutes per run, not seconds.
- ``env.max_episode_steps=64`` instead of 256: an episode that the learner has not
  solved stops after 64 steps, so a run sees more starts and targets for the same number
  of steps; the random policy is measured with the same limit.
- ``target=drift``, the training target, unchanged; one env, UTD 1, the paper's way.

The bar is set far below what the runs reach and far above what the random policy or a
broken learner reaches (numbers in each test), so a change that breaks learning fails
and one that shifts the numbers a little does not. All three together take well under
three minutes on two cores.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from egac.compose import compose_config
from egac.config import Config
from egac.rollout import (  # evaluation_env's episodes are held out (EVAL_SEED)
    Policy,
    deterministic_policy,
    evaluation_env,
    random_policy,
    rollout,
)
from egac.trainer import Trainer

EVAL_EPISODES = 64

BUDGET = [
    "device=cpu",
    "threads=1",
    "train.progress_bar=false",
    "train.checkpoint_interval=0",
    "train.log_interval=1000",
    "env.max_episode_steps=64",
    "algo.actor_hidden=[64,64,64]",
    "algo.critic_state_hidden=[64,64]",
    "algo.critic_action_hidden=[64,64]",
    "algo.critic_joint_hidden=[64]",
]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def make_config(algo: str, *overrides: str) -> Config:
    return compose_config([f"+algo={algo}", *BUDGET, *overrides])


def evaluate(policy: Policy, cfg: Config) -> dict[str, float]:
    """One episode in each of ``EVAL_EPISODES`` envs: success rate, mean length and mean
    tracking error at the episode's end."""
    episodes = rollout(policy, evaluation_env(cfg, EVAL_EPISODES))
    assert not episodes.returns.isnan().any()  # every env finished its episode
    s = episodes.summary()
    return {"success": s["success"], "length": s["length"], "error": s["error"]}


def train_and_compare(algo: str, tmp_path: Path, *overrides: str
                      ) -> tuple[dict[str, float], dict[str, float]]:
    """Train ``algo``; return the evaluation of its deterministic policy and of random."""
    cfg = make_config(algo, *overrides)
    trainer = Trainer(cfg, tmp_path)
    trainer.train()
    trained = evaluate(deterministic_policy(trainer.learner, trainer.global_step), cfg)
    random = evaluate(random_policy(cfg.env.action_bound), cfg)
    trained["compile_seconds"] = getattr(trainer.learner, "compile_seconds", None)
    print(f"\n{algo}: trained {trained}\n{' ' * len(algo)}  random  {random}")
    return trained, random


def assert_learned(trained: dict[str, float], random: dict[str, float]) -> None:
    assert trained["success"] >= random["success"] + 0.4, (trained, random)
    assert trained["error"] <= 0.5 * random["error"], (trained, random)


def test_ddpg_learns_to_reach_the_drifting_target(tmp_path: Path) -> None:
    # The eager update here, the compiled one (the default) for Eg-ac below.
    trained, random = train_and_compare("ddpg", tmp_path, "seed=0", "train.total_steps=3000",
                                        "algo.compile=false")
    assert_learned(trained, random)


def test_sac_learns_to_reach_the_drifting_target(tmp_path: Path) -> None:
    trained, random = train_and_compare("sac", tmp_path, "seed=0", "train.total_steps=3000",
                                        "algo.compile=false")
    assert_learned(trained, random)


def test_egac_learns_to_reach_the_drifting_target(tmp_path: Path) -> None:
    trained, random = train_and_compare("egac", tmp_path, "seed=0", "train.total_steps=3000")
    assert trained["compile_seconds"] is not None, "the compiled update fell back to eager"
    assert_learned(trained, random)


def test_td3_learns_to_reach_the_drifting_target(tmp_path: Path) -> None:
    trained, random = train_and_compare("td3", tmp_path, "seed=0", "train.total_steps=3000")
    assert trained["compile_seconds"] is not None, "the compiled update fell back to eager"
    assert_learned(trained, random)
