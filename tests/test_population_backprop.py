"""The population update's hand-written gradients (egac/population/backprop.py) against
autograd's on the same stacked networks, bit for bit: the critic's (Eq. 7) and the actor's
through the Eg-ac blend (Eq. 8-9), with and without the critic's bound, with empty critic
branches; TD3's and SAC's twin critics on their solo losses (fp32 and bf16), and TD3's actor
on its first critic, with and without the arc guide.

Bit for bit where :data:`conftest.BIT_EQUAL_PATHS` (the Xeon on which this was built). On
the AMD CPUs the float32 products ``gᵀx`` and autograd's ``(xᵀg)ᵀ`` of the same numbers
differ in their last bits (measured 2026-12-17 on an EPYC Zen 1 and 2026-12-20 on a Zen 4;
the bf16 cases happened to agree), so there the gradients are held to rounding:
:func:`_same_gradient`."""

from __future__ import annotations

import pytest
import torch
from conftest import BIT_EQUAL_PATHS
from torch import Tensor
from torch.func import functional_call, grad_and_value, vmap

from egac.algos import sac, td3
from egac.algos.functional import in_precision
from egac.algos.td3 import compute_q_target
from egac.buffer import Batch
from egac.compose import compose_config
from egac.population import backprop
from egac.population.learner import PopulationLearner, guide_inputs, stacked_module
from egac.population.sac import make_population_learner
from egac.population.stacked import scored

pytestmark = pytest.mark.usefixtures("one_thread")


def _same_gradient(got: Tensor, want: Tensor, name: str) -> None:
    """Bit for bit where :data:`~conftest.BIT_EQUAL_PATHS`, else to float32 rounding: each
    element within 1e-5 of its value plus 1e-6 of the tensor's largest (sums of a hundred
    products, rounded in another order)."""
    if BIT_EQUAL_PATHS:
        torch.testing.assert_close(got, want, rtol=0, atol=0, msg=name)
    else:
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6 * want.abs().max().item(),
                                   msg=name)

SMALL = ["device=cpu", "algo.actor_hidden=[24,16]", "algo.critic_joint_hidden=[20]",
         "algo.batch_size=16", "algo.compile=false"]
VARIANTS = {
    "branches": ["algo.critic_state_hidden=[24,12]", "algo.critic_action_hidden=[8]"],
    "unbounded": ["algo.critic_state_hidden=[12]", "algo.critic_action_hidden=[8,8]",
                  "algo.q_bound=null"],
    "raw_action": ["algo.critic_state_hidden=[12]", "algo.critic_action_hidden=[]"],
    "raw_state": ["algo.critic_state_hidden=[]", "algo.critic_action_hidden=[8]"],
}
MEMBERS = [["seed=1"], ["seed=2", "algo.arc.eta_cap=0.5"], ["seed=3", "algo.arc.cutoff_step=5"]]


def _population(variant: str) -> PopulationLearner:
    cfgs = [compose_config(["+algo=egac", *SMALL, *VARIANTS[variant], *m]) for m in MEMBERS]
    pop = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    gen = torch.Generator().manual_seed(7)
    for ps in (pop.params["actor"], pop.params["critic"]):  # leave the initial weights
        for p in ps:
            p.add_(0.2 * torch.randn(p.shape, generator=gen))
    return pop


def _batch(k: int = 3, b: int = 16) -> Batch:
    gen = torch.Generator().manual_seed(0)
    obs = 0.1 * torch.randn(k, b, 9, generator=gen)
    return Batch(obs, 0.05 * torch.rand(k, b, 3, generator=gen) - 0.025,
                 -torch.rand(k, b, generator=gen), obs + 0.01 * torch.randn(k, b, 9, generator=gen),
                 (torch.rand(k, b, generator=gen) < 0.2).float())


def _stacked(pop: PopulationLearner, net: str, params: list[Tensor]):
    """Online network ``net`` of all members as a function of ``params``: the networks' own
    forward with every ``nn.Linear`` batched (what impl=bmm differentiated by autograd)."""
    p = dict(zip(pop.param_names[net], params, strict=True))
    module = stacked_module(pop.nets[net], pop.k)
    return lambda *x: functional_call(module, p, x)


def _autograd(pop: PopulationLearner, net: str, loss) -> tuple[list[Tensor], Tensor]:
    """∇ of ``loss(network)`` summed over members by autograd over the stacked module."""
    def total(ps: list[Tensor]) -> tuple[Tensor, Tensor]:
        losses = loss(_stacked(pop, net, ps))
        return losses.sum(), losses.detach()

    grads, (_, losses) = grad_and_value(total, has_aux=True)(list(pop.params[net]))
    return grads, losses


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_hand_written_critic_gradients_equal_autograds(variant: str) -> None:
    pop = _population(variant)
    batch = _batch()
    with torch.no_grad():
        y = compute_q_target(pop._fn("actor", pop.targets["actor"], True),
                             pop._fn("critic", pop.targets["critic"], True), batch,
                             pop.gamma.unsqueeze(-1))
    want, want_losses = _autograd(
        pop, "critic", lambda q: (q(batch.obs, batch.action) - y).pow(2).mean(-1))
    got, losses = pop._critic_grads(pop.params["critic"], pop.targets["actor"],
                                    pop.targets["critic"], batch)
    torch.testing.assert_close(losses, want_losses, rtol=1e-6, atol=0)
    assert len(got) == len(want)
    for name, g, w in zip(pop.param_names["critic"], got, want, strict=True):
        assert g.shape == w.shape and g.is_contiguous(), name
        assert w.abs().max() > 0, name  # a gradient that is there to compare
        _same_gradient(g, w, name)


@pytest.mark.parametrize("variant", ["branches", "unbounded", "raw_action"])
@pytest.mark.parametrize("guided", [True, False])
def test_hand_written_actor_gradients_equal_autograds(variant: str, guided: bool) -> None:
    pop = _population(variant)
    batch = _batch()
    step = 10  # member 2's guide is off (cutoff 5): its loss is DDPG's
    tin = guide_inputs(pop.guides, batch, step, [True] * 3) if guided else ()
    if guided:
        assert tin[2].tolist() == [True, True, False]
    pc = [p.detach() for p in pop.params["critic"]]
    critic = _stacked(pop, "critic", pc)

    def loss(actor) -> Tensor:
        a = actor(batch.obs)
        if tin:
            a = pop._masked_blend(batch.obs, a, *tin)
        return -critic(batch.obs, a).mean(-1)

    want, want_losses = _autograd(pop, "actor", loss)
    got, losses = pop._actor_grads(pop.params["actor"], pc, batch.obs, tin)
    torch.testing.assert_close(losses, want_losses, rtol=1e-6, atol=0)
    for name, g, w in zip(pop.param_names["actor"], got, want, strict=True):
        assert g.shape == w.shape and g.is_contiguous(), name
        assert w.abs().max() > 0, name
        _same_gradient(g, w, name)


# --------------------------------------------------------------- TD3 and SAC: twin critics
def _stacked_members(algo: str, variant: str, *extra: str):
    """A TD3 or SAC population of three members (distinct seeds and learning rates) with
    weights moved off their initial values."""
    cfgs = [compose_config([f"+algo={algo}", *SMALL, *VARIANTS[variant], f"seed={s}",
                            f"algo.lr_critic={lr}", *extra])
            for s, lr in ((1, 1e-3), (2, 3e-4), (3, 1e-4))]
    pop = make_population_learner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    gen = torch.Generator().manual_seed(7)
    for ps in (pop.params["actor"], pop.params["critic"]):
        for p in ps:
            p.add_(0.2 * torch.randn(p.shape, generator=gen))
    return pop


@pytest.mark.parametrize(("variant", "precision"), [
    ("branches", "fp32"), ("unbounded", "fp32"), ("raw_state", "fp32"), ("branches", "bf16")])
@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_hand_written_twin_critic_gradients_equal_autograds_of_the_solo_loss(
        algo: str, variant: str, precision: str) -> None:
    """bf16: the products in bfloat16, as the stacked network runs them under autocast
    (:func:`egac.algos.functional.in_precision`, what the population ran before). The TD3
    population uses these gradients, and SAC's in bf16 (with ``scale`` ½)."""
    pop = _stacked_members(algo, variant)
    batch = _batch()
    y = -torch.rand(3, 16, generator=torch.Generator().manual_seed(3))
    loss_q = {"td3": td3.compute_loss_q, "sac": sac.compute_loss_q}[algo]
    names = pop.param_names["critic"]
    module = stacked_module(pop.bases[0].networks["critic"], pop.k)

    def total(pc: list[Tensor]) -> tuple[Tensor, Tensor]:  # the code this replaced
        critic = in_precision(lambda *x: functional_call(
            module, dict(zip(names, pc, strict=True)), x), precision, torch.device("cpu"))
        q1, q2 = critic(batch.obs, batch.action)
        losses = vmap(lambda q1, q2, y: loss_q(scored(q1, q2), batch, y))(q1, q2, y)
        return losses.sum(), losses.detach()

    want, (_, want_losses) = grad_and_value(total, has_aux=True)(list(pop.params["critic"]))
    dt = torch.bfloat16 if precision == "bf16" else torch.float32
    twin = pop.bases[0].networks["critic"]
    specs = (backprop.CriticSpec.of(twin.q1, names, "q1."),
             backprop.CriticSpec.of(twin.q2, names, "q2."))
    got, losses = backprop.twin_critic_grads(specs, list(pop.params["critic"]),
                                             batch.obs, batch.action, y,
                                             {"td3": 1.0, "sac": 0.5}[algo], dt)
    torch.testing.assert_close(losses, want_losses, rtol=0, atol=0)
    assert len(got) == len(want) == len(names)
    for name, g, w in zip(names, got, want, strict=True):
        assert g.shape == w.shape and g.is_contiguous(), name
        assert w.abs().max() > 0, name
        _same_gradient(g, w, name)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("guided", [True, False])
def test_hand_written_td3_actor_gradients_equal_autograds_on_the_first_critic(
        guided: bool, precision: str) -> None:
    """bf16: against autograd under autocast (what the population ran before), to bf16
    rounding: the written-out actor takes tanh of its head's float32 output, where autocast
    takes it in bfloat16 (DDPG's population does the same)."""
    extra = [f"algo.precision={precision}"]
    if guided:  # Eg-TD3: the arc guide on TD3, member 2 past its cutoff
        cfgs = [compose_config(["+algo=td3", "algo.guide=arc", *SMALL, *VARIANTS["branches"],
                                *extra, *m]) for m in MEMBERS]
        pop = make_population_learner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    else:
        pop = _stacked_members("td3", "branches", *extra)
    batch = _batch()
    tin = pop.guide_inputs(batch, 10, [True] * 3) if guided else ()
    if guided:
        assert tin[2].tolist() == [True, True, False]
    names_a, names_c = pop.param_names["actor"], pop.param_names["critic"]
    pc = [p.detach() for p in pop.params["critic"]]
    actor_m = stacked_module(pop.bases[0].networks["actor"], pop.k)
    q1 = {n.removeprefix("q1."): p for n, p in zip(names_c, pc, strict=True)
          if n.startswith("q1.")}
    q1_m = stacked_module(pop.bases[0].networks["critic"].q1, pop.k)
    obs = batch.obs
    cpu = torch.device("cpu")
    critic = in_precision(lambda o, a: functional_call(q1_m, q1, (o, a)), precision, cpu)

    def total(pa: list[Tensor]) -> tuple[Tensor, Tensor]:  # the code this replaced
        actor = in_precision(lambda o: functional_call(
            actor_m, dict(zip(names_a, pa, strict=True)), (o,)), precision, cpu)
        q = critic(obs, pop.blended(obs, actor(obs), tin))
        losses = vmap(lambda q: td3.compute_loss_pi(scored(q), scored(q), obs))(q)
        return losses.sum(), losses.detach()

    want, (_, want_losses) = grad_and_value(total, has_aux=True)(list(pop.params["actor"]))
    transform = (lambda mu: pop.blended(obs, mu, tin)) if tin else None
    got, losses = backprop.actor_grads(pop._actor_spec, pop._critic_specs[0],
                                       list(pop.params["actor"]), pc, obs, transform,
                                       pop.compute_dtype)
    if precision == "fp32":
        torch.testing.assert_close(losses, want_losses, rtol=0, atol=0)
    else:
        torch.testing.assert_close(losses, want_losses, rtol=1e-2, atol=1e-5)
    for name, g, w in zip(names_a, got, want, strict=True):
        assert g.shape == w.shape and g.is_contiguous() and g.dtype == torch.float32, name
        assert w.abs().max() > 0, name
        if precision == "fp32":
            _same_gradient(g, w, name)
        else:
            # measured 2026-12-21 on the Zen 4: 0.05-0.5 % (bf16's unit roundoff: 0.4 %)
            err = ((g - w).norm() / w.norm()).item()
            assert err < 1e-2, (name, err)


def test_td3_populations_and_bf16_sac_ones_write_their_critic_gradients_out() -> None:
    """TD3 in fp32 and bf16, SAC in bf16 (egac/population/stacked.py), in the compute
    dtype of ``algo.precision``; SAC in fp32 keeps autograd's."""
    def pop(algo: str, *extra: str):
        cfgs = [compose_config([f"+algo={algo}", *SMALL, f"seed={s}", *extra]) for s in (1, 2)]
        return make_population_learner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")

    assert pop("td3").written_out and pop("td3").compute_dtype == torch.float32
    assert not pop("sac").written_out
    for algo in ("td3", "sac"):
        bf16 = pop(algo, "algo.precision=bf16")
        assert bf16.written_out and bf16.compute_dtype == torch.bfloat16


def test_hand_written_sac_policy_gradients_equal_autograds_vjp() -> None:
    """SAC's squashed Gaussian policy (:func:`egac.population.backprop.gaussian_policy`)
    against :func:`torch.func.vjp` of the stacked actor, which the SAC population uses in
    fp32: the sample and log-density equal, the weight gradients of arbitrary cotangents to
    float32 rounding (∂ log π/∂u is written as 2 tanh u, autograd goes through softplus).
    In bf16, against autocast's: within bf16 rounding, and nearer the float32 gradients
    than autocast's own (the written-out squash and log-density run in float32)."""
    pop = _stacked_members("sac", "branches")
    gen = torch.Generator().manual_seed(11)
    obs = _batch().obs
    eps = torch.randn(3, 16, 3, generator=gen)
    cot = (torch.randn(3, 16, 3, generator=gen), torch.randn(3, 16, generator=gen))
    names = pop.param_names["actor"]
    module = stacked_module(pop.bases[0].networks["actor"], pop.k)
    pa = [p.detach() for p in pop.params["actor"]]
    spec = backprop.GaussianActorSpec.of(pop.bases[0].networks["actor"], names)

    def autograd(precision: str) -> tuple[tuple[Tensor, Tensor], list[Tensor]]:
        def policy(ps: list[Tensor]) -> tuple[Tensor, Tensor]:
            return in_precision(lambda o: functional_call(
                module, dict(zip(names, ps, strict=True)), (o,), {"eps": eps}), precision,
                torch.device("cpu"))(obs)
        out, pullback = torch.func.vjp(policy, pa)
        return out, pullback(cot)[0]

    def written(dt: torch.dtype) -> tuple[tuple[Tensor, Tensor], list[Tensor]]:
        out, pullback = backprop.gaussian_policy(spec, pa, obs, eps, dt)
        return out, pullback(cot)[0]

    (a32, lp32), want = autograd("fp32")
    (a, lp), got = written(torch.float32)
    torch.testing.assert_close(a, a32, rtol=0, atol=0)
    torch.testing.assert_close(lp, lp32, rtol=1e-6, atol=1e-6)
    assert len(got) == len(want) == len(names)
    for name, g, w in zip(names, got, want, strict=True):
        assert g.shape == w.shape and g.is_contiguous() and g.dtype == torch.float32, name
        assert w.abs().max() > 0, name
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-6 * w.abs().max().item(),
                                   msg=name)

    def err(gs: list[Tensor], ws: list[Tensor]) -> float:
        return (torch.stack([(g - w).norm() for g, w in zip(gs, ws, strict=True)]).norm()
                / torch.stack([w.norm() for w in ws]).norm()).item()

    (a_ac, lp_ac), autocast = autograd("bf16")
    (a_bf, lp_bf), got_bf = written(torch.bfloat16)
    assert err([a_bf, lp_bf], [a_ac, lp_ac]) < 2e-2
    # measured 2026-12-21 on the Zen 4: 1-2 % against autocast's, whose own error from
    # the float32 gradients is ~2× the written-out one's
    assert err(got_bf, autocast) < 5e-2
    assert err(got_bf, want) < err(autocast, want)
