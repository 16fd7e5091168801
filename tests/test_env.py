"""The batched ARA env: MDP semantics, resets, determinism, bad input."""

import math

import pytest
import torch

from egac.sim import kinematics as kin
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.env import ARAEnv
from egac.sim.obs import OBS_DIM, arm_position, arm_velocity, target_position, tracking_error


def make(n=4, seed=0, **kw) -> ARAEnv:
    target = kw.pop("target", TargetConfig())
    dist = kw.pop("disturbance", DisturbanceConfig())
    return ARAEnv(EnvConfig(num_envs=n, **kw), target, dist, seed=seed)


def toward_target(obs: torch.Tensor, gain: float = 0.5) -> torch.Tensor:
    return (gain * tracking_error(obs)).clamp(-0.05, 0.05)


def rollout(env: ARAEnv, steps: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    obs = env.reset()
    outs = [obs]
    for _ in range(steps):
        a = toward_target(obs) + 0.02 * torch.randn(env.num_envs, 3, generator=g)
        out = env.step(a)
        obs = out.obs
        outs += [out.obs, out.reward, out.final_obs]
    return torch.cat([o.flatten() for o in outs])


def test_observation_layout_and_reward_eq35():
    env = make()
    obs = env.reset()
    assert obs.shape == (4, 9) and obs.dtype == torch.float32
    assert torch.equal(arm_velocity(obs), torch.zeros(4, 3))  # episodes start at rest
    out = env.step(torch.zeros(4, 3))
    err = tracking_error(out.final_obs).norm(dim=-1)
    torch.testing.assert_close(out.reward, -err)
    torch.testing.assert_close(out.error, err)


def test_observation_follows_the_named_layout():
    """Both writers of an observation (observe, and the step's SoA copy) lay out
    egac.sim.obs: p_a and ṗ_a from the arm's kinematics, p_t from the target."""
    env = make(terminate_on_success=False)  # no reset after the step
    env.reset()
    out = env.step(torch.full((4, 3), 0.02))
    for obs in (env.observe(), out.final_obs):
        assert obs.shape == (4, OBS_DIM)
        p_a, v_a = kin.ee_state(env.q, env.qd)
        torch.testing.assert_close(arm_position(obs), p_a, atol=0, rtol=0)
        torch.testing.assert_close(arm_velocity(obs), v_a, atol=0, rtol=0)
        p_t = env.target.position(env.target_params, env.t)
        torch.testing.assert_close(target_position(obs), p_t, atol=0, rtol=0)


def test_same_seed_is_bit_identical_and_seeds_differ():
    a = rollout(make(seed=3), 40)
    b = rollout(make(seed=3), 40)
    c = rollout(make(seed=4), 40)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_env_episodes_do_not_depend_on_batch_size():
    # Counter-based resets: env 0 sees the same episodes whether it runs alone or in a batch.
    e1, e8 = make(n=1, seed=5), make(n=8, seed=5)
    o1, o8 = e1.reset(), e8.reset()
    for _ in range(60):
        o1 = e1.step(toward_target(o1)).obs
        o8 = e8.step(toward_target(o8)).obs
        torch.testing.assert_close(o1[0], o8[0], atol=1e-6, rtol=0)


def test_success_terminates_and_resets_in_the_same_step():
    env = make(n=16, target=TargetConfig(kind="static"))
    obs = env.reset()
    seen = torch.zeros(16, dtype=torch.bool)
    for _ in range(30):
        out = env.step(toward_target(obs))
        done = out.done
        assert torch.equal(out.terminated, out.success)
        # Done envs start afresh: at rest, step counter zero; the final obs is kept aside.
        assert torch.equal(out.obs[~done], out.final_obs[~done])
        assert (arm_velocity(out.obs[done]) == 0).all()
        assert (env.steps[done] == 0).all()
        assert (out.error[out.terminated] <= 0.05).all()
        assert (out.episode_length[done] >= 1).all()
        seen |= out.terminated
        obs = out.obs
    assert seen.all(), "a static target must be reached by the proportional controller"


def test_truncation_at_max_episode_steps_with_true_final_obs():
    env = make(n=3, max_episode_steps=7, target=TargetConfig(kind="static"))
    env.reset()
    ret = torch.zeros(3)
    for t in range(7):
        out = env.step(torch.zeros(3, 3))  # hold still: never reaches the target
        ret += out.reward
        if t < 6:
            assert not out.done.any()
    assert out.truncated.all() and not out.terminated.any()
    assert torch.equal(out.episode_length, torch.full((3,), 7))
    torch.testing.assert_close(out.episode_return, ret)
    assert not torch.equal(out.obs, out.final_obs)


def test_no_termination_when_tracking():
    env = make(n=2, terminate_on_success=False, target=TargetConfig(kind="static"))
    obs = env.reset()
    for _ in range(40):
        out = env.step(toward_target(obs))
        obs = out.obs
        assert not out.terminated.any()
    assert out.success.all() and (out.error < 0.01).all()


def test_actions_are_clipped_to_the_bound():
    big, clipped = make(seed=1), make(seed=1)
    big.reset()
    clipped.reset()
    a = torch.tensor([[1.0, -3.0, 0.5]] * 4)
    o1 = big.step(a).obs
    o2 = clipped.step(a.clamp(-0.05, 0.05)).obs
    assert torch.equal(o1, o2)


@pytest.mark.parametrize(
    ("action", "exc", "words"),
    [
        (torch.zeros(4, 2), ValueError, "expected shape (4, 3)"),
        (torch.zeros(3, 3), ValueError, "got (3, 3)"),
        (torch.zeros(4, 3, dtype=torch.long), TypeError, "floating-point"),
        ([[0.0] * 3] * 4, TypeError, "torch.Tensor"),
    ],
)
def test_bad_actions_are_refused_with_a_message(action, exc, words):
    env = make()
    env.reset()
    with pytest.raises(exc, match=words.replace("(", r"\(").replace(")", r"\)")):
        env.step(action)


def test_non_finite_actions_name_the_envs_and_leave_state_intact():
    env = make(n=5)
    env.reset()
    before = {k: v.clone() for k, v in env.state_dict().items() if torch.is_tensor(v)}
    a = torch.zeros(5, 3)
    a[1, 0] = float("nan")
    a[3, 2] = float("inf")
    with pytest.raises(ValueError, match=r"envs \[1, 3\]"):
        env.step(a)
    after = env.state_dict()
    for k, v in before.items():
        assert torch.equal(v, after[k]), k


def test_commands_outside_the_workspace_stay_finite():
    env = make(n=8, seed=2)
    obs = env.reset()
    for _ in range(100):
        # Always push outward and up: the arm stretches to the shell and stays there.
        out = env.step(0.05 * torch.sign(arm_position(obs)) + torch.tensor([0.0, 0.0, 0.05]))
        obs = out.obs
        assert torch.isfinite(obs).all()
        assert (arm_position(obs).norm(dim=-1) <= 0.35 + 1e-5).all()


def test_state_dict_resumes_exactly():
    env = make(seed=7)
    obs = env.reset()
    for _ in range(15):
        obs = env.step(toward_target(obs)).obs
    sd = env.state_dict()
    tail_a = [env.step(toward_target(o)).obs for o in [obs]]
    for _ in range(20):
        tail_a.append(env.step(toward_target(tail_a[-1])).obs)
    env2 = make(seed=123)
    env2.load_state_dict(sd)
    tail_b = [env2.step(toward_target(obs)).obs]
    for _ in range(20):
        tail_b.append(env2.step(toward_target(tail_b[-1])).obs)
    assert torch.equal(torch.stack(tail_a), torch.stack(tail_b))


def test_state_dict_of_another_batch_size_is_refused():
    with pytest.raises(ValueError, match="env.num_envs=4"):
        make(n=2).load_state_dict(make(n=4).state_dict())


@pytest.mark.parametrize("kind", ["drift", "spiral", "planar_arc", "static"])
def test_targets_stay_reachable_and_move_at_their_speed(kind):
    cfg = TargetConfig(kind=kind)
    env = make(n=32, target=cfg, max_episode_steps=256, terminate_on_success=False)
    pts = [target_position(env.reset())]
    for _ in range(255):
        pts.append(target_position(env.step(torch.zeros(32, 3)).obs))
    p = torch.stack(pts)  # (T, n, 3)
    r = p.norm(dim=-1)
    assert (r > 0.05).all() and (r < 0.35).all()
    speed = (p[1:] - p[:-1]).norm(dim=-1) / env.control_dt
    if kind == "static":
        assert speed.max() == 0
    else:
        # Peak speed about `speed` per axis (drift) or along the path.
        assert 0.3 * cfg.speed < speed.max() < 3.0 * math.sqrt(3) * cfg.speed


def test_experiment_targets_follow_their_paths():
    env = make(n=1, target=TargetConfig(kind="spiral"), terminate_on_success=False)
    pts = [target_position(env.reset())]
    for _ in range(255):
        pts.append(target_position(env.step(torch.zeros(1, 3)).obs))
    p = torch.cat(pts)
    c = torch.tensor([0.20, 0.0, 0.0])
    torch.testing.assert_close((p[:, :2] - c[:2]).norm(dim=-1), torch.full((256,), 0.06),
                               atol=1e-5, rtol=0)
    assert p[:, 2].max() - p[:, 2].min() > 0.05  # it rises: a spatial spiral
    env = make(n=1, target=TargetConfig(kind="planar_arc"), terminate_on_success=False)
    pts = [target_position(env.reset())]
    for _ in range(255):
        pts.append(target_position(env.step(torch.zeros(1, 3)).obs))
    p = torch.cat(pts)
    assert torch.equal(p[:, 2], torch.zeros(256))  # planar


def test_base_sway_moves_the_target_and_shakes_the_arm():
    static = TargetConfig(kind="static")
    calm = make(n=4, seed=1, target=static, terminate_on_success=False)
    windy = make(n=4, seed=1, target=static, disturbance=DisturbanceConfig(kind="base_sway"),
                 terminate_on_success=False)
    oc, ow = calm.reset(), windy.reset()
    zero = torch.zeros(4, 3)
    tc, tw, vc, vw = [], [], [], []
    for _ in range(60):
        oc, ow = calm.step(zero).obs, windy.step(zero).obs
        tc.append(target_position(oc))
        tw.append(target_position(ow))
        vc.append(arm_velocity(oc).abs().max())
        vw.append(arm_velocity(ow).abs().max())
    tc, tw = torch.stack(tc), torch.stack(tw)
    # Body-frame target: fixed without wind, moving by about the sway amplitude with it.
    assert torch.equal(tc, tc[:1].expand_as(tc))
    assert 0.003 < (tw - tc).abs().max() < 0.05
    # The inertial force pushes the servoed arm around; without wind it holds still.
    assert max(vc) < 1e-6
    assert max(vw) > 1e-4


def test_acceleration_mode_moves_less_than_delta_mode():
    d = make(n=2, seed=3, target=TargetConfig(kind="static"))
    a = make(n=2, seed=3, target=TargetConfig(kind="static"), action_mode="acceleration")
    od, oa = d.reset(), a.reset()
    push = torch.full((2, 3), 0.05)
    for _ in range(5):
        od, oa = d.step(push).final_obs, a.step(push).final_obs
    assert torch.isfinite(oa).all()
    moved_d = (od[:, :3] - d.reset()[:, :3]).norm(dim=-1)
    moved_a = (oa[:, :3] - a.reset()[:, :3]).norm(dim=-1)
    assert (moved_a < 0.1 * moved_d).all()


def test_invalid_config_names_the_key():
    with pytest.raises(ValueError, match="env.num_envs"):
        ARAEnv(EnvConfig(num_envs=0))
    with pytest.raises(ValueError, match="env.action_mode"):
        ARAEnv(EnvConfig(action_mode="velocity"))
    with pytest.raises(ValueError, match="target.kind"):
        ARAEnv(target_cfg=TargetConfig(kind="lissajous"))


@pytest.mark.parametrize(("target", "disturbance"), [("drift", "none"), ("static", "base_sway")])
def test_masked_reset_matches_the_indexed_one(target: str, disturbance: str):
    """The CUDA path (masks over all envs) run on CPU against the CPU path (done envs by
    index), step by step from the same state: with short episodes and a loose success
    threshold, envs end at different steps by success and by the time limit.

    The same envs reset, with the same counters and target parameters, and every env
    that did not reset is identical bit for bit. A reset env's start differs by at most a
    float32 rounding: the masked path runs the start's IK (atan2) on all envs, the indexed
    one on the few done ones, and torch's vectorised and scalar atan2 differ in the last
    bit. So each step starts from the indexed env's state, lest that rounding grow.
    """
    def env(reset: str) -> ARAEnv:
        return ARAEnv(EnvConfig(num_envs=64, max_episode_steps=17, success_threshold=0.08),
                      TargetConfig(kind=target), DisturbanceConfig(kind=disturbance),
                      seed=3, reset=reset)

    indexed, masked = env("indexed"), env("masked")
    assert masked._reset == masked._reset_masked and indexed._reset == indexed._reset_indexed
    gen = torch.Generator().manual_seed(0)
    ended = {"terminated": 0, "truncated": 0}
    for _ in range(300):
        masked.load_state_dict(indexed.state_dict())
        action = (torch.rand(64, 3, generator=gen) * 2 - 1) * 0.05
        a, b = indexed.step(action), masked.step(action.clone())
        for field in ("terminated", "truncated", "success", "episode_length", "reward",
                      "final_obs", "episode_return", "error"):
            assert torch.equal(getattr(a, field), getattr(b, field)), field
        kept = ~a.done
        assert torch.equal(a.obs[kept], b.obs[kept])
        torch.testing.assert_close(b.obs, a.obs, rtol=0, atol=1e-6)
        for k in ("episode", "steps", "t", "target_params", "sway_params", "qd"):
            assert torch.equal(getattr(indexed, k), getattr(masked, k)), k
        torch.testing.assert_close(masked.q, indexed.q, rtol=0, atol=1e-6)
        ended["terminated"] += int(a.terminated.sum())
        ended["truncated"] += int(a.truncated.sum())
    assert ended["terminated"] > 50 and ended["truncated"] > 50, ended


def test_an_unknown_reset_mode_is_refused():
    with pytest.raises(ValueError, match="reset: must be one of auto, indexed, masked"):
        ARAEnv(EnvConfig(num_envs=2), reset="sometimes")


@pytest.mark.parametrize("disturbance", ["none", "base_sway"])
def test_compiled_step_follows_the_eager_step(disturbance):
    """``env.compile=true`` traces the same physics (egac.sim.dynamics.servo_rhs, shared
    with the scalar single env) into one graph: equal to the eager step to float32 rounding
    over a rollout with resets, with plain gravity and with the base sway's extra terms."""
    dist = DisturbanceConfig(kind=disturbance)
    eager = rollout(make(disturbance=dist, max_episode_steps=40), 100)
    compiled = rollout(make(disturbance=dist, max_episode_steps=40, compile=True), 100)
    torch.testing.assert_close(compiled, eager, rtol=0, atol=1e-4)
