"""K TD3 members whose updates run as one batched computation.

The members are stacked as egac/population/stacked.py describes (each built as its solo
:class:`egac.algos.td3.TD3`), so acting is each member's own ``act`` (μ(s) plus its
exploration noise from its own generator) and a member's checkpoint is its solo
``state_dict()``, update count and last actor loss included.

The update of all members is :meth:`egac.algos.td3.TD3._update` over the stacked tensors:
the TD target by the solo :func:`~egac.algos.td3.compute_q_target` (it broadcasts over the
member axis); the gradients of the solo losses (:func:`~egac.algos.td3.compute_loss_q` on
the twin critics, :func:`~egac.algos.td3.compute_loss_pi` on the first) written out by
egac/population/backprop.py, in the weights' own layout (egac/population/stacked.py says to
what they equal autograd's, in fp32 and bf16).
What stays per member in Python: the target smoothing draw from the member's generator,
and the delayed step — member k's actor and targets step on its own updates
``policy_delay``, 2·``policy_delay``, … (the delay is shared, but members that started
updating at their own ``learning_starts`` count differently), so the actor step runs for
the members due, under a mask of its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from egac.algos.functional import Step
from egac.algos.td3 import TD3, compute_loss_q, compute_q_target
from egac.buffer import Batch
from egac.config import Config
from egac.population import backprop
from egac.population.stacked import StackedMembers


class PopulationTD3(StackedMembers):
    """K TD3 members, stacked (module doc); the protocol of
    :class:`~egac.population.learner.PopulationLearner`, args as
    :class:`~egac.population.stacked.StackedMembers`'.

    ``update(batch, global_step, active)`` with a stacked :class:`~egac.buffer.Batch`
    (``(K, B, ...)``) returns the solo TD3's metrics, detached ``(K,)`` each, 0 for the
    inactive members: ``critic_loss``, and ``actor_loss`` (a member without an actor step
    in this update reports its last one, as solo).
    """

    ALGO = "td3"
    CRITIC_LOSS_SCALE = 1.0  # compute_loss_q: MSE₁ + MSE₂

    def __init__(self, cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                 action_bound: float, device: torch.device, impl: str = "bmm") -> None:
        super().__init__(cfgs, obs_dim, act_dim, action_bound, device, impl)
        self.bases: list[TD3]
        first = self.bases[0]
        self.policy_delay = first.variant.policy_delay
        self._smoothing_clip = first._smoothing_clip  # shared keys: the clip and the bound
        self._bound = first.action_bound
        self._smoothing = first._smoothing_std > 0.0
        self._last_actor_loss = torch.zeros(self.k, device=device)
        self._actor_spec = backprop.ActorSpec.of(first.networks["actor"],
                                                 self.param_names["actor"])
        self._step = Step(self._update, "population TD3 update", cfgs[0].algo.compile)

    def _actor_grads(self, obs: Tensor, tin: tuple[Tensor, ...]
                     ) -> tuple[list[Tensor], Tensor]:
        """∇ of Eq. 8-9 on the first critic as it is after its step (Fujimoto et al.),
        through the blend where the guide is on, and the ``(K,)`` losses, written out
        (:func:`egac.population.backprop.actor_grads`)."""
        pa = [p.detach() for p in self.params["actor"]]
        pc = [p.detach() for p in self.params["critic"]]
        transform = (lambda mu: self.blended(obs, mu, tin)) if tin else None
        return backprop.actor_grads(self._actor_spec, self._critic_specs[0], pa, pc, obs,
                                    transform, self.compute_dtype)

    def _update(self, actor_step: bool, obs: Tensor, action: Tensor, reward: Tensor,
                next_obs: Tensor, terminated: Tensor, smoothing: Tensor | None,
                mask: Tensor | None, actor_mask: Tensor | None, *tin: Tensor
                ) -> dict[str, Tensor]:
        """One critic step of the members in ``mask`` and, when ``actor_step`` (a Python
        bool: one graph each way), one actor and Polyak step of those in ``actor_mask``
        (None: all), a pure function of tensors, as :meth:`egac.algos.td3.TD3._update`;
        ``tin``: the arc guide's blend inputs of the members due (:meth:`guide_inputs`),
        the actor loss then scoring μ(s) ⊕ E(s) where the guide is on. ``(K,)`` metrics,
        not yet masked."""
        batch = Batch(obs, action, reward, next_obs, terminated)
        q_target = compute_q_target(self.target("actor"), self.target("critic"), batch,
                                    self.gamma.unsqueeze(-1), smoothing, self._smoothing_clip,
                                    self._bound)

        loss_q = self.critic_step(compute_loss_q, batch, q_target, mask)
        if not actor_step:
            return {"critic_loss": loss_q}
        grads, loss_pi = self._actor_grads(obs, tin)
        self.adam("actor", grads, actor_mask)
        self.soft_update(("actor", "critic"), actor_mask)
        return {"critic_loss": loss_q, "actor_loss": loss_pi}

    def update(self, batch: Batch, global_step: int,
               active: Sequence[bool] | None = None) -> dict[str, Tensor]:
        """One TD3 update of the ``active`` members (all when ``None``); detached ``(K,)``
        metrics, 0 for the inactive members (so that summing them stays finite)."""
        active = [True] * self.k if active is None else list(active)
        # Counted first, as solo: with delay 2 a member's actor steps on its updates 2, 4, ...
        for k, a in enumerate(active):
            self.n_updates[k] += a
        due = [a and n % self.policy_delay == 0 for a, n in zip(active, self.n_updates,
                                                                 strict=True)]
        mask, actor_mask = self.mask(active), self.mask(due)
        smoothing = None
        if self._smoothing:
            shape = batch.action.shape[1:]
            zero = torch.zeros(shape, device=self.device)
            smoothing = torch.stack([
                m._smoothing_std * torch.randn(shape, generator=m.generator, device=self.device)
                if a else zero for m, a in zip(self.bases, active, strict=True)])
        tin = self.guide_inputs(batch, global_step, due)  # after the smoothing, as solo
        metrics = self._step(any(due), batch.obs, batch.action, batch.reward, batch.next_obs,
                             batch.terminated, smoothing, mask, actor_mask, *tin)
        if "actor_loss" in metrics:
            new = metrics["actor_loss"]
            self._last_actor_loss = (new if actor_mask is None else
                                     torch.where(actor_mask, new, self._last_actor_loss))
        metrics["actor_loss"] = self._last_actor_loss
        if mask is not None:
            metrics = {n: torch.where(mask, v, torch.zeros_like(v)) for n, v in metrics.items()}
        return metrics

    # ------------------------------------------------------------------- the members
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s state in the solo TD3 format, its update count and last actor
        loss (for ``policy_delay``) set from the population's."""
        m = self.bases[k]
        m.n_updates = self.n_updates[k]
        m._last_actor_loss = self._last_actor_loss[k].clone()
        return super().member_state_dict(k)

    def load_member_state_dict(self, k: int, sd: dict[str, Any]) -> None:
        """Restore member ``k`` from its solo TD3's state dict, update count and last actor
        loss included."""
        self.members[k].load_state_dict(sd)
        m = self.bases[k]
        self.n_updates[k] = m.n_updates
        last = self._last_actor_loss.clone()  # metrics returned before may hold the old one
        last[k] = m._last_actor_loss.to(self.device)
        self._last_actor_loss = last
