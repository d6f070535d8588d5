"""MuJoCo environments (gymnasium ``Env``s) with state observations and rendered frames.

Registered through the ``vmorals.envs`` entry points (pyproject.toml); envs by id (``gym:<id>``, ``dmc:<domain>-<task>``)
are adapters in ``ids``, ``gym_env``, ``dmc_env``; see docs/environments.md.
"""

__all__ = ["base", "pendulum", "cartpole", "acrobot", "ids", "gym_env", "dmc_env"]
