"""The one update per learner (egac/algos/functional.py), compiled and not.

Compiled, the update computes what it computes uncompiled: compiled kernels reorder
floating-point sums, so the comparison is to rounding (float32 updates agree to ~1e-7 per
step; Adam turns that into ~lr where a gradient is exactly rounding noise, which takes many
more steps than these tests make). Dropout masks must be identical: the compiled graph
draws them from the global RNG as uncompiled code does. Its Adam is ``torch.optim.Adam``'s
algorithm, and its state loads from and into ``torch.optim.Adam``'s format.
"""

from __future__ import annotations

import io
import logging
from typing import Any

import pytest
import torch
from torch import Tensor

from egac.algos import DDPG, SAC, TD3, DDPGConfig, SACConfig, TD3Config
from egac.algos.egac import EgAC, EgACConfig
from egac.algos.functional import Adam, adam_step, grads_and_value, realized, vjp_of
from egac.algos.guide import ARCConfig
from egac.buffer import Batch

OBS, ACT, BOUND = 9, 3, 0.05
NETS: dict[str, Any] = dict(actor_hidden=[32, 32], critic_state_hidden=[32],
                            critic_action_hidden=[32], critic_joint_hidden=[32],
                            batch_size=32, learning_starts=32, buffer_size=1000)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def batch(seed: int, n: int = 32) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=0.1 * torch.randn(n, OBS, generator=g),
                 action=(torch.rand(n, ACT, generator=g) * 2 - 1) * BOUND,
                 reward=-torch.rand(n, generator=g),
                 next_obs=0.1 * torch.randn(n, OBS, generator=g),
                 terminated=(torch.rand(n, generator=g) < 0.3).float())


def make(algo: str, compiled: bool, **kw: Any) -> DDPG | SAC | EgAC:
    if algo == "ddpg":
        return DDPG(OBS, ACT, BOUND, DDPGConfig(**NETS, compile=compiled, **kw), seed=5)
    if algo == "td3":
        return TD3(OBS, ACT, BOUND, TD3Config(**NETS, compile=compiled, **kw), seed=5)
    if algo == "sac":
        return SAC(OBS, ACT, BOUND, SACConfig(**NETS, compile=compiled, **kw), seed=5)
    return EgAC(OBS, ACT, BOUND, EgACConfig(**NETS, compile=compiled, **kw), seed=5)


def run(learner: DDPG | SAC | EgAC, steps: list[int]) -> list[dict[str, Tensor]]:
    torch.manual_seed(123)  # the global RNG that dropout draws from
    return [learner.update(batch(i), step) for i, step in enumerate(steps)]


def state(learner: DDPG | SAC | EgAC) -> dict[str, Tensor]:
    inner = getattr(learner, "ddpg", learner)
    out = {f"actor.{k}": v for k, v in inner.actor.state_dict().items()}
    out |= {f"critic.{k}": v for k, v in inner.critic.state_dict().items()}
    out |= {f"critic_target.{k}": v for k, v in inner.critic_target.state_dict().items()}
    for name, opt in (("actor_opt", inner.actor_opt), ("critic_opt", inner.critic_opt)):
        for i, st in opt.state_dict()["state"].items():
            out |= {f"{name}.{i}.{k}": v for k, v in st.items()}
    if isinstance(inner, SAC):
        out["log_ent_coef"] = inner.log_ent_coef.detach()
    return out


CASES = [
    pytest.param("ddpg", {"dropout": 0.5}, [100] * 4, id="ddpg-dropout"),
    pytest.param("sac", {}, [100] * 4, id="sac-auto-alpha"),
    # Delay 2: an update with the actor step, one without, twice (two graphs).
    pytest.param("td3", {}, [100] * 4, id="td3"),
    # The guide on for two updates, then past the cutoff (a second graph without the blend).
    pytest.param("egac", {"arc": ARCConfig(eta_cap=0.5, cutoff_step=102)}, [100, 101, 102, 103],
                 id="egac-guided-then-off"),
]


@pytest.mark.parametrize(("algo", "kw", "steps"), CASES)
def test_compiled_update_matches_the_uncompiled_update(algo: str, kw: dict[str, Any],
                                                  steps: list[int]) -> None:
    plain, compiled = make(algo, False, **kw), make(algo, True, **kw)
    m_plain, m_compiled = run(plain, steps), run(compiled, steps)
    assert compiled.compile_seconds is not None and compiled.compile_seconds > 0
    for a, b in zip(m_plain, m_compiled, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert b[k].shape == () and not b[k].requires_grad
            torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-6, msg=k)
    s_plain, s_compiled = state(plain), state(compiled)
    assert s_plain.keys() == s_compiled.keys()
    for k, v in s_plain.items():
        torch.testing.assert_close(s_compiled[k], v, rtol=1e-5, atol=1e-5, msg=k)
    # It learned: the parameters moved (the comparison above is not between two no-ops).
    fresh = state(make(algo, False, **kw))
    assert any(not torch.equal(fresh[k], v) for k, v in s_compiled.items() if "actor." in k)


def snapshot(learner: DDPG) -> bytes:
    """A copy of the checkpoint (state_dict() holds the live tensors), as a file holds it."""
    f = io.BytesIO()
    torch.save(learner.state_dict(), f)
    return f.getvalue()


def restore(data: bytes) -> dict[str, Any]:
    return torch.load(io.BytesIO(data), weights_only=True)


def test_compiled_learner_checkpoints_and_resumes_exactly() -> None:
    a = make("ddpg", True)
    run(a, [100] * 3)
    saved = snapshot(a)
    assert restore(saved)["actor_opt"]["state"][0]["step"].item() == 3  # Adam's own format
    cont = [a.update(batch(10 + i), 100) for i in range(2)]

    b = make("ddpg", True)
    b.load_state_dict(restore(saved))
    again = [b.update(batch(10 + i), 100) for i in range(2)]
    for x, y in zip(cont, again, strict=True):
        assert all(torch.equal(x[k], y[k]) for k in x)
    assert all(torch.equal(v, state(b)[k]) for k, v in state(a).items())

    # The uncompiled learner reads the same checkpoint and continues from the same state.
    c = make("ddpg", False)
    c.load_state_dict(restore(saved))
    plain_cont = [c.update(batch(10 + i), 100) for i in range(2)]
    assert c.actor_opt.state_dict()["state"][0]["step"].item() == 5
    for x, y in zip(cont, plain_cont, strict=True):
        torch.testing.assert_close(y["critic_loss"], x["critic_loss"], rtol=1e-5, atol=1e-6)


class Untraceable:
    """An action transform that leaves the graph (a host round trip): fullgraph fails."""

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor]:
        return (batch.obs[:, :ACT],)

    def __call__(self, obs: Tensor, mu: Tensor, c: Tensor) -> Tensor:
        return mu + 0.0 * torch.tensor(c.tolist())


def test_a_failed_compile_falls_back_to_eager_with_a_warning(
        caplog: pytest.LogCaptureFixture) -> None:
    cfg = DDPGConfig(**NETS)
    compiled = DDPG(OBS, ACT, BOUND, cfg, seed=5, action_transform=Untraceable())
    plain = DDPG(OBS, ACT, BOUND, DDPGConfig(**NETS, compile=False), seed=5,
                 action_transform=Untraceable())
    with caplog.at_level(logging.WARNING, logger="egac.algos.functional"):
        m_c = run(compiled, [100, 100])
    assert "DDPG update: torch.compile failed" in caplog.text
    assert "algo.compile=false" in caplog.text
    assert "running the update uncompiled" in caplog.text
    assert compiled.compile_seconds is None
    m_e = run(plain, [100, 100])
    # Nothing ran half-way before the failure: the fallback gives the uncompiled results.
    for a, b in zip(m_e, m_c, strict=True):
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert all(torch.equal(v, state(compiled)[k]) for k, v in state(plain).items())


def test_learners_share_the_compiled_graph_and_keep_their_own_state() -> None:
    # Parameters and optimiser state are graph inputs, not constants: a second learner
    # reuses the first one's compiled code and updates only its own tensors.
    a, b, plain = make("ddpg", True), make("ddpg", True), make("ddpg", False)
    a.update(batch(0), 100)
    a_before = state(a)
    b.update(batch(1), 100)
    plain.update(batch(1), 100)
    assert all(torch.equal(v, state(a)[k]) for k, v in a_before.items())
    for k, v in state(plain).items():
        torch.testing.assert_close(state(b)[k], v, rtol=1e-5, atol=1e-6, msg=k)


def test_more_graphs_than_dynamos_default_limit_still_compile(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Each batch shape is a graph of its own, shared by all DDPG learners of the process;
    # dynamo's default limit of 8 per code object would fail the ninth (fullgraph) and
    # silently leave a notebook or test session on the uncompiled update. The limit is
    # dynamo's, whichever backend compiles the captured graphs: the "eager" backend
    # (dynamo's capture and guards, no Inductor codegen) keeps the ten graphs from taking
    # ~3 min of C++ compiles on a slow CPU (with RECOMPILE_LIMIT = 8 this fails the same).
    compile_ = torch.compile
    monkeypatch.setattr(torch, "compile", lambda fn, *, options=None, **kw: compile_(
        fn, backend="eager", **kw))
    tiny = {**NETS, "actor_hidden": [8], "critic_state_hidden": [], "critic_action_hidden": [],
            "critic_joint_hidden": [8], "batch_size": 8, "learning_starts": 8}
    for n in range(9, 19):
        agent = DDPG(OBS, ACT, BOUND, DDPGConfig(**tiny), seed=n)
        agent.update(batch(n, n=n), 100)
        assert agent.compile_seconds is not None, f"batch of {n}: fell back to uncompiled"


class UntraceableLater(Untraceable):
    """The identity until step 200, then the untraceable blend: a second graph fails."""

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor] | None:
        return None if global_step < 200 else super().inputs(batch, global_step)


def test_a_later_graph_that_fails_to_compile_falls_back_too(
        caplog: pytest.LogCaptureFixture) -> None:
    # E.g. Eg-ac's second graph at its cutoff: the run must go on, uncompiled.
    compiled = DDPG(OBS, ACT, BOUND, DDPGConfig(**NETS), seed=5,
                    action_transform=UntraceableLater())
    plain = DDPG(OBS, ACT, BOUND, DDPGConfig(**NETS, compile=False), seed=5,
                 action_transform=UntraceableLater())
    steps = [100, 100, 200, 200]
    with caplog.at_level(logging.WARNING, logger="egac.algos.functional"):
        m_c = run(compiled, steps)
    assert compiled.compile_seconds is not None  # the first graph compiled and ran
    assert "torch.compile failed" in caplog.text and not compiled._step.compiled
    m_e = run(plain, steps)
    for a, b in zip(m_e, m_c, strict=True):
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-6, msg=k)


def test_adam_step_is_torch_optim_adams_step() -> None:
    g = torch.Generator().manual_seed(0)
    params = [torch.randn(5, 3, generator=g), torch.randn(7, generator=g)]
    ours = [p.clone() for p in params]
    theirs = [p.clone().requires_grad_(True) for p in params]
    adam = Adam(ours, lr=3e-3, betas=(0.8, 0.99), eps=1e-6)
    reference = torch.optim.Adam(theirs, lr=3e-3, betas=(0.8, 0.99), eps=1e-6)
    for _ in range(20):
        grads = [torch.randn(p.shape, generator=g) * 1e-2 for p in params]
        adam_step(adam, adam.tensors(), grads)
        for p, grad in zip(theirs, grads, strict=True):
            p.grad = grad.clone()
        reference.step()
    for a, b in zip(ours, theirs, strict=True):
        torch.testing.assert_close(a, b.detach(), rtol=1e-6, atol=1e-7)
    # The state dicts have one format: each loads into the other.
    ours_sd, theirs_sd = adam.state_dict(), reference.state_dict()
    assert ours_sd["state"].keys() == theirs_sd["state"].keys()
    for i, st in theirs_sd["state"].items():
        assert ours_sd["state"][i]["step"].item() == st["step"].item() == 20
        torch.testing.assert_close(ours_sd["state"][i]["exp_avg_sq"], st["exp_avg_sq"])
    fresh = Adam([p.clone() for p in params], lr=3e-3, betas=(0.8, 0.99), eps=1e-6)
    fresh.load_state_dict(theirs_sd)
    torch.testing.assert_close(fresh.exp_avg[0], theirs_sd["state"][0]["exp_avg"])
    assert fresh.step.item() == 20
    again = torch.optim.Adam([p.clone().requires_grad_(True) for p in params], lr=3e-3)
    again.load_state_dict(ours_sd)
    assert again.state_dict()["state"][1]["step"].item() == 20


def _pow_loop_extents(code: str) -> list[int]:
    """The largest loop extent of each generated C++ kernel of ``code`` that computes a
    ``pow`` (1: a kernel without loops)."""
    import re

    kernels = code.split("async_compile.cpp_pybinding(")[1:]
    return [max([int(n) for n in re.findall(r"< ?static_cast<int64_t>\((\d+)L\)", k)] or [1])
            for k in (k.split("\'\'\')")[0] for k in kernels) if "pow" in k]


def test_compiled_adam_computes_its_bias_corrections_once_not_per_parameter() -> None:
    # Inductor inlined the float64 pow of the step count into every vectorised Adam loop:
    # two libm calls per 16 parameters. Through realized() they are computed once, by one
    # kernel, with the same expression: the compiled step equals the uncompiled one.
    from torch._inductor.utils import run_and_get_code

    from egac.population.learner import masked_adam_

    g = torch.Generator().manual_seed(0)
    shapes = [(64, 64), (1024,), (3, 16)]
    params = [torch.randn(s, generator=g) for s in shapes]
    grads = [torch.randn(s, generator=g) * 1e-2 for s in shapes]
    eager, compiled = (Adam([p.clone() for p in params], lr=1e-3) for _ in range(2))
    for _ in range(3):
        adam_step(eager, eager.tensors(), grads)
    torch._dynamo.reset()
    step = torch.compile(adam_step, fullgraph=True)
    for _ in range(2):
        step(compiled, compiled.tensors(), grads)
    _, (code,) = run_and_get_code(step, compiled, compiled.tensors(), grads)
    assert _pow_loop_extents(code) == [1], code  # one scalar kernel: β₁ᵗ and β₂ᵗ
    for a, b in zip(compiled.params, eager.params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)

    # The population's masked Adam over stacked (K, ...) tensors, K = 3.
    stacked = [torch.randn((3, *s), generator=g) for s in shapes]
    sgrads = [torch.randn((3, *s), generator=g) * 1e-2 for s in shapes]
    state = [[torch.zeros_like(p) for p in stacked] for _ in range(2)]
    args = (stacked, sgrads, *state, torch.ones(3), torch.full((3,), 1e-3, dtype=torch.float64),
            (0.9, 0.999), 1e-8, torch.tensor([True, False, True]))
    torch._dynamo.reset()
    _, (code,) = run_and_get_code(torch.compile(masked_adam_, fullgraph=True), *args)
    assert _pow_loop_extents(code) == [3], code  # one kernel over the K step counts
    torch._dynamo.reset()


def test_realized_is_the_identity() -> None:
    x = torch.randn(5, dtype=torch.float64)
    y = realized(x)
    assert y.dtype == x.dtype and torch.equal(y, x) and y.data_ptr() != x.data_ptr()


def test_adam_refuses_a_state_for_other_tensors() -> None:
    adam = Adam([torch.zeros(3), torch.zeros(2)], lr=1e-3)
    other = torch.optim.Adam([torch.zeros(3, requires_grad=True)], lr=1e-3)
    with pytest.raises(ValueError, match="state for \\[1\\] tensors, this optimiser has 2"):
        adam.load_state_dict(other.state_dict())


def test_an_error_while_the_compiled_update_runs_is_raised_not_rerun() -> None:
    # E.g. out of memory after the critic's Adam step: re-running it uncompiled would
    # apply that step twice, so only compile errors fall back.
    agent = make("ddpg", True)

    def mid_graph(*args: Any) -> Any:
        raise RuntimeError("CUDA out of memory (simulated)")

    agent._step._compiled = mid_graph
    before = state(agent)
    with pytest.raises(RuntimeError, match="out of memory"):
        agent.update(batch(0), 100)
    assert agent._step.compiled  # still compiled: not silently switched off
    assert all(torch.equal(v, state(agent)[k]) for k, v in before.items())


def test_eager_gradients_by_plain_autograd_are_torch_funcs_bit_for_bit() -> None:
    # The eager update's gradients (grads_and_value, vjp_of) against torch.func's, on a
    # small network with dropout (the same mask drawn on both sides), a pytree of
    # parameters with one that nothing depends on, and a loss of two tensor arguments.
    from torch.func import functional_call, grad_and_value, vjp

    net = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.ReLU(), torch.nn.Dropout(0.5),
                              torch.nn.Linear(16, 2))
    params = {n: p.detach() for n, p in net.named_parameters()}
    params["unused"] = torch.randn(3)
    x = torch.randn(32, 5)

    def loss(ps: dict[str, Tensor], scale: Tensor) -> Tensor:
        ps = {k: v for k, v in ps.items() if k != "unused"}
        return (functional_call(net, ps, (x,)).tanh() * scale).square().mean()

    scale = torch.tensor(1.7)
    for argnums in (0, (0, 1)):
        torch.manual_seed(3)
        want_g, want_v = grad_and_value(loss, argnums=argnums)(params, scale)
        torch.manual_seed(3)
        got_g, got_v = grads_and_value(loss, params, scale, argnums=argnums)
        assert torch.equal(got_v, want_v) and not got_v.requires_grad
        want, got = (want_g, got_g) if argnums == 0 else (want_g[0], got_g[0])
        assert want.keys() == got.keys()
        assert all(torch.equal(got[k], want[k]) for k in want)
        assert torch.equal(got["unused"], torch.zeros(3))
        if argnums != 0:
            assert torch.equal(got_g[1], want_g[1])

    def policy(ps: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        out = functional_call(net, {k: v for k, v in ps.items() if k != "unused"}, (x,))
        return out.tanh(), out.square().sum(-1)

    torch.manual_seed(4)
    (want_a, want_b), want_pull = vjp(policy, params)
    torch.manual_seed(4)
    (got_a, got_b), got_pull = vjp_of(policy, params)
    assert torch.equal(got_a, want_a) and torch.equal(got_b, want_b)
    cts = (torch.randn(32, 2), torch.randn(32))
    (want,), (got,) = want_pull(cts), got_pull(cts)
    assert all(torch.equal(got[k], want[k]) for k in want)
    # A loss that depends on none of them (an actor loss through a detached transform).
    grads, value = grads_and_value(lambda ps: x.sum(), params)
    assert all(torch.equal(g, torch.zeros_like(params[k])) for k, g in grads.items())
    assert torch.equal(value, x.sum())


def test_the_eager_gradients_under_vmap_are_torch_funcs() -> None:
    # Inside a torch.func transform (members stacked under vmap) the helper is torch.func's
    # grad_and_value itself: plain autograd cannot run there.
    from torch.func import grad_and_value, vmap

    w, x = torch.randn(4, 3), torch.randn(4, 3)

    def loss(w: Tensor, x: Tensor) -> Tensor:
        return (w * x).sin().sum()

    got_g, got_v = vmap(lambda w, x: grads_and_value(loss, w, x))(w, x)
    want_g, want_v = vmap(grad_and_value(loss))(w, x)
    assert torch.equal(got_g, want_g) and torch.equal(got_v, want_v)


def test_the_eager_gradients_follow_torch_func_where_plain_autograd_would_differ() -> None:
    from torch.func import grad_and_value

    w = torch.randn(3)
    with torch.inference_mode():  # no graph is recorded there: torch.func's own answer
        got, _ = grads_and_value(lambda w: (w * w).sum(), w)
        want, _ = grad_and_value(lambda w: (w * w).sum())(w)
    assert torch.equal(got, want) and torch.equal(got, 2 * w)
    got, _ = grads_and_value(lambda a, b: (a * b).sum(), w, 2 * w, argnums=-1)
    assert torch.equal(got, w)
    with pytest.raises(RuntimeError, match="scalar"):
        grads_and_value(lambda w: w * 2, w)


def test_the_eager_functional_call_is_torch_funcs_bit_for_bit() -> None:
    from egac.algos.functional import functional_call
    from egac.nets import SquashedGaussianActor, TwinCritic

    torch.manual_seed(0)
    critic = TwinCritic(9, 3, (16, 16), (16,), (16,), dropout=0.3)
    actor = SquashedGaussianActor(9, 3, (16, 16))
    obs, act, eps = torch.randn(20, 9), torch.randn(20, 3), torch.randn(20, 3)
    for module, args, kwargs in ((critic, (obs, act), None), (actor, (obs,), {"eps": eps})):
        own = {k: v.clone() for k, v in module.state_dict().items()}
        params = {k: (v.detach() + 0.01).requires_grad_() for k, v in module.named_parameters()}
        outs = {}
        for name, call in (("ours", functional_call), ("torch.func", torch.func.functional_call)):
            torch.manual_seed(1)  # dropout draws the same mask on both sides
            out = call(module, params, args, kwargs)
            loss = sum(o.square().sum() for o in out)
            outs[name] = (out, torch.autograd.grad(loss, list(params.values())))
        (a, ga), (b, gb) = outs["ours"], outs["torch.func"]
        assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
        assert all(torch.equal(x, y) for x, y in zip(ga, gb, strict=True))
        # The module's own parameters are back, also after a call that raised.
        with pytest.raises(RuntimeError):
            functional_call(module, params, (torch.randn(2, 5),) * len(args), kwargs)
        assert all(torch.equal(v, own[k]) for k, v in module.state_dict().items())
        assert all(isinstance(p, torch.nn.Parameter) for p in module.parameters())
    # Some parameters only: the others are the module's own, as with torch.func.
    part = {"q1.head.bias": torch.ones(1)}
    assert all(torch.equal(x, y) for x, y in zip(
        functional_call(critic.eval(), part, (obs, act)),
        torch.func.functional_call(critic, part, (obs, act)), strict=True))


def test_the_eager_functional_call_follows_torch_func_when_traced_or_tied() -> None:
    from egac.algos import functional

    tied = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Linear(4, 4))
    tied[1].weight = tied[0].weight  # one tensor under two names
    assert functional._slots(tied) is None
    x, w = torch.randn(3, 4), torch.randn(4, 4)
    for params in ({"0.weight": w}, {"1.weight": w}):  # torch.func ties the other name too
        assert torch.equal(functional.functional_call(tied, params, (x,)),
                           torch.func.functional_call(tied, params, (x,)))
    lin = torch.nn.Linear(4, 2)
    stacked = {"weight": torch.randn(5, 2, 4), "bias": torch.randn(5, 2)}
    out = torch.func.vmap(lambda p: functional.functional_call(lin, p, (x,)))(stacked)
    assert torch.equal(out, torch.func.vmap(
        lambda p: torch.func.functional_call(lin, p, (x,)))(stacked))


def test_the_eager_functional_call_sees_a_module_changed_since_its_last_call() -> None:
    from egac.algos import functional

    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    x = torch.randn(3, 4)
    functional.functional_call(net, dict(net.named_parameters()), (x,))
    net[2] = torch.nn.Linear(4, 2)  # a new head after the first call
    params = {k: v + 1.0 for k, v in net.named_parameters()}
    assert torch.equal(functional.functional_call(net, params, (x,)),
                       torch.func.functional_call(net, params, (x,)))
    net.register_buffer("scale", torch.ones(1))  # buffers: torch.func's semantics
    assert functional._slots(net) is None


def test_adam_takes_the_foreach_form_for_float32_and_float64_only() -> None:
    from egac.algos.functional import _foreach_applies

    for dtype, expected in ((torch.float32, True), (torch.float64, True),
                            (torch.bfloat16, False), (torch.float16, False)):
        assert _foreach_applies([torch.zeros(2, dtype=dtype)]) is expected, dtype
    assert not _foreach_applies([torch.zeros(2), torch.zeros(2, dtype=torch.float64)])
    assert not _foreach_applies([])
