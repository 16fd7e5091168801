"""What every learner offers the shared training loop (:mod:`egac.trainer`), and the
off-policy base that DDPG, TD3 and SAC build on.

The trainer owns the environments, the replay buffer and the global torch RNG (which
dropout draws from); a learner owns its networks, optimisers and its own device-side
``torch.Generator`` for exploration noise. One training step of the trainer reads::

    action = learner.act(obs, global_step)            # executed and stored in the buffer
    ... env step, buffer.add(obs, action, reward, next_obs, terminated) ...
    learner.on_episode_end(terminated | truncated)
    if buffer.size >= algo.learning_starts:          # act() is random before that
        metrics = learner.update(buffer.sample(algo.batch_size), global_step)

``global_step`` is the trainer's count of environment transitions collected so far.
Optional hooks a learner may add, which the trainer uses when present: ``transform_reward``
(reward shaping before storage), ``stored_action`` (what the buffer stores for the executed
action) and ``learning_starts`` (the buffer size from which updates run); a guided learner
(egac/algos/guided.py) has all three.

A learner file built on :class:`OffPolicyLearner` holds what is its own: its config
dataclass (a subclass of :class:`OffPolicyConfig`), its networks
(:meth:`~OffPolicyLearner.build_networks`), its acting rule
(:meth:`~OffPolicyLearner.policy_action`), its losses as small named functions, and its one
update — a pure function of tensors (:meth:`~OffPolicyLearner._update`), run compiled or
not by :class:`egac.algos.functional.Step`. The base owns the rest: the seeded build, the
target networks, the Adam states, the generator, the warm-up, the update's wiring and the
checkpoint state.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, TypeVar

import torch
from torch import Tensor, nn

from egac.algos.functional import (
    PRECISIONS,
    Adam,
    Step,
    adam_step,
    detached,
    functional_call,
    grads_and_value,
    in_precision,
    mode,
)
from egac.buffer import Batch
from egac.checks import check, check_finite
from egac.generators import load_generator_state

M = TypeVar("M", bound=nn.Module)


class Learner(Protocol):
    """The learner protocol. Learners subclass it explicitly to inherit the defaults."""

    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """``obs (n, obs_dim) -> (n, act_dim)``: the action to execute and to store."""
        ...

    def on_episode_end(self, done: Tensor) -> None:
        """``done (n,)`` bool: envs whose episode just ended (terminated or truncated)."""
        return None

    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One gradient step; detached 0-d metrics, e.g. ``critic_loss``, ``actor_loss``."""
        ...

    def act_metrics(self) -> dict[str, Tensor]:
        """Detached metrics of acting since the last call (none by default)."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: networks, targets, optimisers, generator state."""
        ...

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
        ...


def check_widths(widths: Sequence[int], key: str, min_layers: int = 0) -> None:
    """Hidden-layer widths: at least ``min_layers`` positive ints."""
    check(
        len(widths) >= min_layers and all(isinstance(w, int) and w >= 1 for w in widths),
        key,
        f"must be a list of at least {min_layers} positive ints, got {list(widths)}",
    )


@dataclass
class OffPolicyConfig:
    """The hyper-parameters every off-policy actor-critic learner shares (Hydra ``algo``).

    Defaults are the paper's settings 4 and 6 where it gives them; each other default says
    why. A learner's config subclasses this one and adds (or re-defaults) its own keys.
    """

    lr_actor: float = 1e-3
    """Adam learning rate of the actor (setting 4: 0.001)."""
    lr_critic: float = 1e-3
    """Adam learning rate of the critic(s) (setting 4: 0.001)."""
    gamma: float = 0.99
    """Discount factor γ (setting 4)."""
    tau: float = 0.005
    """Soft target-update rate τ, the ζ of Eq. 10-11 (the paper gives no value; SB3's)."""
    batch_size: int = 100
    """Mini-batch size X (setting 4)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (more than the N = 20000 training steps)."""
    learning_starts: int = 1000
    """Steps of uniform random actions before the actor acts and updates begin, the same
    for every learner so that they are compared on the same warm-up. The paper gives none
    (SB3's default is 100); with 100 DDPG's actor follows ∂Q/∂a before the critic has
    learned it and heads away from the target (README "Learning on the ARA task")."""
    actor_hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    """Actor hidden widths (three fully connected layers, Section 3.2)."""
    critic_state_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Critic layers for the state alone, before the join (Fig. 5)."""
    critic_action_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Critic layers for the action alone, before the join (Fig. 5)."""
    critic_joint_hidden: list[int] = field(default_factory=lambda: [256])
    """Critic layers after concatenating both branches ("the last hidden layer")."""
    dropout: float = 0.0
    """Dropout rate in all hidden layers. The paper's 0.5 ("ignoring half of the feature
    detectors") switches off every ReLU of the critic's action branch within a few hundred
    updates, so ∂Q/∂a = 0 and the actor stops learning: the default is 0 (README
    "Learning on the ARA task")."""
    q_bound: float | None = 10.0
    """Critic output bound, Q ∈ (−q_bound, q_bound) (setting 6); null for unbounded. A
    policy that never reaches the target is worth about −25, beyond the bound; one that
    learns stays within −3, and short runs never came near it."""
    obs_scale: float = 0.1
    """Length scale [m] of the network inputs: actor and critic see obs / obs_scale, so
    positions and velocities of the 0.35 m arm are O(1), as the critic's actions are
    (not in the paper; README "Learning on the ARA task")."""
    compile: bool = True
    """Run each update as one ``torch.compile`` d graph (egac/algos/functional.py): the
    same arithmetic to rounding, a one-off compile of some seconds; it runs uncompiled,
    with a warning, if compiling fails."""
    cuda_graphs: bool = False
    """On CUDA, also capture the compiled update as a CUDA graph (inductor's cudagraphs,
    as ``torch.compile(mode="reduce-overhead")``), replayed at each update with one launch:
    the optimiser state is marked as static addresses. Ignored on the CPU and without
    ``compile``."""
    precision: str = "fp32"
    """Dtype of the update's matrix products: ``fp32``, or ``bf16`` for mixed precision:
    every network call of the update (online and target, forward and backward) runs under
    ``torch.autocast`` to bfloat16 and hands float32 outputs back, while the master weights,
    Adam's state, the target weights, the TD target and the losses stay float32
    (egac/algos/functional.py). It pays where bf16 products are fast (CPUs with AMX, GPUs)
    and with ``compile``: uncompiled, the casts cost about what the products save. Acting
    (``act``) is float32 either way."""

    def validate(self, prefix: str = "algo") -> None:
        """Raise ``ConfigError("<prefix>.<key>: ...")`` for the first bad value."""
        # Every float of this config and of a subclass's (SAC's, TD3's, the guide's) first.
        check_finite(self, prefix)
        for key in ("lr_actor", "lr_critic"):
            value = getattr(self, key)
            check(value > 0, f"{prefix}.{key}", f"must be > 0, got {value}")
            check(value <= 1, f"{prefix}.{key}", f"must be <= 1 (an Adam step size), got {value}")
        check(0 <= self.gamma <= 1, f"{prefix}.gamma", f"must be in [0, 1], got {self.gamma}")
        check(0 < self.tau <= 1, f"{prefix}.tau", f"must be in (0, 1], got {self.tau}")
        check(isinstance(self.batch_size, int) and self.batch_size >= 1,
              f"{prefix}.batch_size", f"must be an int >= 1, got {self.batch_size}")
        check(self.buffer_size >= self.batch_size, f"{prefix}.buffer_size",
              f"must be >= batch_size ({self.batch_size}), got {self.buffer_size}")
        check(self.learning_starts >= self.batch_size, f"{prefix}.learning_starts",
              f"must be >= batch_size ({self.batch_size}) so the first update finds a full "
              f"batch, got {self.learning_starts}")
        check(0 <= self.dropout < 1, f"{prefix}.dropout",
              f"must be in [0, 1), got {self.dropout}")
        check(self.q_bound is None or self.q_bound > 0, f"{prefix}.q_bound",
              f"must be > 0 or null, got {self.q_bound}")
        check(self.obs_scale > 0, f"{prefix}.obs_scale", f"must be > 0, got {self.obs_scale}")
        check_widths(self.actor_hidden, f"{prefix}.actor_hidden")
        check_widths(self.critic_state_hidden, f"{prefix}.critic_state_hidden")
        check_widths(self.critic_action_hidden, f"{prefix}.critic_action_hidden")
        check_widths(self.critic_joint_hidden, f"{prefix}.critic_joint_hidden", min_layers=1)
        check(self.precision in PRECISIONS, f"{prefix}.precision",
              f"must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")


@contextmanager
def seeded_init(seed: int) -> Iterator[None]:
    """Draw network initialisations from ``seed`` without touching the global RNG.

    Learners build their networks on the CPU inside this block and move them after, so
    the initial weights depend on ``seed`` alone: DDPG and Eg-ac runs with the same seed
    start from the same actor and critic, whatever the caller did with the global RNG.
    """
    with torch.random.fork_rng(devices=[]):
        torch.random.default_generator.manual_seed(seed)
        yield


def make_target(net: M) -> M:
    """A frozen copy θ' ← θ of ``net`` for TD targets: no gradients, always in eval mode."""
    target = copy.deepcopy(net)
    target.requires_grad_(False)
    target.eval()
    return target


@torch.no_grad()
def soft_update(target: Sequence[Tensor], online: Sequence[Tensor], tau: float) -> None:
    """Polyak update θ' ← τθ + (1 − τ)θ' in place, one fused call for all tensors.

    Eq. 10-11 (ζθ + (1 − ζ)θ' → θ'; the paper writes θ on the right, meaning the target).
    ζ there is this soft-update rate τ, not the optimiser's learning rate (DESIGN.md §4).
    ``lerp_(θ', θ, τ)`` computes θ' + τ(θ − θ') = τθ + (1 − τ)θ'. Pass parameter lists
    built once (``list(net.parameters())``), in matching order.
    """
    torch._foreach_lerp_(list(target), list(online), tau)


class OffPolicyLearner(Learner):
    """The shared part of an off-policy actor-critic learner (DDPG, TD3, SAC).

    Args:
        obs_dim, act_dim: sizes of observations and actions.
        action_bound: b, actions lie in [−b, b] (setting 6: 0.05).
        cfg: hyper-parameters (validated here).
        device: where networks, optimiser state and the generator live.
        seed: seeds the network initialisation (see :func:`seeded_init`) and the
            learner's generator (warm-up actions, exploration and update noise). Dropout
            draws from the global RNG, which the trainer seeds and checkpoints.

    A subclass sets :attr:`NAME` and :attr:`TARGETS` and defines :meth:`build_networks`,
    :meth:`policy_action`, :meth:`update_args` and :meth:`_update`; it may add optimisers
    in :meth:`build_optimisers` and state in :meth:`state_dict`. The networks are
    attributes named as :meth:`build_networks` names them (``actor``, ``critic``), their
    frozen targets ``<name>_target``, their Adam states ``<name>_opt``.

    Modes (see :mod:`egac.nets`): the actor acts in eval mode (its ``act`` chain); targets
    stay in eval mode; the online networks are in train mode during :meth:`update`.
    """

    NAME: ClassVar[str] = "learner"
    """For messages: ``"<NAME> update: torch.compile failed ..."``."""
    TARGETS: ClassVar[tuple[str, ...]] = ("actor", "critic")
    """The networks that get a Polyak-averaged target copy."""

    def __init__(self, obs_dim: int, act_dim: int, action_bound: float, cfg: OffPolicyConfig,
                 device: torch.device | str = "cpu", seed: int = 0) -> None:
        cfg.validate()
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_bound = float(action_bound)
        self.device = torch.device(device)
        with seeded_init(seed):
            nets = self.build_networks()
        self.networks: dict[str, nn.Module] = {}
        for name, net in nets.items():
            self.networks[name] = net.to(self.device)
            setattr(self, name, net)
        self.targets: dict[str, nn.Module] = {}
        for name in self.TARGETS:
            self.targets[name] = make_target(self.networks[name])
            setattr(self, f"{name}_target", self.targets[name])
        self.optimisers: dict[str, Adam | None] = self.build_optimisers()
        for name, opt in self.optimisers.items():
            setattr(self, name, opt)
        self.param_names = {name: [n for n, _ in net.named_parameters()]
                            for name, net in self.networks.items()}
        self._target_params = [p for t in self.targets.values() for p in t.parameters()]
        self._online_params = [p for n in self.TARGETS for p in self.networks[n].parameters()]

        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self._learning_starts = cfg.learning_starts
        self._gamma, self._tau = cfg.gamma, cfg.tau
        self.precision = cfg.precision
        cuda_graphs = cfg.cuda_graphs and cfg.compile and self.device.type == "cuda"
        if cuda_graphs:
            # Mutated inputs must keep their addresses for a graph to be replayed; the
            # parameters (nn.Parameter) are static already, Adam's tensors are not.
            for opt in self.optimisers.values():
                if opt is not None:
                    plain = [p for p in opt.params if not isinstance(p, nn.Parameter)]
                    for t in (*opt.exp_avg, *opt.exp_avg_sq, opt.step, *plain):  # SAC's log α
                        torch._dynamo.mark_static_address(t)
        self._step = Step(self._update, f"{self.NAME} update", compile=cfg.compile,
                          cuda_graphs=cuda_graphs)

    # ------------------------------------------------------------------------- building
    def build_networks(self) -> dict[str, nn.Module]:
        """The online networks by attribute name, built on the CPU (seeded by the base)."""
        raise NotImplementedError

    def build_optimisers(self) -> dict[str, Adam | None]:
        """One Adam state per network: ``actor_opt`` (``lr_actor``), ``critic_opt``
        (``lr_critic``). A subclass may add its own (SAC's ``ent_coef_opt``)."""
        lrs = {"actor": self.cfg.lr_actor, "critic": self.cfg.lr_critic}
        return {f"{name}_opt": Adam(net.parameters(), lr=lrs[name])
                for name, net in self.networks.items()}

    @property
    def compile_seconds(self) -> float | None:
        """Wall time of the first compiled update (None before it, or when uncompiled)."""
        return self._step.compile_seconds

    # ----------------------------------------------------------------------------- acting
    @torch.no_grad()
    def random_action(self, n: int) -> Tensor:
        """``(n, act_dim)`` uniform in [−b, b] from the learner's generator (warm-up)."""
        u = torch.rand(n, self.act_dim, generator=self.generator, device=self.device)
        return (2.0 * u - 1.0) * self.action_bound

    def policy_action(self, obs: Tensor, explore: bool = True) -> Tensor:
        """``(n, obs_dim) -> (n, act_dim)``: the policy's action, exploring or not."""
        raise NotImplementedError

    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """The action to execute: uniform random while exploring before ``learning_starts``
        (as SB3 does), else :meth:`policy_action`. ``(n, obs_dim) -> (n, act_dim)``."""
        if explore and global_step < self._learning_starts:
            return self.random_action(obs.shape[0])
        return self.policy_action(obs, explore)

    # ---------------------------------------------------------------------------- learning
    def update_args(self, batch: Batch, global_step: int) -> tuple[Any, ...]:
        """The arguments of :meth:`_update` for this batch: the batch's tensors and what
        is drawn or decided outside the pure update (noise from the generator, which
        graph runs), in a fixed order."""
        raise NotImplementedError

    def _update(self, *args: Any) -> dict[str, Tensor]:
        """The learner's one update, a pure function of tensors (egac/algos/functional.py);
        mutates parameters and optimiser state in place, returns detached 0-d metrics."""
        raise NotImplementedError

    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One update on ``batch``; detached 0-d metrics (no host sync)."""
        for net in self.networks.values():
            mode(net, True)
        return self._step(*self.update_args(batch, global_step))

    def as_function(self, net: str, params: dict[str, Tensor] | None = None
                    ) -> Callable[..., Any]:
        """Network ``net`` as a function of ``params`` (default: its current values,
        detached), for losses inside the pure update, in ``algo.precision`` (:meth:`mixed`)."""
        module = self.networks[net]
        if params is None:
            params = detached(self.param_names[net], getattr(self, f"{net}_opt").params)
        return self.mixed(lambda *inputs: functional_call(module, params, inputs))

    def mixed(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """A network call ``fn`` of the update in ``algo.precision``: under bf16 autocast,
        its outputs cast to float32 (:func:`~egac.algos.functional.in_precision`); ``fn``
        itself in fp32. Every network the update calls, online or target, goes through it."""
        return in_precision(fn, self.precision, self.device)

    def gradient_step(self, net: str, loss: Callable[[Callable[..., Any]], Tensor]) -> Tensor:
        """One Adam step of network ``net`` on ``loss(f)``, ``f`` the network as a function
        of its parameters (∇ by :func:`~egac.algos.functional.grads_and_value`:
        ``torch.func.grad_and_value`` compiled, plain autograd eager); the detached loss."""
        opt: Adam = getattr(self, f"{net}_opt")
        state, names = opt.tensors(), self.param_names[net]
        grads, value = grads_and_value(
            lambda params: loss(self.as_function(net, params)), detached(names, state[0]))
        adam_step(opt, state, [grads[n] for n in names])
        return value.detach()

    def soft_update_targets(self) -> None:
        """Polyak step of every target (Eq. 10-11)."""
        soft_update(self._target_params, self._online_params, self._tau)

    # -------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, optimisers and the generator's state, by attribute name."""
        sd: dict[str, Any] = {name: net.state_dict() for name, net in self.networks.items()}
        sd |= {f"{name}_target": t.state_dict() for name, t in self.targets.items()}
        sd |= {name: opt.state_dict() if opt is not None else None
               for name, opt in self.optimisers.items()}
        sd["generator"] = self.generator.get_state()
        return sd

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore in place: compiled updates keep their input tensors."""
        for name, net in self.networks.items():
            net.load_state_dict(sd[name])
        for name, t in self.targets.items():
            t.load_state_dict(sd[f"{name}_target"])
        for name, opt in self.optimisers.items():
            if opt is not None:
                opt.load_state_dict(sd[name])
        load_generator_state(self.generator, sd["generator"], f"{self.NAME} learner")
