"""MuJoCo environments (gymnasium ``Env``s) with state observations and rendered frames.

Registered through the ``vmorals.envs`` entry points (pyproject.toml); see docs/environments.md.
"""

__all__ = ["base", "pendulum", "cartpole", "acrobot"]
