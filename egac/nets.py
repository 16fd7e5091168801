"""Actor and critic networks (paper Section 3.2, Fig. 5, setting 6).

Shapes: ``B`` is the batch size (or the number of environments when acting).

Which mode each network runs in (the learners in :mod:`egac.algos` switch them; dropout
is the only layer that cares):

- acting (``act``): the online actor in **eval** mode, so dropout is off and exploration
  comes only from the explicit noise g(t) (DDPG) or the policy's own sampling (SAC);
- TD targets: the target actor and target critic(s) are **always in eval** mode, so the
  bootstrap Q'(s', μ'(s')) is deterministic (as Stable-Baselines3 keeps its targets);
- updates: the online actor and critic(s) in **train** mode, dropout active, for both the
  critic loss and the actor loss (as SB3's ``set_training_mode(True)`` does).

Dropout (Hinton et al. 2012, "ignoring half of the feature detectors") follows the ReLU of
every hidden layer. An ``nn.Dropout`` is present even for ``p = 0`` so that the parameter
names do not depend on the dropout rate. Dropout draws from the global torch RNG. The
paper's p = 0.5 is an option, not the default (0): in the critic it silences the action
branch (README "Learning on the ARA task").

Input scales: every network sees ``obs / obs_scale`` and the critics ``action /
action_scale``. The learners pass the action bound b and their ``obs_scale`` (0.1 m), so
the inputs are O(1) (the ARA's positions and velocities are a few tenths of a metre and
metres per second, the actions a few centimetres).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def mlp(in_dim: int, hidden: Sequence[int], dropout: float) -> nn.Sequential:
    """``[Linear → ReLU → Dropout] × len(hidden)``; empty ``hidden`` gives the identity."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU(), nn.Dropout(dropout)]
        in_dim = width
    return nn.Sequential(*layers)


def _out_dim(in_dim: int, hidden: Sequence[int]) -> int:
    return hidden[-1] if len(hidden) else in_dim


class Actor(nn.Module):
    """Deterministic policy μ(s) of DDPG / Eg-ac: three fully connected hidden layers.

    Args:
        obs_dim: observation size (9 for the ARA: p_a, ṗ_a, p_t).
        act_dim: action size (3).
        hidden: widths of the hidden layers.
        dropout: dropout rate after each hidden layer (0.5 in the paper; see the module doc).
        action_bound: output bound b; μ(s) = b·tanh(·) ∈ (−b, b) (setting 6: 0.05).
        obs_scale: the layers see ``obs / obs_scale``.

    ``forward(obs (B, obs_dim)) -> (B, act_dim)``. In float32, tanh saturates to exactly
    ±1 for large pre-activations, so the output lies in the closed interval [−b, b].
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (256, 256, 256),
        dropout: float = 0.0,
        action_bound: float = 0.05,
        obs_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.action_bound = float(action_bound)
        self.obs_scale = float(obs_scale)
        self.trunk = mlp(obs_dim, hidden, dropout)
        self.head = nn.Linear(_out_dim(obs_dim, hidden), act_dim)

    def forward(self, obs: Tensor) -> Tensor:
        return self.action_bound * torch.tanh(self.head(self.trunk(obs / self.obs_scale)))

    @torch.no_grad()
    def act(self, obs: Tensor) -> Tensor:
        """μ(s) as in eval mode (dropout off), for acting: ``(n, obs_dim) -> (n, act_dim)``.

        The same products as :meth:`forward` (``F.linear`` is ``addmm`` on 2-D inputs),
        written as one chain without module calls or mode switches: bit for bit the eval
        forward, several times faster for one env (Fig. 20's acting time).
        """
        h = _eval_trunk(self.trunk, obs / self.obs_scale)
        h = torch.addmm(self.head.bias, h, self.head.weight.t())
        return h.tanh_().mul_(self.action_bound)


def _eval_trunk(trunk: nn.Sequential, h: Tensor) -> Tensor:
    """:func:`mlp`'s trunk in eval mode (dropout off) as one ``addmm`` + ``relu_`` chain:
    the products ``F.linear`` makes on 2-D inputs, bit for bit, without module calls."""
    for layer in trunk:
        if isinstance(layer, nn.Linear):
            h = torch.addmm(layer.bias, h, layer.weight.t()).relu_()
    return h


class Critic(nn.Module):
    """Action value Q(s, a) with separate state and action branches (Fig. 5).

    The paper: "the hidden layers for the processing states and behaviors are first
    operated separately, and the value of the state behavior is output by fully connecting
    them together through the last hidden layer". The defaults read this literally: two
    hidden layers of 256 on the state path and two on the action path, concatenated, then
    one joint hidden layer of 256, so each input passes three hidden layers.

    Args:
        obs_dim, act_dim: input sizes.
        state_hidden: widths of the state-only layers (may be empty: raw s is concatenated).
        action_hidden: widths of the action-only layers (may be empty: raw a is
            concatenated, as in Lillicrap et al. 2015).
        joint_hidden: widths of the layers after concatenation (at least one, else Q would
            be a sum f(s) + g(a) and ∇ₐQ would not depend on s).
        dropout: dropout rate after each hidden layer.
        q_bound: output bound; Q = q_bound·tanh(x / q_bound) ∈ (−q_bound, q_bound)
            (setting 6: 10), close to the identity for |x| ≪ q_bound. ``None``: unbounded.
        action_scale: the action branch sees ``action / action_scale``. Learners pass the
            action bound b, so the critic works on actions in [−1, 1] as SB3's critics do
            (SB3, which the paper used, stores and evaluates actions rescaled to [−1, 1]).
            Raw actions of ±0.05 would leave the first layer's ReLUs switching almost
            nowhere inside the data, making Q nearly linear in a and driving μ to a corner.
        obs_scale: the state branch sees ``obs / obs_scale``, for the same reason.

    ``forward(obs (B, obs_dim), action (B, act_dim)) -> (B,)``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        state_hidden: Sequence[int] = (256, 256),
        action_hidden: Sequence[int] = (256, 256),
        joint_hidden: Sequence[int] = (256,),
        dropout: float = 0.0,
        q_bound: float | None = 10.0,
        action_scale: float = 1.0,
        obs_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if len(joint_hidden) < 1:
            raise ValueError("joint_hidden: needs at least one layer after the concatenation")
        if q_bound is not None and q_bound <= 0:
            raise ValueError(f"q_bound: must be > 0 or None, got {q_bound}")
        self.q_bound = q_bound
        self.action_scale = float(action_scale)
        self.obs_scale = float(obs_scale)
        self.state_branch = mlp(obs_dim, state_hidden, dropout)
        self.action_branch = mlp(act_dim, action_hidden, dropout)
        joint_in = _out_dim(obs_dim, state_hidden) + _out_dim(act_dim, action_hidden)
        self.joint = mlp(joint_in, joint_hidden, dropout)
        self.head = nn.Linear(joint_hidden[-1], 1)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        h = torch.cat([self.state_branch(obs / self.obs_scale),
                       self.action_branch(action / self.action_scale)], dim=-1)
        q = self.head(self.joint(h)).squeeze(-1)
        if self.q_bound is None:
            return q
        return self.q_bound * torch.tanh(q / self.q_bound)


class TwinCritic(nn.Module):
    """Two independent :class:`Critic` s (clipped double-Q of SAC / TD3).

    ``forward(obs (B, obs_dim), action (B, act_dim)) -> (q1 (B,), q2 (B,))``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        state_hidden: Sequence[int] = (256, 256),
        action_hidden: Sequence[int] = (256, 256),
        joint_hidden: Sequence[int] = (256,),
        dropout: float = 0.0,
        q_bound: float | None = None,
        action_scale: float = 1.0,
        obs_scale: float = 1.0,
    ) -> None:
        super().__init__()
        args = (obs_dim, act_dim, state_hidden, action_hidden, joint_hidden, dropout, q_bound,
                action_scale, obs_scale)
        self.q1 = Critic(*args)
        self.q2 = Critic(*args)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        return self.q1(obs, action), self.q2(obs, action)


class SquashedGaussianActor(nn.Module):
    """Stochastic SAC policy: a = b·tanh(u), u ~ N(m(s), diag σ(s)²) (Haarnoja et al. 2018).

    Args:
        obs_dim, act_dim: input / output sizes.
        hidden: widths of the shared hidden layers.
        dropout: dropout rate after each hidden layer.
        action_bound: b; actions lie in (−b, b).
        log_std_bounds: log σ is squashed smoothly into this range.
        obs_scale: the layers see ``obs / obs_scale``.

    ``forward(obs (B, obs_dim), deterministic=False, generator=None)`` returns
    ``(action (B, act_dim), log_prob (B,))``. ``log_prob`` is the log-density of the
    returned *scaled* action by change of variables,
    log π(a|s) = log N(u; m, σ) − Σⱼ [log b + log(1 − tanh² uⱼ)];
    in deterministic mode u = m (a = b·tanh(m)) and ``log_prob`` is the density there.
    Sampling noise is drawn from ``generator`` (the global RNG when ``None``), unless
    ``eps (B, act_dim)``, the standard-normal draw itself, is given (the compiled update
    draws it outside its graph).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (256, 256, 256),
        dropout: float = 0.0,
        action_bound: float = 0.05,
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
        obs_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.action_bound = float(action_bound)
        self.obs_scale = float(obs_scale)
        self.log_std_min, self.log_std_max = log_std_bounds
        self.trunk = mlp(obs_dim, hidden, dropout)
        width = _out_dim(obs_dim, hidden)
        self.mean = nn.Linear(width, act_dim)
        self.log_std = nn.Linear(width, act_dim)

    def dist_params(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``obs (B, obs_dim) -> (mean, log_std)``, each ``(B, act_dim)``, of the Gaussian on u."""
        h = self.trunk(obs / self.obs_scale)
        return self.mean(h), self._squash_log_std(self.log_std(h))

    def _squash_log_std(self, x: Tensor) -> Tensor:
        """The σ head's output squashed smoothly into ``log_std_bounds``."""
        lo, hi = self.log_std_min, self.log_std_max
        return lo + 0.5 * (hi - lo) * (torch.tanh(x) + 1.0)

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None) -> Tensor:
        """The action of :meth:`forward` in eval mode (dropout off), without ``log_prob``:
        ``(n, obs_dim) -> (n, act_dim)``. The same operations on the same draw from
        ``generator``, bit for bit, as an ``addmm`` chain (no module calls or mode
        switches); the deterministic action skips the σ head."""
        h = _eval_trunk(self.trunk, obs / self.obs_scale)
        u = torch.addmm(self.mean.bias, h, self.mean.weight.t())
        if not deterministic:
            log_std = self._squash_log_std(
                torch.addmm(self.log_std.bias, h, self.log_std.weight.t()))
            eps = torch.randn(u.shape, generator=generator, device=u.device, dtype=u.dtype)
            u = u + log_std.exp() * eps
        return self.action_bound * torch.tanh(u)

    def forward(
        self, obs: Tensor, deterministic: bool = False, generator: torch.Generator | None = None,
        eps: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        mean, log_std = self.dist_params(obs)
        if deterministic:
            eps = torch.zeros_like(mean)
        elif eps is None:
            eps = torch.randn(mean.shape, generator=generator, device=mean.device,
                              dtype=mean.dtype)
        u = mean + log_std.exp() * eps  # reparameterised: gradients flow through mean, σ
        log_normal = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
        # log(1 − tanh² u) = 2(log 2 − u − softplus(−2u)), exact and stable for large |u|.
        log_dtanh = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        log_prob = (log_normal - log_dtanh - math.log(self.action_bound)).sum(-1)
        return self.action_bound * torch.tanh(u), log_prob
