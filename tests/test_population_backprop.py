"""The population update's hand-written gradients (egac/population/backprop.py) against
autograd's on the same stacked networks, bit for bit: the critic's (Eq. 7) and the actor's
through the Eg-ac blend (Eq. 8-9), with and without the critic's bound, with empty critic
branches."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor
from torch.func import functional_call, grad_and_value

from egac.algos.td3 import compute_q_target
from egac.buffer import Batch
from egac.compose import compose_config
from egac.population.learner import PopulationLearner, guide_inputs, stacked_module

pytestmark = pytest.mark.usefixtures("one_thread")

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
        torch.testing.assert_close(g, w, rtol=0, atol=0, msg=name)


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
        torch.testing.assert_close(g, w, rtol=0, atol=0, msg=name)
