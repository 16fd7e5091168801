"""The gymnasium front-ends of the simulator: API conformance, seeding, same-step auto-reset."""

from __future__ import annotations

import importlib
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import egac
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv
from egac.sim.gym_adapter import ARAGymEnv, ARAVectorEnv, resolve_device, to_host
from egac.sim.obs import ARM_POS, TARGET_POS

ENV_ID = "egac/ARA-v0"
# Short episodes so that tests cross episode ends quickly.
SHORT = {"max_episode_steps": 6}
# Warnings check_env gives for what is on purpose here: the velocity part of the
# observation has no hard bound, and check_env itself prefers an unwrapped env.
EXPECTED_WARNINGS = ("infinity", "different from the unwrapped")


def toward_target(obs: np.ndarray) -> np.ndarray:
    """Step the set-point straight at the target: reaches success in a few steps."""
    return np.clip(obs[..., TARGET_POS] - obs[..., ARM_POS], -0.05, 0.05).astype(np.float32)


def run_checker(env: gym.Env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught
            if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]


def test_make_passes_env_checker_unwrapped_and_wrapped():
    env = gym.make(ENV_ID)
    assert not any("TimeLimit" in type(w).__name__ for w in _wrappers(env))
    assert run_checker(env.unwrapped) == []
    assert run_checker(env) == []
    env.close()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_reimporting_egac_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(egac)
    assert gym.spec(ENV_ID).max_episode_steps is None
    assert egac.__version__ == "0.1.0"


def test_spaces_and_step_types():
    env = gym.make(ENV_ID)
    assert env.observation_space.shape == (9,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(-0.05, 0.05, (3,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and info == {}
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (9,) and obs.dtype == np.float32
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert set(info) == {"error", "is_success"}
    # Eq. 35: the reward is minus the tracking error, which the obs also gives.
    assert reward == pytest.approx(-info["error"])
    error = np.linalg.norm(obs[TARGET_POS] - obs[ARM_POS])
    assert info["error"] == pytest.approx(float(error), abs=1e-6)


def test_seeded_rollouts_are_deterministic_across_episode_ends():
    def rollout(seed: int) -> list[np.ndarray]:
        env = ARAGymEnv(env_cfg=SHORT)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        trace = [obs]
        for _ in range(20):
            obs, reward, terminated, truncated, _ = env.step(
                rng.uniform(-0.05, 0.05, 3).astype(np.float32))
            trace += [obs, np.array([reward, terminated, truncated])]
            if terminated or truncated:
                obs, _ = env.reset()
                trace.append(obs)
        return trace

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_terminal_step_returns_the_true_final_obs_and_reset_starts_the_next_episode():
    # The same seed and actions straight on the simulator give the ground truth.
    sim = ARAEnv(EnvConfig(max_episode_steps=50), seed=5)
    env = ARAGymEnv(env_cfg={"max_episode_steps": 50})
    obs, _ = env.reset(seed=5)
    np.testing.assert_array_equal(obs, sim.reset(seed=5)[0].numpy())
    for _ in range(50):
        action = toward_target(obs)
        obs, _, terminated, truncated, info = env.step(action)
        out = sim.step(torch.from_numpy(action)[None])
        np.testing.assert_array_equal(obs, out.final_obs[0].numpy())
        if terminated:
            break
    assert terminated and not truncated and info["is_success"]
    assert info["error"] <= 0.05
    # The returned obs is the last of the old episode, not the first of the new one ...
    assert not np.array_equal(obs, out.obs[0].numpy())
    # ... which reset() hands out: the simulator had already begun it.
    first, _ = env.reset()
    np.testing.assert_array_equal(first, out.obs[0].numpy())
    # Continuing matches the simulator too: the episode sequence is the seeded one.
    obs, *_ = env.step(np.zeros(3, np.float32))
    np.testing.assert_array_equal(obs, sim.step(torch.zeros(1, 3)).final_obs[0].numpy())


def test_truncation_returns_final_obs_and_a_fresh_full_length_episode_follows():
    cfg = {"max_episode_steps": 5, "success_threshold": 1e-9}
    env = ARAGymEnv(env_cfg=cfg)
    obs0, _ = env.reset(seed=1)
    lengths, prev = [], obs0
    for _ in range(2):
        length, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, _, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
            length += 1
            # No jump inside an episode: the arm moves continuously.
            assert np.abs(obs[ARM_POS] - prev[ARM_POS]).max() < 0.05
            prev = obs
        assert truncated and not terminated
        lengths.append(length)
        prev, _ = env.reset()
    assert lengths == [5, 5]
    # A seeded reset after the end replays the first episode.
    np.testing.assert_array_equal(env.reset(seed=1)[0], obs0)


def test_unseeded_reset_mid_episode_starts_a_new_episode_deterministically():
    def two_resets() -> tuple[np.ndarray, np.ndarray]:
        env = ARAGymEnv()
        first, _ = env.reset(seed=11)
        env.step(np.zeros(3, np.float32))
        second, _ = env.reset()
        return first, second

    (a1, a2), (_, b2) = two_resets(), two_resets()
    assert not np.array_equal(a1, a2)
    np.testing.assert_array_equal(a2, b2)


def test_config_overrides_reach_the_simulator_and_bad_keys_are_named():
    env = gym.make(ENV_ID, env_cfg={"substeps": 4, "dynamics": {"damping": 0.1}},
                   target_cfg={"kind": "static"}, disturbance_cfg={"kind": "base_sway"})
    sim = env.unwrapped.sim
    assert sim.cfg.substeps == 4 and sim.cfg.dynamics.damping == 0.1
    assert sim.target.kind == "static" and sim.sway.enabled
    given = EnvConfig(substeps=3)
    assert ARAVectorEnv(num_envs=2, env_cfg=given).sim.cfg.substeps == 3
    assert given.num_envs == 1  # copied, never mutated
    with pytest.raises(ValueError, match=r"env_cfg\.dynamics\.mass"):
        ARAGymEnv(env_cfg={"dynamics": {"mass": 1.0}})
    with pytest.raises(ValueError, match=r"env_cfg\.num_envs"):
        ARAGymEnv(env_cfg={"num_envs": 2})
    with pytest.raises(ValueError, match=r"env\.substeps"):
        ARAGymEnv(env_cfg={"substeps": 0})
    with pytest.raises(ValueError, match="options"):
        ARAGymEnv().reset(options={"foo": 1})
    with pytest.raises(ValueError, match=r"action: expected shape \(3,\)"):
        ARAGymEnv().step(np.zeros(4, np.float32))


@pytest.mark.parametrize(("action", "error", "message"), [
    (np.array([True, False, True]), TypeError, "expected floating-point values.*bool"),
    (np.array([0.01 + 1j, 0.0, 0.0]), TypeError, "expected floating-point values.*complex"),
    (np.zeros(3, dtype=np.int64), TypeError, "expected floating-point values.*int64"),
    (None, TypeError, r"expected an array of shape \((1, )?3,?\) of floats, got None"),
    (np.array([np.nan, 0.0, 0.0]), ValueError, "non-finite"),
])
def test_bad_actions_are_refused_as_araenv_refuses_them(action, error, message) -> None:
    env = ARAGymEnv()
    env.reset(seed=0)
    with pytest.raises(error, match=message):
        env.step(action)
    vec = ARAVectorEnv(num_envs=1)
    vec.reset(seed=0)
    with pytest.raises(error, match=message):
        vec.step(None if action is None else np.asarray(action)[None])


def test_a_finite_float64_beyond_float32_saturates_as_in_araenv() -> None:
    # 1e300 is finite: ARAEnv clamps it to the bound, so the adapter must not call it inf.
    env = ARAGymEnv()
    env.reset(seed=0)
    big = env.step(np.array([1e300, 0.0, 0.0]))[0]
    env.reset(seed=0)
    at_bound = env.step(np.array([0.05, 0.0, 0.0], np.float32))[0]
    np.testing.assert_array_equal(big, at_bound)


def test_make_vec_uses_the_batched_simulator_with_same_step_autoreset():
    envs = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                        env_cfg=SHORT)
    assert isinstance(envs, ARAVectorEnv) and envs.sim.num_envs == 4
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.observation_space.shape == (4, 9) and envs.action_space.shape == (4, 3)
    sim = ARAEnv(EnvConfig(num_envs=4, **SHORT), seed=2)
    obs, info = envs.reset(seed=2)
    np.testing.assert_array_equal(obs, sim.reset(seed=2).numpy())
    envs.action_space.seed(0)
    ended = 0
    for _ in range(12):
        actions = envs.action_space.sample()
        obs, reward, terminated, truncated, info = envs.step(actions)
        out = sim.step(torch.from_numpy(actions))
        assert obs.dtype == np.float32 and reward.dtype == np.float64
        assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
        np.testing.assert_array_equal(obs, out.obs.numpy())
        done = terminated | truncated
        if done.any():
            ended += int(done.sum())
            np.testing.assert_array_equal(info["_final_obs"], done)
            for i in range(4):
                if done[i]:
                    np.testing.assert_array_equal(info["final_obs"][i], out.final_obs[i].numpy())
                else:
                    assert info["final_obs"][i] is None
            np.testing.assert_array_equal(info["final_info"]["_error"], done)
        else:
            assert "final_obs" not in info
        if not done.all():
            np.testing.assert_array_equal(info["_error"], ~done)
    assert ended >= 4  # every env went through at least one time limit
    envs.close()


def test_native_vector_env_equals_sync_vector_env_of_the_single_env_for_one_env():
    # With one env both run the same simulator from the same seed, so they must agree bit
    # for bit, infos included. With more envs they differ by construction: SyncVectorEnv
    # seeds env i with seed + i, the native env draws stream (seed, i).
    native = ARAVectorEnv(num_envs=1, env_cfg=SHORT)
    sync = SyncVectorEnv([lambda: ARAGymEnv(env_cfg=SHORT)],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    a, b = native.reset(seed=9), sync.reset(seed=9)
    assert data_equivalence(a, b, exact=True)
    obs = a[0]
    ends = 0
    for _ in range(15):
        actions = toward_target(obs) * 0.3
        a, b = native.step(actions), sync.step(actions)
        assert data_equivalence(a, b, exact=True), (a, b)
        obs = a[0]
        ends += int(a[2][0] or a[3][0])
    assert ends >= 2


def test_sync_vector_env_of_single_envs_and_native_vector_env_both_run():
    sync = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, env_cfg=SHORT)
    native = gym.make_vec(ENV_ID, num_envs=3, env_cfg=SHORT)
    for envs in (sync, native):
        obs, _ = envs.reset(seed=0)
        ended = np.zeros(3, bool)
        for _ in range(SHORT["max_episode_steps"]):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
            ended |= terminated | truncated
            if "final_obs" in info:
                assert all(f.shape == (9,) for f in info["final_obs"][info["_final_obs"]])
        assert obs.shape == (3, 9) and reward.shape == (3,) and ended.all()
        envs.close()


def test_packed_host_transfer_equals_per_field_transfer():
    out = ARAEnv(EnvConfig(num_envs=3)).step(torch.full((3, 3), 0.05))
    fields = (out.obs, out.reward, out.terminated, out.success)
    for x, y in zip(to_host(*fields, pack=False), to_host(*fields, pack=True), strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_devices_are_resolved_to_the_indexed_device_tensors_report():
    assert resolve_device("cpu") == torch.zeros(1).device
    if torch.cuda.is_available():
        assert resolve_device("cuda") == torch.zeros(1, device="cuda").device
        env = ARAGymEnv(device="cuda")
        env.reset(seed=0)
        env.step(np.zeros(3, np.float32))


def test_vector_reset_is_seeded_and_refuses_what_it_cannot_do():
    envs = ARAVectorEnv(num_envs=3)
    first, _ = envs.reset(seed=4)
    np.testing.assert_array_equal(envs.reset(seed=4)[0], first)
    again = ARAVectorEnv(num_envs=3)
    again.reset(seed=4)
    np.testing.assert_array_equal(envs.reset()[0], again.reset()[0])
    assert not np.array_equal(envs.reset(seed=5)[0], first)
    with pytest.raises(ValueError, match="seed"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.ones(3, bool)})
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        envs.step(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="contradicts"):
        ARAVectorEnv(num_envs=3, env_cfg={"num_envs": 2})
    assert ARAVectorEnv(env_cfg=EnvConfig(num_envs=5)).num_envs == 5


# The single env's default backend is the scalar step: it must be the batched env with
# num_envs = 1 bit for bit, for every target kind, the sway and both integrators.
SCALAR_CASES = {
    "drift": {},
    "static": {"target_cfg": {"kind": "static"}},
    "spiral": {"target_cfg": {"kind": "spiral"}},
    "planar_arc": {"target_cfg": {"kind": "planar_arc"}},
    "base_sway": {"disturbance_cfg": {"kind": "base_sway"}},
    "rk4_damped": {"env_cfg": {"integrator": "rk4", "substeps": 4,
                               "dynamics": {"damping": 0.05}}},
    "keeps_tracking": {"env_cfg": {"terminate_on_success": False}},
}


@pytest.mark.parametrize("case", sorted(SCALAR_CASES))
def test_default_single_env_is_the_batched_env_with_one_env_bit_for_bit(case):
    kw = SCALAR_CASES[case]
    env_cfg = {"max_episode_steps": 30, **kw.get("env_cfg", {})}
    env = ARAGymEnv(**{**kw, "env_cfg": env_cfg})
    assert env.backend == "scalar"
    # The ARAEnv itself, built from the same configs.
    batched = ARAGymEnv(**{**kw, "env_cfg": env_cfg}, backend="batched").sim
    obs, _ = env.reset(seed=7)
    assert torch.equal(torch.from_numpy(obs), batched.reset(seed=7)[0])
    rng = np.random.default_rng(1)
    ends = successes = 0
    for i in range(150):
        # Steer at the target with noise (successes) or act at random (time limits);
        # float64 actions as SB3 hands them, and now and then far outside the bound.
        a = np.clip(obs[TARGET_POS] - obs[ARM_POS], -0.05, 0.05) + rng.normal(0.0, 0.03, 3)
        if i % 23 == 0:
            a = rng.uniform(-1.0, 1.0, 3) * 1e3
        a = a.astype(np.float32) if i % 2 else a
        obs, reward, terminated, truncated, info = env.step(a)
        out = batched.step(torch.from_numpy(a)[None])
        assert torch.equal(torch.from_numpy(obs), out.final_obs[0]), i
        assert torch.equal(torch.tensor([reward], dtype=torch.float32), out.reward), i
        assert (terminated, truncated) == (bool(out.terminated[0]), bool(out.truncated[0])), i
        assert info == {"error": float(out.error[0]), "is_success": bool(out.success[0])}, i
        successes += info["is_success"]
        if terminated or truncated:
            ends += 1
            obs, _ = env.reset()
            assert torch.equal(torch.from_numpy(obs), out.obs[0]), i
    assert ends >= 5 and successes >= 1


def test_scalar_and_batched_single_envs_agree_through_the_gym_api_with_unseeded_resets():
    a, b = ARAGymEnv(env_cfg=SHORT), ARAGymEnv(env_cfg=SHORT, backend="batched")
    assert (a.backend, b.backend) == ("scalar", "batched")
    assert data_equivalence(a.reset(seed=2), b.reset(seed=2), exact=True)
    a.action_space.seed(0)
    for i in range(40):
        action = a.action_space.sample()
        x, y = a.step(action), b.step(action)
        assert data_equivalence(x, y, exact=True), i
        if i % 9 == 4 or x[2] or x[3]:  # mid-episode resets draw a fresh seed
            assert data_equivalence(a.reset(), b.reset(), exact=True), i


def test_make_gives_the_scalar_backend_and_backend_batched_on_request():
    # (test_make_passes_env_checker_unwrapped_and_wrapped checks the default one.)
    assert gym.make(ENV_ID).unwrapped.backend == "scalar"
    batched = gym.make(ENV_ID, backend="batched")
    assert batched.unwrapped.backend == "batched"
    assert isinstance(batched.unwrapped.sim, ARAEnv)
    assert run_checker(batched.unwrapped) == []
    assert run_checker(batched) == []


def test_auto_backend_falls_back_to_the_batched_env_where_the_scalar_one_does_not_apply():
    # The acceleration action mode is not in the scalar step; compile asks for the batched.
    assert ARAGymEnv(env_cfg={"action_mode": "acceleration"}).backend == "batched"
    assert ARAGymEnv(env_cfg={"compile": True}).backend == "batched"
    with pytest.raises(ValueError, match="backend='scalar'.*acceleration"):
        ARAGymEnv(env_cfg={"action_mode": "acceleration"}, backend="scalar")
    with pytest.raises(ValueError, match="backend: must be one of auto, scalar, batched"):
        ARAGymEnv(backend="numpy")


def test_scalar_env_refuses_a_nan_action_and_leaves_its_state_unchanged():
    env, ref = ARAGymEnv(), ARAGymEnv(backend="batched")
    env.reset(seed=3)
    ref.reset(seed=3)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.0, np.inf, 0.0]))
    action = np.full(3, 0.02, np.float32)
    assert data_equivalence(env.step(action), ref.step(action), exact=True)


def test_scalar_env_state_is_the_batched_env_state_and_either_continues_the_other():
    env_cfg = {"max_episode_steps": 12}
    scalar = ARAGymEnv(env_cfg=env_cfg, disturbance_cfg={"kind": "base_sway"})
    batched = ARAGymEnv(env_cfg=env_cfg, disturbance_cfg={"kind": "base_sway"},
                        backend="batched")
    for env in (scalar, batched):
        env.reset(seed=1)
        for _ in range(17):  # into the second episode
            env.step(np.full(3, 0.01, np.float32))
    a, b = scalar.sim.state_dict(), batched.sim.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert (torch.equal(a[k], b[k]) and a[k].dtype == b[k].dtype
                if isinstance(a[k], torch.Tensor) else a[k] == b[k]), k
    # Swap the states: each continues the other's episode as the other would.
    scalar.sim.load_state_dict(b)
    batched.sim.load_state_dict(a)
    for _ in range(10):
        action = np.full(3, -0.02, np.float32)
        assert data_equivalence(scalar.step(action), batched.step(action), exact=True)
    with pytest.raises(ValueError, match="target_params"):
        ARAGymEnv(target_cfg={"kind": "static"}).sim.load_state_dict(a)
