"""Built-in controllers (registered through the ``vmorals.controllers`` entry points, pyproject.toml), and
``sb3``: stable-baselines3 policies (``--controller sb3:PATH.zip``, read without unpickling).

A controller is built as ``factory(env, **options)`` and offers ``reset(state)`` and ``act(obs, frame) -> action``;
``uses_frames = True`` asks collect to pass the rendered frame as well (see docs/environments.md).
"""

__all__ = ["lqr", "acrobot", "vision", "sb3"]
