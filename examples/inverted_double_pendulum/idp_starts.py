"""Initial states for gymnasium's InvertedDoublePendulum-v5, wider than the env's own reset (which draws every
joint within +-0.1 of upright, so that a trained policy brings home every start).

``collect --init idp_starts:wide`` (with this folder on PYTHONPATH) draws, for trajectory i with its own seeded
``rng``: the cart position, both hinge angles and the three velocities uniformly in the ranges below. The state
is qpos then qvel: (slider, hinge, hinge2, slider_dot, hinge_dot, hinge2_dot).
"""

import numpy as np

#: half-widths of the uniform start box, in the state's order (m, rad, rad, m/s, rad/s, rad/s)
WIDE = (0.5, 0.35, 0.35, 0.5, 1.0, 1.0)


def wide(rng: np.random.Generator, env) -> np.ndarray:
    """A start drawn uniformly from the box +-WIDE around the upright rest state."""
    half = np.asarray(WIDE, dtype=np.float64)
    return rng.uniform(-half, half)
