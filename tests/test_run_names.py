"""Sweep run-directory names that fit the file system (egac/run_names.py)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from egac.compose import compose
from egac.run_names import NAME_MAX, run_dirname


def test_a_name_that_fits_is_kept_as_it_is() -> None:
    assert run_dirname("algo.arc.eta_cap=0.1,seed=3") == "algo.arc.eta_cap=0.1,seed=3"
    assert run_dirname("") == ""
    name = "k=" + "x" * (NAME_MAX - 2)
    assert run_dirname(name) == name  # exactly 255 bytes


@given(st.text(min_size=1, max_size=600))
def test_every_name_fits_and_a_cut_name_keeps_its_head_and_stays_distinct(name: str) -> None:
    out = run_dirname(name)
    assert len(out.encode()) <= NAME_MAX
    if len(name.encode()) > NAME_MAX:
        head, _, digest = out.rpartition("~")
        assert name.startswith(head) and len(digest) == 16
        # two names that share the kept head still get two directories
        assert run_dirname(name + "!") != out


def test_the_sweep_subdir_resolves_through_it() -> None:
    overrides = ["+algo=egac", *(f"algo.{k}=[32,32,32]" for k in
                                 ("actor_hidden", "critic_state_hidden", "critic_action_hidden",
                                  "critic_joint_hidden")), "algo.batch_size=32",
                 "algo.learning_starts=64", "env.max_episode_steps=40", "env.num_envs=2",
                 "train.total_steps=300", "train.final_eval_episodes=8", "seed=0"]
    cfg = compose(overrides, return_hydra_config=True)
    cfg.hydra.job.override_dirname = ",".join(overrides)  # what Hydra sets for a job
    subdir = str(cfg.hydra.sweep.subdir)
    assert len(",".join(overrides)) > NAME_MAX
    assert subdir == run_dirname(",".join(overrides)) and len(subdir.encode()) <= NAME_MAX
    cfg.hydra.job.override_dirname = "seed=3"
    assert str(cfg.hydra.sweep.subdir) == "seed=3"
    ev = compose(["checkpoints=[a]"], config_name="evaluate", return_hydra_config=True)
    ev.hydra.job.override_dirname = "x" * 300
    assert len(str(ev.hydra.sweep.subdir)) <= NAME_MAX
