"""Matrix-product (GEMM) counts of one learner update, worked out from the network sizes.

The floor under an update's time: :func:`update_gemms` lists the ``(m, k, n)`` products
one DDPG / Eg-ac or SAC update needs — forward passes, weight gradients, and input
gradients only where autograd needs them; the target networks' forward included; biases,
activations, Adam and the Polyak step left out — and :func:`gemm_flops` sums their FLOPs.
Divided by a measured GEMM rate (:func:`egac.profiling.gemm_rate`) it says how far an
update is from what the hardware does on the same products (``benchmarks/bench_train.py``).
Layers are ``(in, out)`` pairs; :func:`critic_layers` describes egac's critic of Fig. 5
(state and action branches joined), or SB3's flat critic when both branches are empty.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

Gemm = tuple[int, int, int]
"""``(m, k, n)``: an (m, k) × (k, n) matrix product, 2·m·k·n FLOPs."""


def _chain(dims: Sequence[int]) -> list[tuple[int, int]]:
    return list(itertools.pairwise(dims))


def _forward(batch: int, layers: Sequence[tuple[int, int]]) -> list[Gemm]:
    return [(batch, i, o) for i, o in layers]


def _weight_grads(batch: int, layers: Sequence[tuple[int, int]]) -> list[Gemm]:
    return [(o, batch, i) for i, o in layers]


def _input_grads(batch: int, layers: Sequence[tuple[int, int]], first: bool) -> list[Gemm]:
    """Gradients w.r.t. each layer's input, the first layer's only if ``first``."""
    return [(batch, o, i) for j, (i, o) in enumerate(layers) if first or j > 0]


def critic_layers(obs_dim: int, act_dim: int, state: Sequence[int], action: Sequence[int],
                  joint: Sequence[int]) -> dict[str, list[tuple[int, int]]]:
    """egac's critic (Fig. 5) as layer lists; empty branches give SB3's flat critic."""
    s_out = state[-1] if state else obs_dim
    a_out = action[-1] if action else act_dim
    return {"state": _chain([obs_dim, *state]), "action": _chain([act_dim, *action]),
            "joint": _chain([s_out + a_out, *joint, 1])}


def _critic_forward(b: int, c: dict) -> list[Gemm]:
    return _forward(b, c["state"]) + _forward(b, c["action"]) + _forward(b, c["joint"])


def _critic_loss_backward(b: int, c: dict) -> list[Gemm]:
    """Critic-loss backward: every weight; inputs only where a branch below needs them."""
    branches = bool(c["state"]) or bool(c["action"])
    out = []
    for part in ("state", "action", "joint"):
        out += _weight_grads(b, c[part])
    out += _input_grads(b, c["joint"], first=branches)
    out += _input_grads(b, c["state"], first=False)
    out += _input_grads(b, c["action"], first=False)
    return out


def _critic_action_backward(b: int, c: dict) -> list[Gemm]:
    """Actor-loss backward through a critic: input gradients along the action path only
    (the critic's weights are not updated there; the state branch has no part in it)."""
    return _input_grads(b, c["joint"], first=True) + _input_grads(b, c["action"], first=True)


def update_gemms(algo: str, obs_dim: int, act_dim: int, actor_hidden: Sequence[int],
                 critic: dict[str, list[tuple[int, int]]], batch: int,
                 actor_step: bool = True) -> list[Gemm]:
    """The matrix products of one update of ``algo`` (``ddpg``/``egac``, ``td3`` or
    ``sac``); for TD3 an update with the actor step, or without (``actor_step=False``)."""
    trunk = _chain([obs_dim, *actor_hidden])
    width = actor_hidden[-1] if actor_hidden else obs_dim
    if algo in ("ddpg", "egac", "td3"):
        n_critics = 2 if algo == "td3" else 1
        actor = [*trunk, (width, act_dim)]
        target = _forward(batch, actor) + n_critics * _critic_forward(batch, critic)
        q_loss = n_critics * (_critic_forward(batch, critic)
                              + _critic_loss_backward(batch, critic))
        # The actor loss scores μ(s) with one critic (TD3: the first).
        pi_loss = (_forward(batch, actor) + _critic_forward(batch, critic)
                   + _critic_action_backward(batch, critic)
                   + _weight_grads(batch, actor) + _input_grads(batch, actor, first=False))
        return target + q_loss + (pi_loss if actor_step else [])
    if algo == "sac":
        # Mean and log-std heads; a' ~ π(s') for the target comes from the online policy.
        heads = [(width, act_dim), (width, act_dim)]
        actor_fwd = _forward(batch, [*trunk, *heads])
        target = actor_fwd + 2 * _critic_forward(batch, critic)
        q_loss = 2 * (_critic_forward(batch, critic) + _critic_loss_backward(batch, critic))
        heads_back = _weight_grads(batch, heads) + [(batch, act_dim, width)] * 2
        pi_loss = (actor_fwd + 2 * (_critic_forward(batch, critic)
                                    + _critic_action_backward(batch, critic))
                   + heads_back + _weight_grads(batch, trunk)
                   + _input_grads(batch, trunk, first=False))
        return target + q_loss + pi_loss
    raise ValueError(f"algo: unknown {algo!r}")


def gemm_flops(gemms: Sequence[Gemm]) -> int:
    return sum(2 * m * k * n for m, k, n in gemms)


def shape(dims: Sequence[int]) -> str:
    return "-".join(str(d) for d in dims)


def critic_shape(obs_dim: int, act_dim: int, state: Sequence[int], action: Sequence[int],
                 joint: Sequence[int], twin: bool) -> str:
    c = critic_layers(obs_dim, act_dim, state, action, joint)
    joint_dims = [c["joint"][0][0], *joint, 1]
    text = (shape(joint_dims) if not state and not action else
            f"s:{shape([obs_dim, *state])}|a:{shape([act_dim, *action])}|j:{shape(joint_dims)}")
    return f"2x[{text}]" if twin else text


