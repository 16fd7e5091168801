"""The trainer's one-env simulator (:class:`egac.sim.scalar.SingleARAEnv`): ARAEnv with
``num_envs = 1`` bit for bit through ARAEnv's own tensor interface, and a training run on
it equal to the same run on ARAEnv."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest
import torch

import egac.trainer
from egac.compose import compose_config
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.env import ARAEnv, StepOutput
from egac.sim.obs import tracking_error
from egac.sim.scalar import SingleARAEnv
from egac.trainer import Trainer, make_env

CASES = {
    "drift": {},
    "spiral_sway": {"target": {"kind": "spiral"}, "disturbance": {"kind": "base_sway"}},
    "rk4_keeps_tracking": {"env": {"integrator": "rk4", "substeps": 4,
                                   "terminate_on_success": False}},
}


def pair(case: str, seed: int = 3) -> tuple[SingleARAEnv, ARAEnv]:
    kw = CASES[case]
    cfgs = (EnvConfig(max_episode_steps=25, **kw.get("env", {})),
            TargetConfig(**kw.get("target", {})), DisturbanceConfig(**kw.get("disturbance", {})))
    return SingleARAEnv(*cfgs, seed=seed), ARAEnv(*cfgs, seed=seed)


def assert_same(a: StepOutput, b: StepOutput, i: int) -> None:
    for f in fields(StepOutput):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.shape == y.shape and x.dtype == y.dtype, (f.name, i)
        assert torch.equal(x, y), (f.name, i, x, y)


@pytest.mark.parametrize("case", sorted(CASES))
def test_single_env_steps_as_the_batched_env_of_one_bit_for_bit(case: str) -> None:
    single, batched = pair(case)
    obs = single.reset()
    assert torch.equal(obs, batched.reset()) and obs.shape == (1, 9)
    g = torch.Generator().manual_seed(0)
    ends = successes = 0
    for i in range(200):
        a = (0.5 * tracking_error(obs)).clamp(-0.05, 0.05) + 0.03 * torch.randn(1, 3, generator=g)
        if i % 31 == 0:  # far outside the bound: clipped the same way
            a = a * 1e4
        out = single.step(a)
        assert_same(out, batched.step(a), i)
        assert out.obs.data_ptr() != out.final_obs.data_ptr()  # two tensors, as ARAEnv's
        assert torch.equal(single.observe(), batched.observe())
        assert torch.equal(single.q, batched.q) and torch.equal(single.qd, batched.qd)
        ends += int(out.done[0])
        successes += int(out.success[0])
        obs = out.obs
    assert ends >= 5 and successes >= 1  # resets and successes were compared too


def test_either_env_continues_the_others_state() -> None:
    single, batched = pair("spiral_sway")
    a = torch.full((1, 3), 0.01)
    for _ in range(30):
        single.step(a)
    batched.load_state_dict(single.state_dict())
    for i in range(30):
        assert_same(single.step(-a), batched.step(-a), i)
    single.load_state_dict(batched.state_dict())
    assert torch.equal(single.observe(), batched.observe())


def test_single_env_refuses_bad_actions_as_the_batched_env_does() -> None:
    single, batched = pair("drift")
    single.check_finite = batched.check_finite = True
    before = single.state_dict()
    for bad in (torch.zeros(2, 3), torch.zeros(1, 3, dtype=torch.long), [[0.0, 0.0, 0.0]],
                torch.tensor([[0.0, float("nan"), 0.0]])):
        with pytest.raises((TypeError, ValueError)) as e_single:
            single.step(bad)
        with pytest.raises((TypeError, ValueError)) as e_batched:
            batched.step(bad)
        assert str(e_single.value) == str(e_batched.value)
    after = single.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in ARAEnv._STATE)


def test_trainer_uses_the_single_env_where_it_applies(tmp_path: Path) -> None:
    cpu = torch.device("cpu")
    assert isinstance(make_env(compose_config(["+algo=ddpg"]), cpu), SingleARAEnv)
    for override in ("env.num_envs=2", "env.compile=true", "env.action_mode=acceleration"):
        assert type(make_env(compose_config(["+algo=ddpg", override]), cpu)) is ARAEnv, override


TINY = ["+algo=egac", "device=cpu", "threads=1", "train.progress_bar=false",
        "train.total_steps=300", "train.log_interval=50", "train.checkpoint_interval=0",
        "train.final_eval_episodes=0", "env.max_episode_steps=40", "algo.compile=false",
        "algo.learning_starts=100", "algo.batch_size=32", "algo.actor_hidden=[16,16,16]",
        "algo.critic_state_hidden=[16]", "algo.critic_action_hidden=[16]",
        "algo.critic_joint_hidden=[16]", "disturbance=base_sway"]


def test_a_run_on_the_single_env_is_the_run_on_the_batched_env(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = compose_config(TINY)
    runs = {}
    for name in ("single", "batched"):
        if name == "batched":  # as before the single env: ARAEnv for every ARA run
            monkeypatch.setattr(egac.trainer, "unsupported", lambda *_: "forced")
        trainer = Trainer(cfg, tmp_path / name)
        assert type(trainer.env).__name__ == {"single": "SingleARAEnv", "batched": "ARAEnv"}[name]
        trainer.train()
        rows = (tmp_path / name / "episodes.csv").read_text().splitlines()
        assert rows[0].endswith(",wall_time")
        episodes = [row.rsplit(",", 1)[0] for row in rows]
        runs[name] = (episodes, trainer.learner.state_dict(), trainer.obs)
    (ep_s, sd_s, obs_s), (ep_b, sd_b, obs_b) = runs["single"], runs["batched"]
    assert len(ep_s) >= 6 and ep_s == ep_b  # every episode's return, length and success
    assert torch.equal(obs_s, obs_b)
    flat_s, flat_b = dict(leaves(sd_s)), dict(leaves(sd_b))
    assert flat_s.keys() == flat_b.keys() and len(flat_s) > 20
    for k, v in flat_s.items():  # weights, targets, Adam moments, generator, guide state
        assert torch.equal(v, flat_b[k]) if isinstance(v, torch.Tensor) else v == flat_b[k], k


def leaves(tree: object, prefix: str = "") -> list[tuple[str, object]]:
    """A nested state dict's leaves by path."""
    if isinstance(tree, dict):
        return [x for k, v in tree.items() for x in leaves(v, f"{prefix}{k}.")]
    if isinstance(tree, list | tuple):
        return [x for i, v in enumerate(tree) for x in leaves(v, f"{prefix}{i}.")]
    return [(prefix, tree)]


def test_a_copied_or_pickled_single_env_steps_as_the_original() -> None:
    import copy
    import pickle

    single, batched = pair("spiral_sway")
    a = torch.full((1, 3), 0.01)
    single.step(a)  # its torch buffers exist now
    batched.step(a)
    for twin in (copy.deepcopy(single), pickle.loads(pickle.dumps(single))):
        ref = copy.deepcopy(batched)
        for i in range(20):
            assert_same(twin.step(-a), ref.step(-a), i)


def test_the_single_env_is_float32_under_another_default_dtype_and_after_inference_mode(
        ) -> None:
    single, batched = pair("drift")
    a = torch.full((1, 3), 0.01)
    with torch.inference_mode():  # its first step makes its buffers here
        assert_same(single.step(a), batched.step(a), 0)
    for i in range(1, 30):  # outside inference mode, resets included
        assert_same(single.step(a), batched.step(a), i)
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        single, batched = pair("drift")  # buffers made with float64 the default
        for i in range(30):
            assert_same(single.step(a), batched.step(a), i)
    finally:
        torch.set_default_dtype(default)
