"""Training on a gymnasium env (``env=gym env.id=...``): run dir, seeding, final
observations, spaces egac refuses, and Eg-ac's refusal."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium import spaces

from egac.checkpoint import load_checkpoint
from egac.compose import compose_config
from egac.config import ConfigError
from egac.gym_vector import GymVectorEnv, check_spaces
from egac.trainer import Trainer

pytestmark = pytest.mark.usefixtures("one_thread")

# Pendulum-v1 episodes are 200 steps: 600 steps end three of them per env.
TINY_GYM = [
    "env=gym",
    "env.id=Pendulum-v1",
    "device=cpu",
    "train.progress_bar=false",
    "train.total_steps=600",
    "train.log_interval=100",
    "train.checkpoint_interval=400",
    "train.final_eval_episodes=4",
    "train.updates_per_step=0.25",  # what is tested here is the env, not learning
    "algo.actor_hidden=[32,32]",
    "algo.critic_state_hidden=[]",
    "algo.critic_action_hidden=[]",
    "algo.critic_joint_hidden=[32,32]",
    "algo.batch_size=32",
    "algo.learning_starts=200",
    "algo.buffer_size=1000",
    "algo.compile=false",
    "algo.obs_scale=1",
    "algo.q_bound=null",
    "algo.noise_scale=0.1",
]


def train(tmp_path: Path, *overrides: str, name: str = "run") -> Trainer:
    trainer = Trainer(compose_config(["+algo=ddpg", *TINY_GYM, *overrides]), tmp_path / name)
    trainer.train()
    return trainer


def test_ddpg_trains_on_pendulum_and_writes_the_usual_run_dir(tmp_path: Path) -> None:
    trainer = train(tmp_path)
    run = tmp_path / "run"
    episodes = pd.read_csv(run / "episodes.csv")
    assert len(episodes) == 3 and (episodes["length"] == 200).all()
    assert (episodes["return"] < 0).all()  # Pendulum's cost is never negative
    assert list(run.glob("events.out.tfevents.*"))
    ckpt = load_checkpoint(run / "checkpoints")
    assert ckpt["meta"]["global_step"] == 600 and ckpt["meta"]["obs_dim"] == 3
    final = pd.read_csv(run / "final_eval.csv")
    assert list(final["policy"]) == ["policy", "random"]  # the encourager is the ARA's
    assert "final_error" not in final.columns
    assert trainer.buffer.size == 600
    assert float(trainer.buffer.state_dict()["action"][:600].abs().max()) <= 1.0  # normalised


def test_seeded_runs_repeat_and_other_seeds_differ(tmp_path: Path) -> None:
    short = ("train.total_steps=300", "train.checkpoint_interval=0",
             "train.final_eval_episodes=0")
    a = train(tmp_path, *short, "seed=3", name="a")
    b = train(tmp_path, *short, "seed=3", name="b")
    c = train(tmp_path, *short, "seed=4", name="c")
    for name, t in a.learner.actor.state_dict().items():
        assert torch.equal(t, b.learner.actor.state_dict()[name]), name
    assert not torch.equal(a.buffer.state_dict()["obs"], c.buffer.state_dict()["obs"])
    assert torch.equal(a.buffer.state_dict()["obs"], b.buffer.state_dict()["obs"])


def test_true_final_obs_is_returned_on_truncation_with_the_reset_obs_beside_it() -> None:
    env = GymVectorEnv("Pendulum-v1", 2, seed=5)
    reference = gym.make("Pendulum-v1")
    obs_ref, _ = reference.reset(seed=5)  # env 0 is seeded with seed + 0
    obs = env.reset()
    assert np.allclose(obs[0].numpy(), obs_ref)
    action = torch.full((2, 1), 0.5)  # 0.5 in [−1, 1] is torque 1.0 in Pendulum's [−2, 2]
    for step in range(1, 201):
        out = env.step(action)
        obs_ref, r_ref, _, trunc_ref, _ = reference.step(np.array([1.0], dtype=np.float32))
        if step < 200:
            assert not out.truncated.any() and torch.equal(out.obs, out.final_obs)
    assert trunc_ref and out.truncated.all() and not out.terminated.any()
    assert np.allclose(out.final_obs[0].numpy(), obs_ref)  # the true last state
    assert not torch.equal(out.obs[0], out.final_obs[0])  # obs is the next episode's first
    assert out.episode_length.tolist() == [200, 200]
    assert float(out.reward[0]) == pytest.approx(float(r_ref))
    next_out = env.step(action)
    assert next_out.episode_length.tolist() == [1, 1]


def test_two_envs_train_and_count_their_steps(tmp_path: Path) -> None:
    trainer = train(tmp_path, "env.num_envs=2", "train.total_steps=800",
                    "train.final_eval_episodes=0")
    episodes = pd.read_csv(tmp_path / "run" / "episodes.csv")
    assert sorted(episodes["env"]) == [0, 0, 1, 1]
    assert trainer.global_step == 800 and trainer.buffer.size == 800


def test_resuming_a_gym_run_warns_that_it_starts_new_episodes(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    train(tmp_path, "train.total_steps=400", "train.final_eval_episodes=0")
    run = tmp_path / "run"
    cfg = compose_config(["+algo=ddpg", *TINY_GYM, "train.final_eval_episodes=0",
                          f"resume={run}"])
    with caplog.at_level("WARNING"):
        resumed = Trainer(cfg, run)
    assert "new episodes start here" in caplog.text
    assert resumed.global_step == 400
    assert torch.equal(resumed.obs, resumed.env.observe())
    resumed.train()
    assert resumed.global_step == 600


def test_eg_ac_refuses_a_gym_env_naming_env_and_why() -> None:
    with pytest.raises(ConfigError, match=r"^env: \+algo=egac trains on the ARA only.*guide"):
        compose_config(["+algo=egac", "env=gym"])


def test_an_unknown_env_id_is_refused_naming_env_id() -> None:
    with pytest.raises(ConfigError, match=r"^env\.id: no gymnasium env 'Pendulm-v1'"):
        compose_config(["+algo=ddpg", "env=gym", "env.id=Pendulm-v1"])


BOX = spaces.Box(-1.0, 1.0, (3,))


@pytest.mark.parametrize(("obs_space", "act_space", "limit", "why"), [
    (BOX, spaces.Discrete(3), 200, "not a Box"),
    (BOX, spaces.Box(-np.inf, np.inf, (2,)), 200, "unbounded"),
    (BOX, spaces.Box(-1.0, 1.0, (2, 2)), 200, "flat"),
    (spaces.Dict({"x": BOX}), BOX, 200, "observation space"),
    (BOX, BOX, None, "no time limit"),
])
def test_spaces_the_learners_cannot_use_are_refused_saying_why(
        obs_space: gym.Space, act_space: gym.Space, limit: int | None, why: str) -> None:
    with pytest.raises(ConfigError, match=rf"^env\.id: Some-v0 cannot be trained.*{why}"):
        check_spaces("Some-v0", obs_space, act_space, limit)


def test_a_discrete_env_is_refused_when_the_trainer_builds_it(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY_GYM, "env.id=CartPole-v1"])
    with pytest.raises(ConfigError, match=r"^env\.id: CartPole-v1 .*not a Box"):
        Trainer(cfg, tmp_path / "run")


def test_actions_in_minus_one_one_are_scaled_onto_the_box_and_clipped() -> None:
    env = GymVectorEnv("Pendulum-v1", 4)  # torque in [−2, 2]
    a = env.env_action(torch.tensor([[-1.0], [0.25], [1.0], [3.0]]))
    assert a.dtype == np.float32 and a[:, 0].tolist() == [-2.0, 0.5, 2.0, 2.0]


def test_yardstick_summary_reports_intervals_overlap_and_steps_per_second() -> None:
    """The table's arithmetic on made-up runs (a real smoke run, ``benchmarks/yardstick.py
    --seeds 1 --steps 600 --eval-episodes 2 --no-compile``, takes ~35 s on the shared CPU)."""
    from conftest import load_benchmark

    y = load_benchmark("yardstick")
    rng = np.random.default_rng(0)

    def runs(lib: str, centre: float, compile_s: float | None) -> list:
        return [y.Run(lib, "ddpg", seed, 1000, 10.0, compile_s,
                      list(centre + 10 * rng.standard_normal(50))) for seed in range(3)]

    rows = y.summarise([*runs("egac", -150, 2.0), *runs("sb3", -155, None)])
    egac, sb3 = rows
    assert (egac["lib"], egac["seeds"], egac["episodes"]) == ("egac", 3, 150)
    assert egac["interval"][0] < -150 < egac["interval"][1]
    assert egac["overlaps_other"] is sb3["overlaps_other"] is False  # -150 vs -155, std 10/√150
    assert egac["steps_per_s"] == 100 and egac["steps_per_s_without_compile"] == 125
    close = y.summarise([*runs("egac", -150, None), *runs("sb3", -151, None)])
    assert close[0]["overlaps_other"] is True
    assert "| ddpg | egac | 3 × 50 |" in y.table(rows)


def test_ara_scaled_learner_defaults_are_named_in_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = compose_config(["+algo=ddpg", "env=gym", "device=cpu", "algo.compile=false"])
    with caplog.at_level("WARNING"):
        Trainer(cfg, tmp_path / "run")
    assert "algo.obs_scale=0.1, algo.noise_scale=0.002, algo.q_bound=10" in caplog.text


def test_tracking_evaluation_refuses_a_gym_checkpoint(tmp_path: Path) -> None:
    from egac.checkpoint import CheckpointError
    from egac.evaluate import load_policy

    train(tmp_path, "train.total_steps=300", "train.final_eval_episodes=0")
    with pytest.raises(CheckpointError, match="trained on gymnasium env Pendulum-v1"):
        load_policy(tmp_path / "run")
