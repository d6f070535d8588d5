"""Built-in controllers (registered through the ``vmorals.controllers`` entry points, pyproject.toml).

A controller is built as ``factory(env)`` and offers ``reset(state)`` and ``act(obs, frame) -> action``;
``uses_frames = True`` asks collect to pass the rendered frame as well (see docs/environments.md).
"""

__all__ = ["lqr", "acrobot"]
