"""egac: Eg-ac (encouraging-guidance actor-critic) for airborne robotic-arm target tracking.

Importing egac registers the gymnasium env ``egac/ARA-v0`` (single: ``gymnasium.make``,
batched: ``gymnasium.make_vec``); the simulator itself is imported only when an env is made.
It also registers the OmegaConf resolver ``egac.run_dirname`` that conf/ names sweep run
directories with (egac.run_names).
"""

__version__ = "0.1.0"

ARA_ENV_ID = "egac/ARA-v0"


def _register_envs() -> None:
    import gymnasium

    # A second import (importlib.reload, a notebook re-run) must not warn about overriding.
    if ARA_ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ARA_ENV_ID,
        entry_point="egac.sim.gym_adapter:ARAGymEnv",
        vector_entry_point="egac.sim.gym_adapter:ARAVectorEnv",
        # The env truncates itself at env.max_episode_steps (Γ = 256): no TimeLimit on top.
        max_episode_steps=None,
    )


_register_envs()


def _register_resolvers() -> None:
    from egac.run_names import register_resolvers

    register_resolvers()


_register_resolvers()
