"""egac.parity on one device: every difference is zero (the functions compare what they
claim to; tests/test_cuda.py runs them CPU against CUDA where a GPU is present)."""

from __future__ import annotations

import json

import pytest

from egac.parity import LEARNERS, sim_parity, update_parity

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def test_sim_parity_of_a_device_with_itself_is_exact() -> None:
    out = sim_parity("cpu", "cpu", num_envs=32, steps=300)  # past the 256-step time limit
    assert set(out) == {"reset_obs", "first_step_obs", "episode_obs", "episode_reward",
                        "done_mismatches"}
    assert all(v == 0.0 for v in out.values())


@pytest.mark.parametrize("algo", sorted(LEARNERS))
def test_update_parity_of_a_device_with_itself_is_exact(algo: str) -> None:
    out = update_parity(algo, "cpu", "cpu")
    assert "metric/critic_loss" in out and "state" in out
    assert all(v == 0.0 for v in out.values()), out


def test_cuda_graphs_are_ignored_on_the_cpu() -> None:
    from egac.algos import DDPG, DDPGConfig

    learner = DDPG(9, 3, 0.05, DDPGConfig(cuda_graphs=True))
    assert learner._step.compiled and not learner._step.cuda_graphs


def test_the_gpu_check_script_records_each_part(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Without a GPU the CUDA parts fail, and say why; the record is written all the same.
    import torch
    from conftest import load_benchmark

    gpu_check = load_benchmark("gpu_check")
    assert gpu_check.main(["--out", str(tmp_path), "--parts", "env,parity"]) == 0
    record = json.loads((tmp_path / "gpu_check.json").read_text())
    assert record["env"]["ok"] and record["env"]["result"]["torch"]
    assert record["parity"]["ok"] == torch.cuda.is_available()
    if not torch.cuda.is_available():
        assert "CUDA" in record["parity"]["error"]
