"""Gymnasium front-ends of the batched ARA simulator (DESIGN.md §3, "The MDP").

Two views of one :class:`~egac.sim.env.ARAEnv`, numpy in and out, registered as
``egac/ARA-v0`` on ``import egac``:

- :class:`ARAGymEnv`: a single ``gymnasium.Env`` (``gymnasium.make("egac/ARA-v0")``): by
  default the :class:`~egac.sim.scalar.ScalarARAEnv`, the batched step on float32 scalars
  (~0.2 ms a step instead of ~3 ms, bit for bit an ``ARAEnv`` with ``num_envs = 1``);
  ``backend="batched"`` gives that ``ARAEnv`` itself.
- :class:`ARAVectorEnv`: a ``gymnasium.vector.VectorEnv``
  (``gymnasium.make_vec("egac/ARA-v0", num_envs=N)``), one batched ``ARAEnv`` with
  ``num_envs = N`` stepped as a whole: no Python loop over envs.

Auto-reset. The ``ARAEnv`` resets ended episodes inside its own step (same-step)
and hands back the true last observation as ``final_obs``. The vector env passes that on
as gymnasium's ``AutoresetMode.SAME_STEP``: ``obs`` holds the new episodes' first
observations and ``info["final_obs"]`` / ``info["final_info"]`` the ended ones', laid out
exactly as ``SyncVectorEnv(..., autoreset_mode=SAME_STEP)`` lays them out. The single env
returns the final observation on the terminal step, as gymnasium's ``Env`` API wants, and
keeps the first observation of the episode the simulator has already begun for the next
``reset()``; so ``reset()`` after an episode's end costs nothing and continues the seeded
episode sequence. The env truncates itself at ``max_episode_steps`` (Γ = 256): it is
registered without a ``TimeLimit`` wrapper.

Seeding. ``reset(seed=s)`` reseeds the simulator (its counter-based generator draws
episode k of env i from ``(s, i, k)``), so it is deterministic bit for bit on CPU. A
``reset()`` without a seed in the middle of an episode starts a fresh one from a seed drawn
from ``self.np_random``: deterministic after a seeded reset, random before any.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from torch import Tensor

from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.env import ACT_DIM, ARAEnv
from egac.sim.obs import OBS_DIM
from egac.sim.scalar import ScalarARAEnv, unsupported

__all__ = ["BACKENDS", "ARAGymEnv", "ARAVectorEnv", "as_config", "resolve_device"]

BACKENDS = ("auto", "scalar", "batched")
"""The ``backend`` of :class:`ARAGymEnv`: which simulator steps the one env."""

C = TypeVar("C")

# Seeds drawn for unseeded resets; the simulator hashes the low 32 bits of its seed.
_SEED_SPACE = 2**32


def as_config(cls: type[C], value: Any, key: str) -> C:
    """A fresh ``cls`` dataclass from ``value``: None (the defaults), an instance (copied,
    never mutated), or a mapping of field overrides, nested for nested dataclasses (plain
    dicts and OmegaConf ``DictConfig`` alike). An unknown key raises naming it."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return copy.deepcopy(value)
    if isinstance(value, Mapping):
        return _from_mapping(cls, value, key)
    raise TypeError(f"{key}: expected a {cls.__name__}, a mapping of its fields or None, "
                    f"got {type(value).__name__}")


def _from_mapping(cls: type[C], overrides: Mapping, key: str) -> C:
    out = cls()
    names = [f.name for f in dataclasses.fields(out)]
    for k, v in overrides.items():
        if k not in names:
            raise ValueError(f"{key}.{k}: unknown key; {cls.__name__} has {names}")
        current = getattr(out, k)
        if dataclasses.is_dataclass(current) and not isinstance(v, type(current)):
            v = as_config(type(current), v, f"{key}.{k}")
        elif isinstance(v, Sequence) and not isinstance(v, str):
            v = list(v)  # also turns an OmegaConf ListConfig into the list the schema has
        setattr(out, k, copy.deepcopy(v))
    return out


def resolve_device(device: str | torch.device) -> torch.device:
    """``device`` with its index filled in (``"cuda"`` → ``cuda:<current>``).

    Tensors always carry an indexed device, and ``torch.device("cuda") != cuda:0``, so the
    simulator's device check would refuse every action moved to an unindexed device.
    """
    dev = torch.device(device)
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device("cuda", torch.cuda.current_device())
    return dev


def _spaces(sim: ARAEnv | ScalarARAEnv) -> tuple[spaces.Box, spaces.Box]:
    """Observation and action space of one env.

    The observation is left unbounded: positions stay within the reachable shell (plus the
    base sway), but the end-effector velocity has no hard bound, and a Box must contain
    every observation the env can return.
    """
    obs = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act = spaces.Box(-sim.action_bound, sim.action_bound, (ACT_DIM,), np.float32)
    return obs, act


def to_host(*tensors: Tensor, pack: bool | None = None) -> list[np.ndarray]:
    """numpy arrays of float and bool ``(n, k)`` / ``(n,)`` step outputs with one
    device-to-host transfer.

    On CPU they are zero-copy views (the simulator returns fresh tensors every step and
    never writes to them again); on an accelerator (``pack`` None: any non-CPU device) they
    are packed into one tensor of the first one's float dtype first, so a step costs one
    synchronisation instead of one per field.
    """
    if pack is None:
        pack = tensors[0].device.type != "cpu"
    if not pack:
        return [t.numpy() for t in tensors]
    cols = [t.reshape(t.shape[0], -1) for t in tensors]
    dtype = tensors[0].dtype
    packed = torch.cat([c.to(dtype) for c in cols], -1).cpu().numpy()
    out, i = [], 0
    for t, c in zip(tensors, cols, strict=True):
        part = packed[:, i : i + c.shape[1]].reshape(t.shape)
        out.append(part > 0.5 if t.dtype == torch.bool else part)
        i += c.shape[1]
    return out


def as_action(action: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``action`` as an array for :class:`ARAEnv`, under ARAEnv's own rules: real
    floating-point values of exactly ``shape`` (no bool, int, complex or ``None`` cast in
    silently), kept in their own precision so that the simulator's finiteness check and
    its clamp to ±bound see what was given (a finite 1e300 saturates, as in ARAEnv; NaN
    and inf are refused there, the state left unchanged)."""
    if action is None:
        raise TypeError(f"{name}: expected an array of shape {shape} of floats, got None")
    # type() and dtype.kind rather than asarray and issubdtype: a microsecond a step.
    a = action if type(action) is np.ndarray else np.asarray(action)
    if a.dtype.kind != "f":
        raise TypeError(f"{name}: expected floating-point values (as ARAEnv takes), got "
                        f"dtype {a.dtype}; pass e.g. np.asarray(a, dtype=np.float32)")
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return np.ascontiguousarray(a)


def _check_no_options(options: dict[str, Any] | None, cls: str) -> None:
    if options:
        raise ValueError(f"options: {cls} takes no reset options, got {sorted(options)}; "
                         "configure the env through env_cfg / target_cfg / disturbance_cfg")


def _check_render_mode(render_mode: str | None, cls: str) -> None:
    if render_mode is not None:
        raise ValueError(f"render_mode: {cls} has no renderer, got {render_mode!r}")


class ARAGymEnv(gym.Env[np.ndarray, np.ndarray]):
    """One ARA tracking env behind the ``gymnasium.Env`` API.

    Observation ``(9,)`` float32 ``[p_a, ṗ_a, p_t]`` (body frame), action ``(3,)`` in
    ±``action_bound`` (0.05, setting 6), reward −‖p_t − p_a‖ (Eq. 35); ``terminated`` on
    success, ``truncated`` at ``max_episode_steps``. ``info["error"]`` is the tracking error
    after the step, ``info["is_success"]`` whether it is within ``success_threshold``.

    Args:
        env_cfg, target_cfg, disturbance_cfg: :class:`~egac.sim.config.EnvConfig` etc., or
            mappings of overrides (``env_cfg={"substeps": 5}``); ``env_cfg.num_envs`` must
            be 1 (use :class:`ARAVectorEnv` for a batch).
        device: where the simulator's tensors live.
        render_mode: only None (there is no renderer).
        backend: which simulator steps the env (:data:`BACKENDS`). ``scalar``:
            :class:`~egac.sim.scalar.ScalarARAEnv`, the batched step on float32 scalars,
            ~15x faster and bit for bit the same (CPU, ``delta_position`` actions, eager
            only). ``batched``: the :class:`~egac.sim.env.ARAEnv` with ``num_envs = 1``
            (any device, ``env_cfg.compile``, ``acceleration`` actions). ``auto`` (the
            default): ``scalar`` where it applies, else ``batched``.

    The simulator is ``self.sim`` (its ``check_finite`` refuses NaN actions; on the batched
    one at the cost of a host sync per step); ``self.backend`` says which one it is.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        env_cfg: EnvConfig | Mapping[str, Any] | None = None,
        target_cfg: TargetConfig | Mapping[str, Any] | None = None,
        disturbance_cfg: DisturbanceConfig | Mapping[str, Any] | None = None,
        device: str | torch.device = "cpu",
        render_mode: str | None = None,
        backend: str = "auto",
    ):
        _check_render_mode(render_mode, type(self).__name__)
        if backend not in BACKENDS:
            raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
        cfg = as_config(EnvConfig, env_cfg, "env_cfg")
        if cfg.num_envs != 1:
            raise ValueError(f"env_cfg.num_envs: ARAGymEnv is one env, got {cfg.num_envs}; "
                             "use gymnasium.make_vec('egac/ARA-v0', num_envs=N) for a batch")
        configs = (cfg, as_config(TargetConfig, target_cfg, "target_cfg"),
                   as_config(DisturbanceConfig, disturbance_cfg, "disturbance_cfg"))
        dev = resolve_device(device)
        why = unsupported(cfg, dev)
        if backend == "scalar" and why:
            raise ValueError(f"backend='scalar' cannot run this env: {why}; use "
                             "backend='batched' (or 'auto', which picks it)")
        self.backend = "batched" if backend == "batched" or why else "scalar"
        self.sim: ARAEnv | ScalarARAEnv = (
            ARAEnv(*configs, device=dev) if self.backend == "batched" else ScalarARAEnv(*configs))
        self.render_mode = None
        self.observation_space, self.action_space = _spaces(self.sim)
        # First observation of the episode the simulator began on the last (terminal) step.
        self._next_obs: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        _check_no_options(options, type(self).__name__)
        if seed is not None:
            obs = self._reset_sim(seed)
        elif self._next_obs is not None:
            obs = self._next_obs  # the simulator auto-reset on the terminal step
        else:
            obs = self._reset_sim(int(self.np_random.integers(_SEED_SPACE)))
        self._next_obs = None
        return obs.copy(), {}

    def _reset_sim(self, seed: int) -> np.ndarray:
        obs = self.sim.reset(seed=seed)
        return obs if isinstance(obs, np.ndarray) else obs[0].cpu().numpy()

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = as_action(action, (ACT_DIM,), "action")
        if self.backend == "scalar":
            # Fresh arrays every step, never written again: no copies needed.
            obs, final_obs, reward, terminated, truncated, success, error = self.sim.step(a)
            self._next_obs = obs if terminated or truncated else None
            info = {"error": float(error), "is_success": success}
            return final_obs, float(reward), terminated, truncated, info
        out = self.sim.step(torch.from_numpy(a).reshape(1, ACT_DIM).to(self.sim.device))
        obs, final_obs, reward, error, term, trunc, success = to_host(
            out.obs, out.final_obs, out.reward, out.error, out.terminated, out.truncated,
            out.success,
        )
        terminated, truncated = bool(term[0]), bool(trunc[0])
        # The terminal step returns the true last observation; the next episode's first
        # one (already in the simulator) waits for reset().
        self._next_obs = obs[0].copy() if terminated or truncated else None
        info = {"error": float(error[0]), "is_success": bool(success[0])}
        return final_obs[0].copy(), float(reward[0]), terminated, truncated, info


class ARAVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` ARA tracking envs as one batched simulator behind gymnasium's vector API.

    Same-step auto-reset (``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``): where
    an episode ended, ``obs[i]`` is the new episode's first observation, and
    ``info["final_obs"][i]`` (an object array, None elsewhere, mask ``info["_final_obs"]``)
    the ended episode's last; ``info["final_info"]`` holds ``error`` / ``is_success`` of the
    ended envs, the top level those of the others, each with its ``_key`` mask. That is the
    layout of ``SyncVectorEnv([ARAGymEnv] * n, autoreset_mode=SAME_STEP)``; with
    ``num_envs = 1`` and the same seed the two agree bit for bit.

    Seeding. ``reset(seed=s)`` seeds all envs at once (env i draws its episodes from stream
    ``(s, i)``, independent of ``num_envs``); a list of per-env seeds is refused. Partial
    resets (``options["reset_mask"]``, the ``DISABLED`` mode) are not offered.

    Args:
        num_envs: the batch size (``env_cfg.num_envs`` when None).
        env_cfg, target_cfg, disturbance_cfg, device: as for :class:`ARAGymEnv`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        num_envs: int | None = None,
        env_cfg: EnvConfig | Mapping[str, Any] | None = None,
        target_cfg: TargetConfig | Mapping[str, Any] | None = None,
        disturbance_cfg: DisturbanceConfig | Mapping[str, Any] | None = None,
        device: str | torch.device = "cpu",
        render_mode: str | None = None,
    ):
        _check_render_mode(render_mode, type(self).__name__)
        cfg = as_config(EnvConfig, env_cfg, "env_cfg")
        if num_envs is None:
            num_envs = cfg.num_envs
        elif cfg.num_envs not in (1, num_envs):
            raise ValueError(f"env_cfg.num_envs={cfg.num_envs} contradicts num_envs={num_envs}; "
                             "give one of them")
        cfg.num_envs = int(num_envs)
        self.sim = ARAEnv(cfg, as_config(TargetConfig, target_cfg, "target_cfg"),
                          as_config(DisturbanceConfig, disturbance_cfg, "disturbance_cfg"),
                          device=resolve_device(device))
        self.num_envs = self.sim.num_envs
        self.render_mode = None
        self.single_observation_space, self.single_action_space = _spaces(self.sim)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        _check_no_options(options, type(self).__name__)
        if isinstance(seed, Sequence):
            raise ValueError("seed: ARAVectorEnv seeds all envs from one int (env i draws "
                             f"stream (seed, i)); got a list of {len(seed)} seeds")
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        else:
            seed = int(self.np_random.integers(_SEED_SPACE))
        return self.sim.reset(seed=seed).cpu().numpy(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = as_action(actions, (self.num_envs, ACT_DIM), "actions")
        out = self.sim.step(torch.from_numpy(a).to(self.sim.device))
        obs, final_obs, reward, error, term, trunc, success = to_host(
            out.obs, out.final_obs, out.reward, out.error, out.terminated, out.truncated,
            out.success,
        )
        done = term | trunc
        info: dict[str, Any] = {}
        live = ~done
        if live.any():
            info.update(_infos(error, success, live))
        if done.any():
            ended = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                ended[i] = final_obs[i].copy()
            info["final_obs"], info["_final_obs"] = ended, done.copy()
            info["final_info"], info["_final_info"] = _infos(error, success, done), done.copy()
        return obs, reward.astype(np.float64), term, trunc, info


def _infos(error: np.ndarray, success: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """The single env's step info batched the way ``VectorEnv._add_info`` batches it:
    float64 / bool arrays, zero outside ``mask``, each beside its ``_key`` mask."""
    return {
        "error": np.where(mask, error.astype(np.float64), 0.0), "_error": mask.copy(),
        "is_success": success & mask, "_is_success": mask.copy(),
    }
